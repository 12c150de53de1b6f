"""Find the board's squares and their sub-pixel centres (seed 000, section 3).

Colour: two Fisher linear discriminants on pixel colour, both trained from
labelled board images as in the paper -- *square vs background* segments the
squares, *front vs back* tells the layers apart. The binary masks are dilated
(3x3) and connected-component labelled; each component's centre is then the
centroid of a soft coverage weight (the discriminant score rescaled between
the component's own inside and its surrounding background), which keeps the
anti-aliased edge pixels and makes the centre sub-pixel accurate.

ToF: the front tiles stand ``gap_cm`` in front of the back plane, so with the
known Z of the position the depth image is thresholded half-way between the
layers; the same soft-coverage centroid uses the depth (mixed pixels at tile
edges lie between the two layers).

Components that touch the image border, are not square, or (back squares)
touch a front tile -- i.e. are partly hidden behind it -- are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibration.errors import CalibrationError
from calibration.models import TOF_VALID_ROWS

LABEL_FRONT, LABEL_BACK, LABEL_IGNORE = 1, 2, 255
DEFAULT_LABELS = Path(__file__).with_name("labels")


@dataclass(frozen=True)
class Blob:
    """One detected square in one image."""

    layer: str  # "front" | "back"
    x: float
    y: float
    area: float  # soft area, px
    depth_m: float | None = None  # ToF: median distance of the tile's fully covered pixels

    @property
    def side_px(self) -> float:
        return float(np.sqrt(self.area))


# --- Fisher LDA --------------------------------------------------------------------------------

def pixel_features(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (..., 5) float32: R, G, B in 0..1 and chromaticity r, g.

    Chromaticity lets the discriminant ignore the flash fall-off; the LDA decides how much.
    """
    c = rgb.astype(np.float32) / 255.0
    s = c.sum(axis=-1, keepdims=True) + 1e-3
    return np.concatenate([c, c[..., :2] / s], axis=-1)


@dataclass(frozen=True)
class FisherLDA:
    """Two-class Fisher discriminant; ``score`` is 0 at the class-0 mean and 1 at the class-1 mean."""

    w: np.ndarray
    b: float

    @classmethod
    def fit(cls, x0: np.ndarray, x1: np.ndarray, ridge: float = 1e-6) -> "FisherLDA":
        if len(x0) < 10 or len(x1) < 10:
            raise CalibrationError(f"LDA training needs at least 10 pixels per class (got {len(x0)}, {len(x1)})")
        m0, m1 = x0.mean(0), x1.mean(0)
        sw = np.cov(x0, rowvar=False) * (len(x0) - 1) + np.cov(x1, rowvar=False) * (len(x1) - 1)
        sw /= len(x0) + len(x1) - 2
        sw += ridge * np.trace(sw) * np.eye(sw.shape[0])
        w = np.linalg.solve(sw, m1 - m0)
        s0, s1 = float(m0 @ w), float(m1 @ w)
        if not np.isfinite(s1 - s0) or abs(s1 - s0) < 1e-12:
            raise CalibrationError("LDA training classes are indistinguishable by colour")
        w = w / (s1 - s0)
        return cls(w=w, b=-s0 / (s1 - s0))

    def score(self, feats: np.ndarray) -> np.ndarray:
        return feats @ self.w.astype(np.float32) + np.float32(self.b)


