"""Leaf masks in the RGB-D camera's RGB image (seed 003 section 2.3, plus depth cuts).

2g - r - b on the chromaticities (r = R / (R + G + B), ...), a square opening that cuts
the stem and petioles off (the paper chose 5-15 px per image by hand; here one
parameter), leaves that touch in the image but not in depth cut apart where the depth
map jumps, and thin pieces (stems the opening left) dropped by their axis ratio.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from processing.length.params import LengthParams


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


def depth_sample_xy(rgb_shape: tuple[int, int], depth_shape: tuple[int, int], p: LengthParams):
    """(x per RGB column, y per RGB row): where, in RGB px, the depth sample :func:`depth_in_rgb`
    gives each pixel was taken (the depth pixel's centre), for fits that must not smear the depth
    over the ~5 RGB px one depth pixel covers."""
    h, w = rgb_shape
    dh, dw = depth_shape
    xd, yd = _depth_index(rgb_shape, depth_shape, p)
    k = p.depth_f_px / p.rgb_f_px
    return (xd - (dw - 1) / 2) / k + (w - 1) / 2, (yd - (dh - 1) / 2) / k + (h - 1) / 2


def depth_edges(depth_mm: np.ndarray, cut_mm: float) -> np.ndarray:
    """Depth pixels with a neighbour more than ``cut_mm`` nearer or farther (or with no depth)."""
    P = np.pad(depth_mm, 1, constant_values=np.nan)
    c = P[1:-1, 1:-1]
    e = np.zeros(depth_mm.shape, bool)
    with np.errstate(invalid="ignore"):
        for sl in ((slice(None, -2), slice(1, -1)), (slice(2, None), slice(1, -1)),
                   (slice(1, -1), slice(None, -2)), (slice(1, -1), slice(2, None))):
            n = P[sl]
            e |= (np.abs(n - c) > cut_mm) & (n < c)  # mark the far side: the nearer leaf keeps its edge
    return e


def leaf_masks(rgb: np.ndarray, depth_mm: np.ndarray | None, p: LengthParams) -> tuple[np.ndarray, np.ndarray]:
    """(labels int32 of the RGB image, 0 = none; the plant mask before the opening)."""
    plant = plant_mask(rgb, p)
    se = np.ones((p.open_px, p.open_px), np.uint8)
    opened = cv2.morphologyEx(plant.astype(np.uint8), cv2.MORPH_OPEN, se).astype(bool)
    if depth_mm is not None and np.isfinite(depth_mm).any():
        cut = depth_in_rgb(depth_edges(depth_mm, p.depth_cut_mm).astype(np.float32), plant.shape, p) > 0
        opened &= ~cut
        opened = cv2.morphologyEx(opened.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
    lab, n = ndimage.label(opened)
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
