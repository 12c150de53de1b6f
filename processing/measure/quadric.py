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


def fit_quadric(x, y, z, *, k: float = 3.0, floor_cm: float = 1.0, iters: int = 4, start=None):
    """(coefficients, inlier mask, scale); the coefficients evaluate with :func:`eval_quadric`.
    ``start``: the first fit's points (e.g. :func:`ransac_plane`'s inliers) instead of those near
    the median depth."""
    x, y, z = (np.asarray(a, float) for a in (x, y, z))
    scale = max(float(np.ptp(x)), float(np.ptp(y)), 1.0)
    A = _design(x - x.mean(), y - y.mean(), scale)
    keep = np.isfinite(z)
    # Start from the median plane-free level: the first fit on points near the median depth.
    med = np.median(z[keep])
    mad = 1.4826 * np.median(np.abs(z[keep] - med)) + 1e-6
    keep &= np.abs(z - med) <= max(4 * mad, 3 * floor_cm) if start is None else np.asarray(start, bool)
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


def ransac_plane(x, y, z, tol: float, *, n_hyp: int = 128, n_sample: int = 600, seed: int = 0) -> np.ndarray:
    """Inlier mask (|z - plane| <= tol) of the plane through three of the points that most points
    lie near. Stereo depth on a leaf can be mostly wrong (patches matched to the background or the
    leaf behind: the median of the depths is then off the leaf); the leaf is still the one surface
    many of the depths agree on, where wrong matches scatter. Fixed seed: the same input, the same
    answer."""
    x, y, z = (np.asarray(a, float) for a in (x, y, z))
    n = len(z)
    if n < 3:
        return np.ones(n, bool)
    rng = np.random.default_rng(seed)
    sub = rng.choice(n, min(n, n_sample), replace=False)
    xs, ys, zs = x[sub], y[sub], z[sub]
    tri = rng.integers(0, len(sub), size=(n_hyp, 3))
    p0 = np.stack([xs[tri[:, 0]], ys[tri[:, 0]], zs[tri[:, 0]]], 1)
    u = np.stack([xs[tri[:, 1]], ys[tri[:, 1]], zs[tri[:, 1]]], 1) - p0
    v = np.stack([xs[tri[:, 2]], ys[tri[:, 2]], zs[tri[:, 2]]], 1) - p0
    nrm = np.cross(u, v)  # plane: nrm . (p - p0) = 0, z = p0z - (nx (x - x0) + ny (y - y0)) / nz
    ok = np.abs(nrm[:, 2]) > 1e-9 * (np.linalg.norm(nrm, axis=1) + 1e-12)
    if not ok.any():
        return np.abs(z - np.median(z)) <= tol
    nrm, p0 = nrm[ok], p0[ok]
    gx, gy = -nrm[:, 0] / nrm[:, 2], -nrm[:, 1] / nrm[:, 2]
    pred = p0[:, 2:3] + gx[:, None] * (xs[None] - p0[:, 0:1]) + gy[:, None] * (ys[None] - p0[:, 1:2])
    best = int(np.argmax((np.abs(zs[None] - pred) <= tol).sum(1)))
    return np.abs(z - (p0[best, 2] + gx[best] * (x - p0[best, 0]) + gy[best] * (y - p0[best, 1]))) <= tol
