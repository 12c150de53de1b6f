"""Leaf masks in the RGB-D camera's RGB image (seed 003 section 2.3, plus depth).

2g - r - b on the chromaticities (r = R / (R + G + B), ...) for the plant pixels; with depth,
the pixels the depth camera ranges and those beyond its range (the next row, the far side
of the plant) segmented apart, and cuts where the depth steps beyond the local slope (one
leaf in front of another); small holes (shade, highlights) filled and highlights on a leaf's
rim given to it; a square opening that cuts the stem and petioles off (the paper chose 5-15 px
per image by hand; here one parameter); leaves still touching through a narrow neck split by a
distance-transform watershed; thin pieces (stems the opening left) dropped by their axis ratio.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from processing.length.params import LengthParams
from processing.length.surface import fit_inverse_depth, surface_depth


def excess_green(rgb: np.ndarray, min_grey: float) -> np.ndarray:
    f = rgb.astype(np.float32)
    s = f.sum(axis=2)
    chrom = f / np.maximum(s, 1.0)[..., None]
    exg = 2 * chrom[..., 1] - chrom[..., 0] - chrom[..., 2]
    return np.where(s / 3.0 >= min_grey, exg, -1.0)


def plant_mask(rgb: np.ndarray, p: LengthParams) -> np.ndarray:
    """Plant pixels (leaves, stems, petioles) of the RGB image: 2g - r - b above ``exg_t``."""
    return excess_green(rgb, p.min_grey) > p.exg_t


def _depth_index(rgb_shape: tuple[int, int], depth_shape: tuple[int, int], p: LengthParams):
    """The depth pixel (column per RGB column, row per RGB row) nearest each RGB pixel (shared centre)."""
    h, w = rgb_shape
    dh, dw = depth_shape
    k = p.depth_f_px / p.rgb_f_px
    xd = np.clip(np.rint((np.arange(w) - (w - 1) / 2) * k + (dw - 1) / 2), 0, dw - 1).astype(int)
    yd = np.clip(np.rint((np.arange(h) - (h - 1) / 2) * k + (dh - 1) / 2), 0, dh - 1).astype(int)
    return xd, yd


def depth_in_rgb(depth_mm: np.ndarray, rgb_shape: tuple[int, int], p: LengthParams) -> np.ndarray:
    """The depth map (mm, NaN = none) sampled at every RGB pixel (nearest depth pixel; shared centre)."""
    xd, yd = _depth_index(rgb_shape, depth_mm.shape, p)
    return depth_mm[yd[:, None], xd[None, :]]


def depth_pixel_centres(rgb_shape: tuple[int, int], depth_shape: tuple[int, int], p: LengthParams):
    """(x per depth column, y per depth row): each depth pixel's centre in RGB px (shared centre)."""
    h, w = rgb_shape
    dh, dw = depth_shape
    k = p.depth_f_px / p.rgb_f_px
    return (np.arange(dw) - (dw - 1) / 2) / k + (w - 1) / 2, (np.arange(dh) - (dh - 1) / 2) / k + (h - 1) / 2


