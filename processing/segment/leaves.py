"""Leaf segmentation from a colour image and its disparity (seed 000 section 5).

``segment()`` runs ``params.segment_method``: ``watershed`` (default, ``segment/watershed.py``),
``table1`` (the paper's Table 1 as written, ``segment/table1.py``) or ``interiors`` (the first
version, below). This module holds what they share: the plant mask, the edges, the growing and
the :class:`Leaf` list. The ``interiors`` method:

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


def lab_image(rgb: np.ndarray) -> np.ndarray:
    """CIELAB (OpenCV's 8-bit scaling) of the lightly blurred image, float32."""
    return cv2.cvtColor(cv2.GaussianBlur(rgb, (5, 5), 1.0), cv2.COLOR_RGB2LAB).astype(np.float32)


def colour_edges(rgb: np.ndarray, edge_i: float = EDGE_I, lab: np.ndarray | None = None) -> np.ndarray:
    """M(I): Sobel magnitude summed over the CIELAB channels, scaled to [0, 1] by ``edge_i``."""
    lab = lab_image(rgb) if lab is None else lab
    return np.minimum(sum(_sobel_mag(lab[..., c]) for c in range(3)) / edge_i, 1)


def combined_edges(rgb: np.ndarray, disp: np.ndarray, gamma: float = GAMMA, edge_i: float = EDGE_I,
                   edge_d: float = EDGE_D) -> np.ndarray:
    """Eq. 19 with both magnitudes scaled to [0, 1]."""
    mi = colour_edges(rgb, edge_i)
    # Marked pixels (no disparity) take their nearest neighbour's: a hole is not a depth edge.
    d = cv2.medianBlur(nearest_fill(disp), 3)
    md = _sobel_mag(d)
    return gamma * mi + (1 - gamma) * np.minimum(md / edge_d, 1)


def green_lit(rgb: np.ndarray, exg_t: float, min_grey: float) -> np.ndarray:
    """``excess_green > exg_t`` and mean grey > ``min_grey``, in integer arithmetic (no division):
    2G - R - B > exg_t (R + G + B) and R + G + B > 3 min_grey."""
    c = rgb.astype(np.int16)
    s = c[..., 0] + c[..., 1] + c[..., 2]
    exg = 2 * c[..., 1] - c[..., 0] - c[..., 2]
    return (exg > exg_t * s) & (s > 3 * min_grey)


def plant_mask(rgb: np.ndarray, disp: np.ndarray, exg_t: float = EXG_T, min_grey: float = MIN_GREY,
               d_far: float | None = None) -> np.ndarray:
    """Green, lit pixels; with ``d_far`` (the disparity of the farthest plant depth) a pixel whose
    disparity says it is farther is background — the greenhouse's green far wall and other rows."""
    # Disparity is not required: pixels the left-right check marked are plant pixels by colour.
    m = green_lit(rgb, exg_t, min_grey)
    if d_far is not None:
        with np.errstate(invalid="ignore"):
            m &= ~(disp < d_far)
    return m


def opened(mask: np.ndarray, r: int) -> np.ndarray:
    """Morphological opening with a disk of radius ``r`` (uint8 in and out; r <= 0: ``mask``):
    cuts stems and petioles off the leaf interiors."""
    if r <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)


def near_share(disp: np.ndarray, d_far: float, win: int) -> np.ndarray:
    """Share of the pixels with a disparity in a ``win`` x ``win`` window that are nearer than
    ``d_far`` (1 where the window has none): a region vote where the per-pixel disparity is
    missing or wrong (the greenhouse's green wall and next row pass the colour test)."""
    valid = np.isfinite(disp)
    near = (valid & (disp >= d_far)).astype(np.float32)
    nv = cv2.boxFilter(valid.astype(np.float32), -1, (win, win), normalize=False)
    nn = cv2.boxFilter(near, -1, (win, win), normalize=False)
    return np.where(nv > 0, nn / np.maximum(nv, 1e-6), 1.0)


