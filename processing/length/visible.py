"""Is a measured leaf wholly seen? A leaf the image border cuts, whose end runs out of the depth
camera's range or lies next to something nearer (which may hide the rest), or that is seen
edge-on (its near half hides the midrib), gets a length, but not one to trust as the leaf's:
it is marked, not dropped (``complete`` in ``/leaf_lengths``).
"""

from __future__ import annotations

import cv2
import numpy as np

from processing.length.params import LengthParams

COMPLETE = "ok"


def _disc(shape: tuple[int, int], centre: np.ndarray, r: int) -> tuple[tuple[slice, slice], np.ndarray]:
    h, w = shape
    cx, cy = int(round(float(centre[0]))), int(round(float(centre[1])))
    y0, y1, x0, x1 = max(cy - r, 0), min(cy + r + 1, h), max(cx - r, 0), min(cx + r + 1, w)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    return (slice(y0, y1), slice(x0, x1)), (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


def facing(points_mm: np.ndarray) -> float:
    """|cos| of the angle between the leaf's plane (least-squares, through its 3-D depth samples)
    and the line of sight to its centre: 1 = seen face-on, 0 = edge-on; NaN = too few samples."""
    if len(points_mm) < 6:
        return float("nan")
    c = points_mm.mean(0)
    normal = np.linalg.eigh(np.cov((points_mm - c).T))[1][:, 0]
    return float(abs(normal @ c) / max(float(np.linalg.norm(c)), 1e-9))


def why_incomplete(mask: np.ndarray, ends: tuple[np.ndarray, np.ndarray], depth_rgb: np.ndarray | None,
                   plant: np.ndarray, range_mm: tuple[float, float], p: LengthParams,
                   facing_cos: float = float("nan"), no_depth_xy: np.ndarray | None = None) -> str:
    """"ok", or why the leaf may be more than the image shows: "border" (the leaf touches the
    image border), "range" (at an end the leaf's depth reaches the camera's range limit right
    where pixels without depth, of the leaf or of plant beside it, go on: the leaf may
    continue beyond the range; or ``end_no_depth_samples`` depth samples on the leaf,
    ``no_depth_xy``, have no depth within ``end_radius_px`` of an end: that end is not measured),
    "occluded" (beside an end, within ``end_gap_px`` of the leaf, lies something nearer than
    the end by more than ``depth_cut_mm``: it may hide the rest of the leaf), "edge-on" (the
    leaf's plane is seen at more than arccos(``min_facing``) from face-on, ``facing_cos``:
    across a leaf seen so steeply the camera sees its near half, and at its narrow ends the
    depth samples lie on that half, not on the midrib: the 3-D length comes out short)."""
    m = p.border_px
    if mask[:m].any() or mask[-m:].any() or mask[:, :m].any() or mask[:, -m:].any():
        return "border"
    if depth_rgb is None:
        return COMPLETE
    if no_depth_xy is not None and len(no_depth_xy):
        for end in ends:  # depth samples on the leaf without depth at an end: that end is not measured
            if (np.linalg.norm(no_depth_xy - end, axis=1) <= p.end_radius_px).sum() >= p.end_no_depth_samples:
                return "range"
    if facing_cos < p.min_facing:  # NaN (no plane) compares False
        return "edge-on"
    lo, hi = range_mm
    k = np.ones((2 * p.end_gap_px + 1, 2 * p.end_gap_px + 1), np.uint8)
    for end in ends:
        sl, disc = _disc(mask.shape, end, p.end_radius_px)
        z, on_leaf = depth_rgb[sl], mask[sl]
        on = disc & on_leaf & np.isfinite(z)
        if not on.any():
            continue
        beside = disc & ~on_leaf & cv2.dilate(on_leaf.astype(np.uint8), k).astype(bool)
        zl = z[on]
        with np.errstate(invalid="ignore"):
            at_limit = on & ((z <= lo + p.range_margin_mm) | (z >= hi - p.range_margin_mm))
        no_depth = (disc & ((beside & plant[sl]) | on_leaf) & ~np.isfinite(z)).astype(np.uint8)
        if (at_limit & cv2.dilate(no_depth, k).astype(bool)).sum() >= p.occluder_px:
            return "range"
        with np.errstate(invalid="ignore"):
            nearer = beside & (z < float(np.median(zl)) - p.depth_cut_mm)
        if nearer.sum() >= p.occluder_px:
            return "occluded"
    return COMPLETE