def centre_pixels(shape: tuple[int, int], xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(RGB row per depth row, RGB column per depth column): the RGB pixel each depth pixel's centre
    (``xs`` per column, ``ys`` per row, RGB px) falls on (the nearest; centres beyond the image take
    its edge)."""
    h, w = shape
    return np.clip(np.rint(ys).astype(int), 0, h - 1), np.clip(np.rint(xs).astype(int), 0, w - 1)


def centres_on(mask: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """(len(ys), len(xs)) bool: whether each depth pixel's centre (``xs`` per column, ``ys`` per row,
    RGB px) lies on ``mask`` (:func:`centre_pixels`)."""
    rows, cols = centre_pixels(mask.shape, xs, ys)
    return mask[rows[:, None], cols[None, :]]


def depth_sample_xy(rgb_shape: tuple[int, int], depth_shape: tuple[int, int], p: LengthParams):
    """(x per RGB column, y per RGB row): where, in RGB px, the depth sample :func:`depth_in_rgb`
    gives each pixel was taken (the depth pixel's centre), for fits that must not smear the depth
    over the ~5 RGB px one depth pixel covers."""
    xd, yd = _depth_index(rgb_shape, depth_shape, p)
    cx, cy = depth_pixel_centres(rgb_shape, depth_shape, p)
    return cx[xd], cy[yd]


def highlights(rgb: np.ndarray, plant: np.ndarray, region: np.ndarray, p: LengthParams) -> np.ndarray:
    """Specular highlights on the leaves of ``plant & region``: bright, washed-out pixels (2g - r - b
    below ``exg_t`` but still greenish, above ``highlight_exg``; grey >= ``highlight_grey`` x the
    plant's median) in pieces whose surrounding ring is at least ``highlight_border`` plant
    (one highlight may span two leaves; the depth cuts and the neck split part them again). A
    highlight on a leaf's rim is not a hole (the background borders it), so filling holes misses
    it, and the leaf loses its tip; a bright object (pot, frame) is bordered by other things than
    leaves."""
    near = plant & region
    if p.highlight_grey <= 0 or not near.any():
        return np.zeros(plant.shape, bool)
    grey = rgb.astype(np.float32).mean(axis=2)
    cand = region & ~plant & (excess_green(rgb, p.min_grey) > p.highlight_exg) & (grey >= p.highlight_grey * np.median(grey[near]))
    lab, n = ndimage.label(cand, structure=np.ones((3, 3), bool))
    if n == 0:
        return cand
    ring = cv2.dilate(cand.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~cand
    owner = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)[ring]  # the piece beside
    around = np.bincount(owner, minlength=n + 1)
    on_plant = np.bincount(owner[near[ring]], minlength=n + 1)
    keep = on_plant >= p.highlight_border * np.maximum(around, 1)
    keep[0] = False
    return keep[lab]


def depth_edges(depth_mm: np.ndarray, cut_mm: float) -> np.ndarray:
    """Depth pixels on the far side of a step: the depth jumps by more than ``cut_mm`` between two
    neighbours beyond what the slope on either side predicts (a steep leaf's own gradient, up to
    ~10 mm per depth pixel seen edge-on, is not a step; one leaf in front of another is)."""
    e = np.zeros(depth_mm.shape, bool)
    with np.errstate(invalid="ignore"):
        for z, flip in ((depth_mm, False), (depth_mm.T, True)):
            P = np.pad(z, ((0, 0), (2, 2)), constant_values=np.nan)
            a, b = P[:, 2:-1], P[:, 1:-2]  # a = z[i], b = z[i - 1] over i = 0..w (pairs (i - 1, i))
            step = a - b
            before = b - P[:, :-3]  # slope on b's other side
            after = P[:, 3:] - a  # slope on a's other side
            dev = np.fmin(np.abs(step - before), np.abs(step - after))
            dev = np.where(np.isnan(dev), np.abs(step), dev)
            big = dev > cut_mm  # NaN pairs compare False
            far_a = big & (step > 0)  # a is farther: mark a (pixel i)
            far_b = big & (step < 0)  # b is farther: mark b (pixel i - 1)
            m = far_a[:, :-1] | far_b[:, 1:]
            e |= m.T if flip else m
    return e


def _fill_small_holes(m: np.ndarray, max_px: int) -> np.ndarray:
    """``m`` with its holes of at most ``max_px`` filled (dark shaded spots and highlights in a leaf)."""
    holes = ndimage.binary_fill_holes(m) & ~m
    lab, n = ndimage.label(holes)
    if n == 0:
        return m
    small = np.bincount(lab.ravel(), minlength=n + 1) <= max_px
    small[0] = False
    return m | small[lab]


def _pieces(m: np.ndarray, p: LengthParams, depth_rgb: np.ndarray | None = None) -> np.ndarray:
    """Leaf pieces of one part of the plant mask: holes filled, the opening (stems and petioles
    off), leaves that touch through a neck split apart (split_necks), then the tips the
    opening took given back (recover_tips)."""
    m = _fill_small_holes(m, p.max_hole_px)
    se = np.ones((p.open_px, p.open_px), np.uint8)
    opened = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, se).astype(bool)
    lab = split_necks(opened, p.open_px, p.neck_ratio)
    if p.tip_hull_ratio <= 0:
        return lab
    lab = recover_tips(lab, m & ~opened, p, depth_rgb)
    # a pointed base and its petiole are one removed piece, which sticks out as a whole; what a
    # finer opening (wider than a petiole) keeps of it is the blade's part and gets its own chance
    fine = p.open_px // 2 + 1
    if fine >= 3:
        rest = (m & (lab == 0)).astype(np.uint8)
        lab = recover_tips(lab, cv2.morphologyEx(rest, cv2.MORPH_OPEN, np.ones((fine, fine), np.uint8)).astype(bool),
                           p, depth_rgb)
    return lab


def _hull_area(pts: np.ndarray) -> float:
    return float(cv2.contourArea(cv2.convexHull(pts.astype(np.int32)))) if len(pts) >= 3 else 0.0


def _off_leaf_surface(labels: np.ndarray, leaf: int, piece: np.ndarray, depth_rgb: np.ndarray,
                      p: LengthParams, fits: dict) -> bool:
    """Do the piece's depths lie off the leaf's smooth surface (by more than 2 x depth_cut_mm)?
    A tip carries the leaf's surface on; a petiole leaves it towards the stem."""
    if leaf not in fits:
        ys, xs = np.nonzero(labels == leaf)
        z = depth_rgb[ys, xs]
        ok = np.isfinite(z)
        step = max(1, int(ok.sum()) // 3000)
        xy = np.stack([xs, ys], 1)[ok][::step].astype(float)
        fits[leaf] = fit_inverse_depth(xy, z[ok][::step], labels.shape, p.rgb_f_px)
    coef = fits[leaf]
    zp = depth_rgb[piece[:, 1], piece[:, 0]]
    ok = np.isfinite(zp)
    if coef is None or not ok.any():
        return False
    dz = np.abs(surface_depth(coef, piece[ok], labels.shape, p.rgb_f_px) - zp[ok])
    return float(np.median(dz)) > 2 * p.depth_cut_mm


def recover_tips(labels: np.ndarray, removed: np.ndarray, p: LengthParams,
                 depth_rgb: np.ndarray | None = None) -> np.ndarray:
    """``labels`` with the pieces the opening removed given back to the leaf they hang from when
    they are a tip, not a stem.

    A removed piece (8-connected) that touches exactly one leaf and completes that leaf's
    convex outline is a tip (or a shaved rim): the leaf's convex hull grows by about the
    piece's own area. A petiole or stem sticks out of the outline: the hull grows by a wide
    triangle, many times the thin piece's area (> ``tip_hull_ratio``), and, with depth, leaves
    the leaf's surface towards the stem; a piece that touches two leaves leads from one to
    the other (a stem, or two tips crossing) and stays out."""
    n = int(labels.max())
    if n == 0 or not removed.any():
        return labels
    comp, nc = ndimage.label(removed, structure=np.ones((3, 3), bool))
    grown = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)  # max label around
    shrunk = -cv2.dilate(-np.where(labels > 0, labels, n + 1).astype(np.float32), np.ones((3, 3), np.uint8))
    shrunk = shrunk.astype(np.int32)  # min label around (n + 1 = none)
    near = (comp > 0) & (grown > 0)  # removed pixels beside a leaf
    touch_max, touch_min = np.zeros(nc + 1, np.int32), np.full(nc + 1, n + 1, np.int32)
    np.maximum.at(touch_max, comp[near], grown[near])
    np.minimum.at(touch_min, comp[near], shrunk[near])
    touch_max, touch_min = touch_max[1:], touch_min[1:]
    out = labels.copy()
    hulls: dict[int, tuple[np.ndarray, float]] = {}
    fits: dict[int, np.ndarray | None] = {}
    slices = ndimage.find_objects(comp)
    for c in np.flatnonzero((touch_max > 0) & (touch_min == touch_max)) + 1:  # touch one leaf (not none, not two)
        sl, leaf = slices[c - 1], touch_max[c - 1]
        if leaf not in hulls:
            ys, xs = np.nonzero(labels == leaf)
            pts = cv2.convexHull(np.stack([xs, ys], 1).astype(np.int32)).reshape(-1, 2)
            hulls[leaf] = (pts, _hull_area(pts))
        pts, area = hulls[leaf]
        ys, xs = np.nonzero(comp[sl] == c)
        piece = np.stack([xs + sl[1].start, ys + sl[0].start], 1)
        grow = _hull_area(np.vstack([pts, piece])) - area
        if grow > p.tip_hull_ratio * len(piece):
            continue
        if depth_rgb is not None and _off_leaf_surface(labels, leaf, piece, depth_rgb, p, fits):
            continue
        out[sl][comp[sl] == c] = leaf
    return out


def claim_blocks(labels: np.ndarray, split_off: np.ndarray, rgb: np.ndarray, reach_px: int) -> np.ndarray:
    """``labels`` with the plant pixels the depth split took from the leaves (``split_off``: beyond
    the range or on the far side of a depth step) within ``reach_px`` of a leaf shared out by the
    image: a marker watershed on the colour gradient from the leaves and from everything else
    (background, plant that is no leaf, the pixels farther off).

    The depth split works in depth pixels: every RGB pixel of a depth pixel (~5 x 5) whose
    centre lies behind the leaf or beyond the range leaves the leaf, while the leaf's true edge
    lies somewhere inside that block; a slanted edge loses a staircase of blocks, a base or tip
    among them. The colour edge between the leaf and what lies behind it places the boundary
    inside the block."""
    n = int(labels.max())
    if n == 0 or not split_off.any():
        return labels
    k = np.ones((2 * reach_px + 1, 2 * reach_px + 1), np.uint8)
    todo = split_off & (labels == 0) & cv2.dilate((labels > 0).astype(np.uint8), k).astype(bool)
    if not todo.any():
        return labels
    from skimage.segmentation import watershed

    ys, xs = np.nonzero(todo)
    pad = reach_px + 2
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, labels.shape[0])
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, labels.shape[1])
    sl = np.s_[y0:y1, x0:x1]
    img = cv2.GaussianBlur(rgb[sl].astype(np.float32), (0, 0), 1.0)
    grad = np.zeros(img.shape[:2], np.float32)
    for c in range(3):
        gx, gy = cv2.Sobel(img[..., c], cv2.CV_32F, 1, 0), cv2.Sobel(img[..., c], cv2.CV_32F, 0, 1)
        grad = np.maximum(grad, np.hypot(gx, gy))
    markers = np.where(labels[sl] > 0, labels[sl], n + 1).astype(np.int32)  # n + 1: not a leaf
    markers[todo[sl]] = 0
    ws = watershed(grad, markers)
    out = labels.copy()
    won = todo[sl] & (ws <= n)
    out[sl][won] = ws[won]
    return out


