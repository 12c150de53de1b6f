"""A smooth surface through one leaf's depths: 1/Z quadratic in the normalised image coordinates
(exact for a plane; the quadratic terms take droop and cup), fitted robustly. Shared by the
3-D lifting (measure.py) and the split of touching leaves at one depth (leaves.py)."""

from __future__ import annotations

import numpy as np


def _design(xy: np.ndarray, shape: tuple[int, int], f: float, terms: int) -> np.ndarray:
    h, w = shape
    u, v = (xy[:, 0] - (w - 1) / 2) / f, (xy[:, 1] - (h - 1) / 2) / f
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], 1)[:, :terms]


def fit_inverse_depth(xy: np.ndarray, z_mm: np.ndarray, shape: tuple[int, int], f: float) -> np.ndarray | None:
    """Coefficients of 1/Z (6: quadratic; 3: a plane when fewer than 60 depths), refitted twice
    without the depths more than 3 robust sigmas off (mixed pixels at the border, the leaf
    behind). None = too few depths."""
    if len(z_mm) < 12:
        return None
    A = _design(xy, shape, f, 6 if len(z_mm) >= 60 else 3)
    y = 1.0 / z_mm
    keep = np.ones(len(y), bool)
    for _ in range(3):
        coef = np.linalg.lstsq(A[keep], y[keep], rcond=None)[0]
        res = 1.0 / (A @ coef) - z_mm
        sig = max(1.4826 * float(np.median(np.abs(res[keep] - np.median(res[keep])))), 1.0)
        keep = np.abs(res) <= 3.0 * sig
        if keep.sum() < A.shape[1] * 2:
            return None
    return coef


def surface_depth(coef: np.ndarray, xy: np.ndarray, shape: tuple[int, int], f: float) -> np.ndarray:
    """Z (mm) of the fitted surface at RGB pixels ``xy`` (N, 2)."""
    return 1.0 / (_design(xy.astype(float), shape, f, len(coef)) @ coef)
