"""Leaf length from one RGB-D frame (seed 003): tip and base, BC, AC, L = sqrt(BC² + AC²), 3-D midline.

Tip and base are the two ends of the leaf's longest chord (the paper marked them by hand
in ImageJ); the base is the end nearer to what the opening cut off (the petiole).
  rgb_mm    BC with the paper's fixed RGB scale (one distance for the whole image,
            ``ref_distance_mm``), the RGB-only length L3
  bc_mm     BC at the leaf's own distance (median depth)
  ac_mm     height difference AC = (high - low level) x mm per level over the leaf
  paper_mm  L = sqrt(rgb_mm² + AC²), the paper's corrected L4
  midline_mm  3-D length along the midline: cross-section centres between base and tip,
            each lifted into 3-D with the depth map (a smooth depth profile fitted along
            it), summed; it needs no straight-slope assumption
Pure: arrays + the level -> mm mapping in, rows out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from processing.length.leaves import depth_in_rgb, leaf_masks
from processing.length.params import LengthParams


def levels_to_mm(levels: np.ndarray, offset_mm: float, mm_per_level: float) -> np.ndarray:
    """depth_mm = offset + level x mm_per_level; level 0 = no depth (NaN) (drivers/depthcam/PROTOCOL.md)."""
    lv = np.asarray(levels, float)
    return np.where(lv > 0, offset_mm + lv * mm_per_level, np.nan)


@dataclass
class LengthFrame:
    labels: np.ndarray  # RGB-sized int32, 0 = none
    rows: list[dict]
    midlines: dict[int, np.ndarray] = field(default_factory=dict)  # leaf -> (N, 2) RGB x, y
    notes: list[str] = field(default_factory=list)


def _ends(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two ends (x, y) of the longest chord of the mask (over its convex hull's corners)."""
    import cv2

    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.vstack([c.reshape(-1, 2) for c in cs])
    hull = cv2.convexHull(pts).reshape(-1, 2).astype(float)
    d = np.linalg.norm(hull[:, None] - hull[None], axis=-1)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    return hull[i], hull[j]


