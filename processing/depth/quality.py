"""Quality score of a disparity map against labelled leaf boundaries (seed 000 section 4.3).

``M(d)``: Canny's edge magnitude of the disparity — Gaussian derivative with sigma = 1 and
non-maximum suppression along the gradient (interpolated neighbours at radius ~1.5), the
magnitudes kept (no hysteresis: eqs. 16-17 average magnitudes, not a binary edge map).
- eq. 16 ``P_s`` = mean of ``M(d)`` over a leaf's surface (interior) pixels,
- eq. 17 ``S_e`` = mean of ``g * M(d)`` over its boundary pixels, g a 15 x 15 Gaussian
  with sigma 5 (thin, slightly displaced edges still count),
- eq. 18 ``S = S_e - P_s``; a method with the higher sum over the labelled leaves is better.

Labels: an int image of leaf ids (0 = no leaf), the simulator's truth ``colour_leaf_id`` or
a technician's label mask (docs/processing.md: PNG, 8 or 16 bit, one grey value per leaf,
0 elsewhere, the colour image's size). Pixels without a disparity (NaN, e.g. occluded)
take their nearest valid neighbour's value for the score only.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from processing.depth.occlusion import nearest_fill

SIGMA = 1.0  # Canny Gaussian (section 4.3)
G_SIZE, G_SIGMA = 15, 5.0  # g of eq. 17
MIN_LEAF_PX = 200  # labelled leaves smaller than this are not scored


def canny_magnitude(d: np.ndarray, sigma: float = SIGMA) -> np.ndarray:
    """Gradient magnitude of ``d`` (px per px) kept only at its non-maximum-suppressed ridges."""
    a = nearest_fill(d)
    gx = ndimage.gaussian_filter(a, sigma, order=(0, 1), mode="nearest")
    gy = ndimage.gaussian_filter(a, sigma, order=(1, 0), mode="nearest")
    mag = np.hypot(gx, gy)
    H, W = mag.shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(mag > 0, gx / mag, 0).astype(np.float32)
        uy = np.where(mag > 0, gy / mag, 0).astype(np.float32)
    m32 = mag.astype(np.float32)
    ahead = cv2.remap(m32, xx + ux, yy + uy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    behind = cv2.remap(m32, xx - ux, yy - uy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.where((m32 >= ahead) & (m32 >= behind), m32, 0).astype(np.float32)


def boundaries(labels: np.ndarray) -> np.ndarray:
    """Pixels of a leaf with a 4-neighbour of another label (its boundary)."""
    L = labels
    b = np.zeros(L.shape, bool)
    b[:, 1:] |= L[:, 1:] != L[:, :-1]
    b[:, :-1] |= L[:, :-1] != L[:, 1:]
    b[1:] |= L[1:] != L[:-1]
    b[:-1] |= L[:-1] != L[1:]
    return b & (L > 0)


@dataclass
class LeafScore:
    leaf: int
    S_e: float
    P_s: float

    @property
    def S(self) -> float:
        return self.S_e - self.P_s


def quality(disp: np.ndarray, labels: np.ndarray, min_px: int = MIN_LEAF_PX) -> list[LeafScore]:
    """Eqs. 16-18 for every labelled leaf of at least ``min_px`` pixels."""
    if disp.shape != labels.shape:
        raise ValueError(f"disparity {disp.shape} and labels {labels.shape} differ in size")
    M = canny_magnitude(disp)
    gM = cv2.GaussianBlur(M, (G_SIZE, G_SIZE), G_SIGMA, borderType=cv2.BORDER_REPLICATE)
    edge = boundaries(labels)
    out = []
    ids, counts = np.unique(labels[labels > 0], return_counts=True)
    for lid, c in zip(ids, counts):
        if c < min_px:
            continue
        m = labels == lid
        e, s = m & edge, m & ~edge
        if not e.any() or not s.any():
            continue
        out.append(LeafScore(int(lid), S_e=float(gM[e].mean()), P_s=float(M[s].mean())))
    return out


def total_score(disp: np.ndarray, labels: np.ndarray) -> float:
    """Sum of S over the labelled leaves (the section 4.4 objective)."""
    return float(sum(s.S for s in quality(disp, labels)))


def read_label_mask(path) -> np.ndarray:
    """A technician's label mask: PNG, 8/16-bit grey, one value per leaf, 0 = not labelled."""
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise ValueError(f"{path}: not a readable PNG label mask")
    if m.ndim != 2:
        raise ValueError(f"{path}: a label mask is single-channel (got {m.shape[2]} channels)")
    return m.astype(np.int32)