def split_necks(mask: np.ndarray, min_distance: int, neck_ratio: float) -> np.ndarray:
    """Labels of ``mask`` with touching blobs split: a watershed of the distance transform from its
    local maxima, then neighbouring basins merged again unless the neck between them is narrower
    than ``neck_ratio`` x the smaller basin's widest inscribed circle (one leaf's wavy outline
    gives shallow saddles, two leaves touching give a narrow neck)."""
    from skimage.feature import peak_local_max
    from skimage.segmentation import watershed

    lab0, n0 = ndimage.label(mask)
    if n0 == 0:
        return lab0
    dt = ndimage.distance_transform_edt(mask)
    peaks = peak_local_max(dt, min_distance=min_distance, labels=lab0, exclude_border=False)
    markers = np.zeros(mask.shape, np.int32)
    markers[tuple(peaks.T)] = np.arange(1, len(peaks) + 1)
    seeded = np.zeros(n0 + 1, bool)
    seeded[lab0[tuple(peaks.T)]] = True
    extra = np.flatnonzero(~seeded[1:]) + 1  # blobs without a peak (plateaus): one marker each
    for k, i in enumerate(extra, len(peaks) + 1):
        ys, xs = np.nonzero(lab0 == i)
        markers[ys[0], xs[0]] = k
    ws = watershed(-dt, markers, mask=mask)
    n = int(ws.max())
    peak = ndimage.maximum(dt, ws, index=np.arange(n + 1))
    parent = np.arange(n + 1)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    saddle: dict[tuple[int, int], float] = {}
    for a, b, da, db in ((ws[:, :-1], ws[:, 1:], dt[:, :-1], dt[:, 1:]), (ws[:-1], ws[1:], dt[:-1], dt[1:])):
        e = (a != b) & (a > 0) & (b > 0)
        la, lb, d = a[e], b[e], np.minimum(da[e], db[e])
        for x, y, v in zip(np.minimum(la, lb), np.maximum(la, lb), d):
            if v > saddle.get((x, y), -1.0):
                saddle[(x, y)] = v
    for (x, y), v in sorted(saddle.items(), key=lambda kv: -kv[1]):
        rx, ry = root(x), root(y)
        if rx != ry and v >= neck_ratio * min(peak[rx], peak[ry]):
            parent[ry] = rx
            peak[rx] = max(peak[rx], peak[ry])
    roots = np.array([root(i) for i in range(n + 1)])
    _, new = np.unique(roots, return_inverse=True)
    return new.reshape(-1)[ws].astype(np.int32) if new[0] == 0 else np.where(ws > 0, new[ws], 0).astype(np.int32)