def grow_into(seeds: np.ndarray, allowed: np.ndarray, grow_px: float) -> np.ndarray:
    """Every ``allowed`` pixel outside the seeds joins the nearest seed within ``grow_px``."""
    labels = seeds.copy()
    if not (seeds > 0).any():
        return labels
    free = (seeds == 0).astype(np.uint8)
    dist, idx = cv2.distanceTransformWithLabels(free, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    # Map each Voronoi pixel label back to the seed's label.
    zy, zx = np.nonzero(seeds > 0)
    lut = np.zeros(idx.max() + 1, np.int32)
    lut[idx[zy, zx]] = seeds[zy, zx]
    grow = allowed & (seeds == 0) & (dist <= grow_px)
    labels[grow] = lut[idx[grow]]
    return labels


def leaves_from_labels(labels: np.ndarray, disp: np.ndarray, min_px: int = 1) -> tuple[np.ndarray, list[Leaf]]:
    """Relabel 1.. nearest first (largest median disparity; none last), dropping regions under ``min_px``."""
    from scipy.ndimage import find_objects

    n = int(labels.max()) + 1
    counts = np.bincount(labels.ravel(), minlength=n)
    boxes = find_objects(labels)
    keep = [i for i in range(1, n) if counts[i] >= min_px]
    med = {}
    for i in keep:
        sl = boxes[i - 1]
        v = disp[sl][labels[sl] == i]
        v = v[np.isfinite(v)]
        med[i] = float(np.median(v)) if v.size else float("nan")
    order = sorted(keep, key=lambda i: -med[i] if np.isfinite(med[i]) else np.inf)
    lut = np.zeros(n, np.int32)
    lut[order] = np.arange(1, len(order) + 1)
    out = lut[labels]
    leaves = []
    for new, i in enumerate(order, 1):
        sl = boxes[i - 1]
        m = np.zeros(labels.shape, bool)
        m[sl] = out[sl] == new
        (y0, y1), (x0, x1) = ((s.start, s.stop) for s in sl)
        leaves.append(Leaf(label=new, mask=m, pixels=int(counts[i]), median_disparity=med[i], bbox=(x0, y0, x1, y1)))
    return out, leaves


def segment(rgb: np.ndarray, disp: np.ndarray, *, gamma: float = GAMMA, t_c: float = T_C,
            min_px: int = MIN_PX, grow_px: int = GROW_PX, open_r: int = OPEN_R,
            params: Params | None = None, d_far: float | None = None) -> tuple[np.ndarray, list[Leaf]]:
    """Label image (int32, 0 = no leaf) and the leaves, nearest first (``params`` overrides the keywords
    and chooses the method; without ``params`` the defaults' method runs)."""
    p = params if params is not None else _D.model_copy(update=dict(gamma=gamma, T_c=t_c, min_px=min_px,
                                                                     grow_px=grow_px, open_r=open_r))
    if p.segment_method == "watershed":
        from processing.segment.watershed import segment_watershed

        labels = segment_watershed(rgb, disp, p, d_far)
    elif p.segment_method == "table1":
        from processing.segment.table1 import segment_table1

        plant = plant_mask(rgb, disp, p.exg_t, p.min_grey, d_far)
        edges = combined_edges(rgb, disp, p.gamma, p.edge_i, p.edge_d)
        labels = segment_table1(plant, disp, edges, t_c=p.T_c, plane_tol=p.plane_tol, min_px=p.min_px,
                                max_seeds=p.max_seeds, d_far=d_far)
    else:
        labels = _segment_interiors(rgb, disp, p, d_far)
    return leaves_from_labels(labels, disp, p.min_px if p.segment_method == "watershed" else 1)


def _segment_interiors(rgb: np.ndarray, disp: np.ndarray, p: Params, d_far: float | None) -> np.ndarray:
    plant = plant_mask(rgb, disp, p.exg_t, p.min_grey, d_far)
    edges = combined_edges(rgb, disp, p.gamma, p.edge_i, p.edge_d)
    interior = opened((plant & (edges < p.T_c)).astype(np.uint8), p.open_r)
    n, lab = cv2.connectedComponents(interior, connectivity=4)
    counts = np.bincount(lab.ravel(), minlength=n)
    small = counts < p.min_px
    small[0] = True
    lab[small[lab]] = 0
    return grow_into(lab, plant, p.grow_px)