def _midline(mask: np.ndarray, base: np.ndarray, tip: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) centres of the mask's cross-sections perpendicular to base -> tip."""
    h, w = mask.shape
    v = tip - base
    L = float(np.linalg.norm(v))
    u = v / max(L, 1e-9)
    perp = np.array([-u[1], u[0]])
    t = np.linspace(0.0, L, n)
    half = int(L) + 1
    off = np.arange(-half, half + 1, dtype=float)
    P = base + t[:, None, None] * u + off[None, :, None] * perp  # (n, offsets, 2)
    xi = np.clip(np.rint(P[..., 0]).astype(int), 0, w - 1)
    yi = np.clip(np.rint(P[..., 1]).astype(int), 0, h - 1)
    inside = mask[yi, xi]
    offs = np.zeros(n)
    for k in range(n):
        ins = np.flatnonzero(inside[k])
        if len(ins) == 0:
            continue
        # the run of inside offsets nearest the chord
        runs = np.split(ins, np.flatnonzero(np.diff(ins) > 1) + 1)
        r = min(runs, key=lambda r: 0 if r[0] <= half <= r[-1] else min(abs(r[0] - half), abs(r[-1] - half)))
        offs[k] = off[(r[0] + r[-1]) // 2]
    # a midrib bends smoothly: a parabola through the centres, pinned to the ends (base, tip)
    s = t / max(L, 1e-9)
    basis = s * (1 - s)
    a = float(np.dot(basis, offs) / max(np.dot(basis, basis), 1e-9))
    return base + t[:, None] * u + (a * basis)[:, None] * perp


def _depth_along(depth_rgb: np.ndarray, mask: np.ndarray, pts: np.ndarray, radius: int = 6) -> np.ndarray:
    """Median leaf depth (mm) in a small window around each point (NaN where none); depths outside
    the leaf's 5-95 % range (mixed pixels at its border, the leaf behind) are left out."""
    h, w = mask.shape
    out = np.full(len(pts), np.nan)
    zl = depth_rgb[mask]
    zl = zl[np.isfinite(zl)]
    if len(zl) == 0:
        return out
    lo, hi = np.percentile(zl, [5, 95])
    for k, (x, y) in enumerate(pts):
        x0, x1 = max(int(x) - radius, 0), min(int(x) + radius + 1, w)
        y0, y1 = max(int(y) - radius, 0), min(int(y) + radius + 1, h)
        z = depth_rgb[y0:y1, x0:x1][mask[y0:y1, x0:x1]]
        z = z[np.isfinite(z) & (z >= lo) & (z <= hi)]
        if len(z):
            out[k] = float(np.median(z))
    return out


def _length_3d(pts: np.ndarray, z_mm: np.ndarray, shape: tuple[int, int], f: float) -> float:
    """Length of the midline lifted into 3-D with a smooth (cubic) depth profile."""
    ok = np.isfinite(z_mm)
    if ok.sum() < 5:
        return float("nan")
    seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    s = seg / max(seg[-1], 1e-9)
    deg = 3 if ok.sum() >= 10 else 1
    coef = np.polyfit(s[ok], z_mm[ok], deg)
    z = np.polyval(coef, s)
    h, w = shape
    X = (pts[:, 0] - (w - 1) / 2) * z / f
    Y = (pts[:, 1] - (h - 1) / 2) * z / f
    return float(np.sum(np.linalg.norm(np.diff(np.stack([X, Y, z], 1), axis=0), axis=1)))


def measure_frame(rgb: np.ndarray, levels: np.ndarray | None, offset_mm: float, mm_per_level: float,
                  params: LengthParams | None = None) -> LengthFrame:
    """Every leaf of one RGB-D frame; ``levels`` None = no depth frame (RGB-only lengths)."""
    p = params or LengthParams()
    notes = []
    depth = None
    if levels is not None:
        depth = levels_to_mm(levels, offset_mm, mm_per_level)
        if not np.isfinite(depth).any():
            notes.append("depth levels all 0 (nothing in the depth camera's range): RGB-only lengths")
            depth = None
    else:
        notes.append("no depth frame: RGB-only lengths")
    labels, plant = leaf_masks(rgb, depth, p)
    h, w = labels.shape
    ref = p.ref_distance_mm or (offset_mm + 127.5 * mm_per_level)
    depth_rgb = depth_in_rgb(depth, (h, w), p) if depth is not None else None
    cut = plant & (labels == 0)  # what the opening removed: stems and petioles
    cut_dist = ndimage.distance_transform_edt(~cut) if cut.any() else None
    rows, mids = [], {}
    for i, sl in enumerate(ndimage.find_objects(labels), 1):
        if sl is None:
            continue
        mask = labels == i
        a, b = _ends(mask)
        if cut_dist is not None and cut_dist[int(b[1]), int(b[0])] < cut_dist[int(a[1]), int(a[0])]:
            a, b = b, a
        base, tip = a, b
        chord_px = float(np.linalg.norm(tip - base))
        row = dict(leaf=i, pixels=int(mask.sum()), base_x=float(base[0]), base_y=float(base[1]),
                   tip_x=float(tip[0]), tip_y=float(tip[1]), chord_px=chord_px,
                   rgb_mm=chord_px * ref / p.rgb_f_px, bc_mm=np.nan, ac_mm=np.nan, paper_mm=np.nan,
                   midline_mm=np.nan, depth_mm=np.nan, depth_share=0.0)
        pts = _midline(mask, base, tip, p.midline_samples)
        mids[i] = pts
        if depth_rgb is not None:
            z = depth_rgb[mask]
            share = float(np.isfinite(z).mean())
            row["depth_share"] = share
            if share >= p.min_depth_share:
                z = z[np.isfinite(z)]
                zmed = float(np.median(z))
                lo, hi = np.percentile(z, p.ac_percentiles)
                ac = float(hi - lo)  # levels are linear in mm: (high - low level) x mm/level
                row.update(depth_mm=zmed, bc_mm=chord_px * zmed / p.rgb_f_px, ac_mm=ac,
                           paper_mm=float(np.hypot(row["rgb_mm"], ac)),
                           midline_mm=_length_3d(pts, _depth_along(depth_rgb, mask, pts), (h, w), p.rgb_f_px))
        rows.append(row)
    return LengthFrame(labels, rows, mids, notes)
