"""A leaf's depth as one quadratic surface (seeds 001/002), fitted robustly.

``Z = c0 + c1 x + c2 y + c3 x² + c4 xy + c5 y²`` by least squares, refitted on the
inliers (``|residual| <= max(k * 1.4826 MAD, floor_cm)``) a few times. Stereo depth on a
leaf has mismatches that are not spikes the 5x5 median catches (whole patches matched to
the background or the leaf behind); they are far from the leaf's smooth surface, so the
inliers of the robust quadric are what the LOESS fits.
"""

from __future__ import annotations

import numpy as np


def _design(x, y, scale):
    u, v = x / scale, y / scale
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], 1)


def fit_quadric(x, y, z, *, k: float = 3.0, floor_cm: float = 1.0, iters: int = 4):
    """(coefficients, inlier mask, scale); the coefficients evaluate with :func:`eval_quadric`."""
    x, y, z = (np.asarray(a, float) for a in (x, y, z))
    scale = max(float(np.ptp(x)), float(np.ptp(y)), 1.0)
    A = _design(x - x.mean(), y - y.mean(), scale)
    keep = np.isfinite(z)
    # Start from the median plane-free level: the first fit on points near the median depth.
    med = np.median(z[keep])
    mad = 1.4826 * np.median(np.abs(z[keep] - med)) + 1e-6
    keep &= np.abs(z - med) <= max(4 * mad, 3 * floor_cm)
    coef = np.zeros(6)
    coef[0] = med
    for _ in range(iters):
        if keep.sum() < 12:
            break
        Ak = A[keep]  # normal equations: 6 x 6, far faster than lstsq on thousands of rows
        coef = np.linalg.solve(Ak.T @ Ak + 1e-9 * np.eye(6), Ak.T @ z[keep])
        res = z - A @ coef
        s = 1.4826 * np.median(np.abs(res[keep]))
        new = np.abs(res) <= max(k * s, floor_cm)
        if (new == keep).all():
            break
        keep = new
    return (coef, x.mean(), y.mean(), scale), keep


def eval_quadric(model, x, y):
    coef, mx, my, scale = model
    return _design(np.asarray(x, float) - mx, np.asarray(y, float) - my, scale) @ coef
