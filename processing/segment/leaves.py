"""Leaf segmentation from a colour image and its disparity (seed 000 section 5).

1. Plant mask: excess green ``2g - r - b > EXG_T`` on chromaticities (r = R/(R+G+B) ...),
   brightness > ``MIN_GREY`` (the flash-lit plants against the dark background); pixels
   the left-right check left without a disparity still count (colour decides).
2. Combined edges (eq. 19): ``M = gamma M(I) + (1 - gamma) M(d)``, gamma = 0.4, with
   M(I) the Sobel magnitude summed over CIELAB channels and M(d) that of the (3x3-median)
   disparity, each scaled to [0, 1] by ``EDGE_I`` / ``EDGE_D`` and clipped (the paper's
   Canny magnitudes are unnormalised; scaling makes T_c mean the same in every image).
3. Region growing: the plant pixels with ``M < T_c`` (T_c = 0.5) form the leaf interiors;
   an opening with a disk of radius ``OPEN_R`` cuts off stems and petioles (green too);
   4-connected interiors of at least ``MIN_PX`` pixels are leaves, visited nearest first
   (largest median disparity, as Table 1 visits the nearest plane first), and each grows
   back over the edge pixels of the plant mask up to ``GROW_PX`` px from its interior.
   A colour edge alone (at most gamma = 0.4) never splits a leaf; a depth step does.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from processing.depth.occlusion import nearest_fill
from processing.params import Params

# Defaults live in processing.params (one place); module names kept for readers of this file.
_D = Params()
EXG_T = _D.exg_t
MIN_GREY = _D.min_grey  # flash-lit leaves are dark (median ~25 grey levels), the background ~3
GAMMA = _D.gamma
T_C = _D.T_c
EDGE_I = _D.edge_i  # Lab Sobel magnitude (summed over L, a, b) that counts as a full edge
EDGE_D = _D.edge_d  # disparity px per px that counts as a full depth edge
MIN_PX = _D.min_px
OPEN_R = _D.open_r  # px: opening radius that removes stems and petioles (~14 px wide) from the interiors
GROW_PX = _D.grow_px


@dataclass
class Leaf:
    label: int  # 1.. in the label image
    mask: np.ndarray  # (H, W) bool
    pixels: int
    median_disparity: float
    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive)


def excess_green(rgb: np.ndarray) -> np.ndarray:
    c = rgb.astype(np.float32)
    s = c.sum(axis=2) + 1e-6
    r, g, b = c[..., 0] / s, c[..., 1] / s, c[..., 2] / s
    return 2 * g - r - b


def _sobel_mag(a: np.ndarray) -> np.ndarray:
    gx = cv2.Sobel(a, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(a, cv2.CV_32F, 0, 1, ksize=3)
    return np.sqrt(gx * gx + gy * gy) / 4.0  # Sobel's 3x3 gain is 4: per-pixel units


def combined_edges(rgb: np.ndarray, disp: np.ndarray, gamma: float = GAMMA, edge_i: float = EDGE_I,
                   edge_d: float = EDGE_D) -> np.ndarray:
    """Eq. 19 with both magnitudes scaled to [0, 1]."""
    lab = cv2.cvtColor(cv2.GaussianBlur(rgb, (5, 5), 1.0), cv2.COLOR_RGB2LAB).astype(np.float32)
    mi = sum(_sobel_mag(lab[..., c]) for c in range(3))
    # Marked pixels (no disparity) take their nearest neighbour's: a hole is not a depth edge.
    d = cv2.medianBlur(nearest_fill(disp), 3)
    md = _sobel_mag(d)
    return gamma * np.minimum(mi / edge_i, 1) + (1 - gamma) * np.minimum(md / edge_d, 1)


def plant_mask(rgb: np.ndarray, disp: np.ndarray, exg_t: float = EXG_T, min_grey: float = MIN_GREY,
               d_far: float | None = None) -> np.ndarray:
    """Green, lit pixels; with ``d_far`` (the disparity of the farthest plant depth) a pixel whose
    disparity says it is farther is background — the greenhouse's green far wall and other rows."""
    grey = rgb.astype(np.float32).mean(axis=2)
    # Disparity is not required: pixels the left-right check marked are plant pixels by colour.
    m = (excess_green(rgb) > exg_t) & (grey > min_grey)
    if d_far is not None:
        with np.errstate(invalid="ignore"):
            m &= ~(disp < d_far)
    return m


def segment(rgb: np.ndarray, disp: np.ndarray, *, gamma: float = GAMMA, t_c: float = T_C,
            min_px: int = MIN_PX, grow_px: int = GROW_PX, open_r: int = OPEN_R,
            params: Params | None = None, d_far: float | None = None) -> tuple[np.ndarray, list[Leaf]]:
    """Label image (int32, 0 = no leaf) and the leaves, nearest first (``params`` overrides the keywords)."""
    exg_t, min_grey, edge_i, edge_d = EXG_T, MIN_GREY, EDGE_I, EDGE_D
    if params is not None:
        gamma, t_c, min_px, grow_px, open_r = params.gamma, params.T_c, params.min_px, params.grow_px, params.open_r
        exg_t, min_grey, edge_i, edge_d = params.exg_t, params.min_grey, params.edge_i, params.edge_d
    plant = plant_mask(rgb, disp, exg_t, min_grey, d_far)
    edges = combined_edges(rgb, disp, gamma, edge_i, edge_d)
    interior = (plant & (edges < t_c)).astype(np.uint8)
    if open_r > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_r + 1, 2 * open_r + 1))
        interior = cv2.morphologyEx(interior, cv2.MORPH_OPEN, k)
    n, lab = cv2.connectedComponents(interior, connectivity=4)
    counts = np.bincount(lab.ravel(), minlength=n)
    keep = [i for i in range(1, n) if counts[i] >= min_px]
    seeds = np.zeros(lab.shape, np.int32)
    med = {}
    for i in keep:
        m = lab == i
        v = disp[m]
        v = v[np.isfinite(v)]
        med[i] = float(np.median(v)) if v.size else float("nan")
    order = sorted(keep, key=lambda i: -med[i] if np.isfinite(med[i]) else np.inf)
    for new, i in enumerate(order, 1):
        seeds[lab == i] = new
    # Grow: every plant pixel not in an interior joins the nearest interior within grow_px.
    labels = seeds.copy()
    if order:
        free = (seeds == 0).astype(np.uint8)
        dist, idx = cv2.distanceTransformWithLabels(free, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
        ys, xs = np.nonzero(seeds == 0)
        # Map each Voronoi pixel label back to the seed's leaf label.
        zy, zx = np.nonzero(seeds > 0)
        lut = np.zeros(idx.max() + 1, np.int32)
        lut[idx[zy, zx]] = seeds[zy, zx]
        grow = plant & (seeds == 0) & (dist <= grow_px)
        labels[grow] = lut[idx[grow]]
    leaves = []
    for new, i in enumerate(order, 1):
        m = labels == new
        ys, xs = np.nonzero(m)
        leaves.append(Leaf(label=new, mask=m, pixels=int(m.sum()), median_disparity=med[i],
                           bbox=(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)))
    return labels, leaves