@dataclass(frozen=True)
class SquareClassifier:
    square: FisherLDA  # background (0) vs square (1)
    layer: FisherLDA  # back square (0) vs front tile (1)

    def scores(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both discriminant scores of every pixel, computed without building the feature array."""
        import cv2

        c = rgb.astype(np.float32) * np.float32(1 / 255.0)
        # rows: the two linear parts, then the two chromaticity numerators, then R+G+B
        m = np.zeros((5, 3), np.float32)
        for k, lda in enumerate((self.square, self.layer)):
            m[k] = lda.w[:3]
            m[2 + k, :2] = lda.w[3:5]
        m[4] = 1.0
        t = cv2.transform(c, m)  # (H, W, 5), one pass in C
        inv = 1.0 / (t[..., 4] + np.float32(1e-3))
        return tuple(t[..., k] + t[..., 2 + k] * inv + np.float32(lda.b)
                     for k, lda in enumerate((self.square, self.layer)))

    @classmethod
    def train(cls, pairs: list[tuple[np.ndarray, np.ndarray]], max_per_class: int = 60_000,
              seed: int = 0) -> "SquareClassifier":
        """Train from (RGB image, label mask) pairs; mask 0 bg, 1 front, 2 back, 255 ignore."""
        rng = np.random.default_rng(seed)
        by = {0: [], LABEL_FRONT: [], LABEL_BACK: []}
        for img, mask in pairs:
            f = pixel_features(img)
            for k in by:
                by[k].append(f[mask == k])
        cls_px = {}
        for k, parts in by.items():
            x = np.concatenate(parts) if parts else np.zeros((0, 5), np.float32)
            if len(x) > max_per_class:
                x = x[rng.choice(len(x), max_per_class, replace=False)]
            cls_px[k] = x.astype(np.float64)
        squares = np.concatenate([cls_px[LABEL_FRONT], cls_px[LABEL_BACK]])
        return cls(square=FisherLDA.fit(cls_px[0], squares),
                   layer=FisherLDA.fit(cls_px[LABEL_BACK], cls_px[LABEL_FRONT]))


def load_label_pairs(directory: str | Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read ``NAME.png`` + ``NAME.mask.png`` pairs from a labels directory."""
    import cv2

    d = Path(directory)
    if not d.is_dir():
        raise CalibrationError(f"labels directory {d} does not exist")
    pairs = []
    for mpath in sorted(d.glob("*.mask.png")):
        ipath = mpath.with_name(mpath.name[: -len(".mask.png")] + ".png")
        img = cv2.imread(str(ipath), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(mpath), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CalibrationError(f"labels: cannot read image {ipath} (for mask {mpath.name})")
        if mask is None or mask.ndim != 2:
            raise CalibrationError(f"labels: {mpath} is not a single-channel 8-bit PNG mask")
        if mask.shape != img.shape[:2]:
            raise CalibrationError(f"labels: {mpath} is {mask.shape[1]}x{mask.shape[0]}, "
                                   f"its image is {img.shape[1]}x{img.shape[0]}")
        bad = set(np.unique(mask).tolist()) - {0, LABEL_FRONT, LABEL_BACK, LABEL_IGNORE}
        if bad:
            raise CalibrationError(f"labels: {mpath} has values {sorted(bad)}; use 0 bg, 1 front, 2 back, 255 ignore")
        pairs.append((img[..., ::-1].copy(), mask))
    if len(pairs) < 1:
        raise CalibrationError(f"labels directory {d} has no NAME.png + NAME.mask.png pairs")
    return pairs


def load_classifier(directory: str | Path | None = None) -> SquareClassifier:
    """The classifier trained on ``directory``'s labels (default: the simulator board's, shipped)."""
    return SquareClassifier.train(load_label_pairs(directory or DEFAULT_LABELS))


# --- colour squares ------------------------------------------------------------------------------

def _square_ok(comp: np.ndarray) -> bool:
    ys, xs = np.nonzero(comp)
    h, w = ys.max() - ys.min() + 1, xs.max() - xs.min() + 1
    return 0.75 < w / h < 1.33 and len(xs) / (w * h) > 0.8


def _soft_centroid(score: np.ndarray, own: np.ndarray, others: np.ndarray, inside: float | None,
                   outside: float | None, share: np.ndarray | None = None) -> tuple[float, float, float] | None:
    """Centroid of the weight clip((s - s_out) / (s_in - s_out)) over ``own`` grown by 1 px, minus others."""
    import cv2

    k3 = np.ones((3, 3), np.uint8)
    region = cv2.dilate(own.astype(np.uint8), k3).astype(bool) & ~others
    core = cv2.erode(own.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    ring = (cv2.dilate(own.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
            & ~cv2.dilate(own.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~others)
    s_in = float(np.median(score[core])) if core.sum() >= 4 else inside
    s_out = float(np.median(score[ring])) if ring.sum() >= 8 else outside
    if s_in is None or s_out is None or abs(s_in - s_out) < 1e-6:
        return None
    wgt = np.clip((score - s_out) / (s_in - s_out), 0.0, 1.0) * region
    if share is not None:  # pixels shared with an adjacent square of the other layer
        wgt = wgt * share
    tot = float(wgt.sum())
    if tot <= 0:
        return None
    ys, xs = np.mgrid[0:score.shape[0], 0:score.shape[1]]
    return float((wgt * xs).sum() / tot), float((wgt * ys).sum() / tot), tot


def detect_colour(rgb: np.ndarray, clf: SquareClassifier, min_area_px: float = 40.0) -> list[Blob]:
    """Front and back squares of one colour board image (RGB uint8)."""
    import cv2

    s_sq, s_layer = clf.scores(rgb)
    square = s_sq > 0.5
    front_px = square & (s_layer > 0.5)
    masks = {"front": front_px, "back": square & ~front_px}
    h, w = square.shape
    k3 = np.ones((3, 3), np.uint8)
    front_near = cv2.dilate(front_px.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    back_near = cv2.dilate(masks["back"].astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    blobs = []
    for layer, m in masks.items():
        md = cv2.dilate(m.astype(np.uint8), k3)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(md, connectivity=8)
        for k in range(1, n):
            x, y, bw, bh, area = stats[k]
            if area < min_area_px or x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1:
                continue
            pad = 6
            sl = (slice(max(y - pad, 0), min(y + bh + pad, h)), slice(max(x - pad, 0), min(x + bw + pad, w)))
            own = labels[sl] == k
            core_px = own & m[sl]
            if not _square_ok(core_px):
                continue
            if layer == "back" and (front_near[sl] & own).any():
                continue  # partly hidden behind a front tile: its centre would be wrong
            others = square[sl] & ~own
            share = None
            if layer == "front":  # a hidden back square may touch this tile: split mixed pixels by layer score
                share = np.where(back_near[sl], np.clip(s_layer[sl], 0.0, 1.0), 1.0)
            c = _soft_centroid(s_sq[sl], own, others, 1.0, 0.0, share)
            if c is None:
                continue
            blobs.append(Blob(layer, c[0] + sl[1].start, c[1] + sl[0].start, c[2]))
    return blobs


# --- ToF squares ---------------------------------------------------------------------------------

def detect_tof(distance_m: np.ndarray, amplitude: np.ndarray, z_cm: float, gap_cm: float,
               min_area_px: float = 3.0) -> tuple[list[Blob], float | None, float | None]:
    """Front tiles in a ToF image using the known front depth ``z_cm`` as the threshold cue.

    Returns (tiles, median raw distance of the front tiles' full pixels (m), of the back plane (m)).
    Only rows 0..47 (the optical image) are used.
    """
    import cv2

    dist = np.asarray(distance_m, float)[:TOF_VALID_ROWS]
    valid = np.isfinite(dist) & (dist > 0)
    z = np.where(valid, dist * 100.0, np.nan)
    cut = z_cm + gap_cm / 2.0
    with np.errstate(invalid="ignore"):
        near = valid & (z < cut)
        far = valid & (z >= cut)
    if near.sum() == 0:
        return [], None, (float(np.median(z[far])) / 100 if far.any() else None)
    core_near = cv2.erode(near.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    a = float(np.median(z[core_near])) if core_near.any() else float(np.median(z[near]))
    core_far = cv2.erode(far.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    b = float(np.median(z[core_far])) if core_far.any() else (float(np.median(z[far])) if far.any() else a + gap_cm)
    if b - a < gap_cm / 4:
        return [], a / 100, b / 100
    alpha = np.where(valid, np.clip((b - np.nan_to_num(z, nan=b)) / (b - a), 0.0, 1.0), 0.0)
    # A mixed pixel's distance is the amplitude-weighted mean of the two layers, so the depth fraction
    # alpha over-weights the brighter (nearer) tile; with r = A_tile / A_back the area coverage is
    # c = alpha / (alpha + r (1 - alpha)), linear again, which keeps the centroids unbiased.
    amp = np.asarray(amplitude, float)[:TOF_VALID_ROWS]
    if core_near.any() and core_far.any():
        a_back = float(np.median(amp[core_far]))
        r = float(np.median(amp[core_near])) / max(a_back, 1e-6)
        if np.isfinite(r) and r > 0:
            alpha = alpha / np.maximum(alpha + r * (1.0 - alpha), 1e-9)
        # A pixel darker than the back plane also holds part of a dark back-layer square (or is
        # invalid): its depth says little about the tile, so it does not count unless mostly tile.
        alpha = np.where((amp < 0.7 * a_back) & (alpha < 0.9), 0.0, alpha)
    n, labels, stats, _ = cv2.connectedComponentsWithStats((alpha > 0.5).astype(np.uint8), connectivity=4)
    h, w = dist.shape
    blobs = []
    ys, xs = np.mgrid[0:h, 0:w]
    for k in range(1, n):
        x, y, bw, bh, area = stats[k]
        if area < min_area_px or x == 0 or y == 0 or x + bw >= w or y + bh >= h:
            continue
        own = labels == k
        region = cv2.dilate(own.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~((labels > 0) & ~own)
        wgt = alpha * region
        tot = float(wgt.sum())
        full = own & core_near
        depth = float(np.median(z[full])) / 100 if full.any() else None
        blobs.append(Blob("front", float((wgt * xs).sum() / tot), float((wgt * ys).sum() / tot), tot, depth))
    return blobs, a / 100, (b / 100 if far.any() else None)


# --- matching the two shots s apart ----------------------------------------------------------------

def match_shots(b0: list[Blob], b1: list[Blob], baseline_cm: float, side_cm: dict[str, float],
                pitch_cm: float, max_area_change: float = 0.2) -> list[tuple[Blob, Blob]]:
    """Pair each square of shot 0 with the same square in shot 1.

    The board moves left by d = s f / Z; the square's own size (side_px = side_cm f / Z)
    predicts d = s side_px / side_cm without knowing f, so the nearest blob of the same layer
    within a third of the grid pitch is the match.
    """
    cands = []
    for i, a in enumerate(b0):
        scale = a.side_px / side_cm[a.layer]  # px per cm at this square's depth
        ex, tol = a.x - baseline_cm * scale, pitch_cm * scale / 3.0
        for j, c in enumerate(b1):
            if c.layer != a.layer:
                continue
            dist = float(np.hypot(c.x - ex, c.y - a.y))
            if dist < tol and abs(c.area - a.area) <= max_area_change * a.area:
                cands.append((dist, i, j))
    used0, used1, pairs = set(), set(), []
    for _, i, j in sorted(cands):
        if i not in used0 and j not in used1:
            used0.add(i)
            used1.add(j)
            pairs.append((b0[i], b1[j]))
    return pairs