def leaf_masks(rgb: np.ndarray, depth_mm: np.ndarray | None, p: LengthParams) -> tuple[np.ndarray, np.ndarray]:
    """(labels int32 of the RGB image, 0 = none; the plant mask before the opening).

    With depth, the plant pixels the depth camera ranges and those it does not (beyond its
    working range: the next row, the far side of the plant) are segmented apart, so a leaf
    in range never merges with the green behind it, and leaves are cut where the depth steps
    (one leaf in front of another)."""
    plant = plant_mask(rgb, p)
    if depth_mm is not None and np.isfinite(depth_mm).any():
        ranged = depth_in_rgb(np.isfinite(depth_mm).astype(np.float32), plant.shape, p) > 0
        cut = depth_in_rgb(depth_edges(depth_mm, p.depth_cut_mm).astype(np.float32), plant.shape, p) > 0
        lit = plant | highlights(rgb, plant, ranged, p)
        near = _pieces(lit & ranged & ~cut, p, depth_in_rgb(depth_mm, plant.shape, p))
        if p.block_reach_px > 0:  # never up to a split-off depth pixel's centre: that lies off the leaf
            cx, cy = depth_pixel_centres(plant.shape, depth_mm.shape, p)
            centre = np.zeros(plant.shape, bool)
            centre[np.ix_(*centre_pixels(plant.shape, cx, cy))] = True
            near = claim_blocks(near, lit & ~(ranged & ~cut) & ~centre, rgb, p.block_reach_px)
        far = _pieces(plant & ~ranged & (near == 0), p)
        lab = np.where(near > 0, near, np.where(far > 0, far + near.max(), 0))
        n = int(lab.max())
    else:
        lab = _pieces(plant | highlights(rgb, plant, np.ones(plant.shape, bool), p), p)
        n = int(lab.max())
    if n == 0:
        return lab.astype(np.int32), plant
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    keep = np.zeros(n + 1, bool)
    for i, sl in enumerate(ndimage.find_objects(lab), 1):
        if sl is None or sizes[i] < p.min_area_px:
            continue
        ys, xs = np.nonzero(lab[sl] == i)
        ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys]).astype(float)))
        if np.sqrt(max(ev[0], 0) / max(ev[1], 1e-9)) >= p.min_width_ratio:
            keep[i] = True
    new = np.zeros(n + 1, np.int32)
    new[keep] = np.arange(1, keep.sum() + 1)
    return new[lab], plant
