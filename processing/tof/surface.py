"""Quadratic surface patches Z = f(X, Y) kept as moment sums, so a merge is an addition.

f(X, Y) = a x² + b xy + c y² + d x + e y + g with x, y the metric coordinates (cm) about a
fixed origin in units of 10 cm (well conditioned). Seed 001 eq. 1 fits the same kind of
model (without the xy term); a segment keeps (AᵀA, Aᵀz, zᵀz, n), so the fit of a union,
and the error of one segment's fit on another's points (seed 001 eqs. 2-3), come from
sums without touching the pixels again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UNIT_CM = 10.0  # x, y of the fit in units of 10 cm
N_COEF = 6
_QUAD = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])


def design(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n, 6) rows [x², xy, y², x, y, 1]."""
    return np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=-1)


@dataclass
class Moments:
    """Per-segment sums: AtA (K, 6, 6), Atz (K, 6), ztz (K,), n (K,)."""

    AtA: np.ndarray
    Atz: np.ndarray
    ztz: np.ndarray
    n: np.ndarray

    @classmethod
    def of_labels(cls, labels: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray, k: int) -> Moments:
        """Sums over the pixels of each label 1..k-1 (``labels`` 0 = none); x, y, z flat arrays."""
        A = design(x, y)
        w = labels
        AtA = np.empty((k, N_COEF, N_COEF))
        for i in range(N_COEF):
            for j in range(i, N_COEF):
                AtA[:, i, j] = AtA[:, j, i] = np.bincount(w, A[:, i] * A[:, j], minlength=k)
        Atz = np.stack([np.bincount(w, A[:, i] * z, minlength=k) for i in range(N_COEF)], axis=1)
        return cls(AtA, Atz, np.bincount(w, z * z, minlength=k), np.bincount(w, minlength=k).astype(float))


def fit(AtA: np.ndarray, Atz: np.ndarray, n: float, ridge: float) -> np.ndarray:
    """Least-squares coefficients; small segments fall back to a plane, then a constant."""
    if n < 3:
        return np.array([0, 0, 0, 0, 0, Atz[5] / max(n, 1.0)])
    keep = slice(3, None) if n < 8 else slice(None)  # a plane below 8 points
    M = AtA[keep, keep] + ridge * np.diag(_QUAD[keep])
    try:
        c = np.linalg.solve(M, Atz[keep])
    except np.linalg.LinAlgError:
        c = np.linalg.lstsq(M, Atz[keep], rcond=None)[0]
    out = np.zeros(N_COEF)
    out[keep] = c
    return out


def fit_many(AtA: np.ndarray, Atz: np.ndarray, n: np.ndarray, ridge: float) -> np.ndarray:
    """:func:`fit` of K sums at once ((K, 6, 6), (K, 6), (K,) -> (K, 6)): one batched solve
    instead of K small ones (the merging's first pass fits every segment and every edge)."""
    n = np.asarray(n, float)
    out = np.zeros((len(n), N_COEF))
    out[:, 5] = Atz[:, 5] / np.maximum(n, 1.0)  # n < 3: a constant
    for sel, keep in ((n >= 8, slice(None)), ((n >= 3) & (n < 8), slice(3, None))):
        if not sel.any():
            continue
        M = AtA[sel][:, keep, keep] + ridge * np.diag(_QUAD[keep])
        try:
            out[np.ix_(sel, range(N_COEF)[keep])] = np.linalg.solve(M, Atz[sel][:, keep, None])[..., 0]
        except np.linalg.LinAlgError:  # a singular one among them: each on its own
            for i in np.nonzero(sel)[0]:
                out[i] = fit(AtA[i], Atz[i], n[i], ridge)
    return out


def mse_many(coef: np.ndarray, AtA: np.ndarray, Atz: np.ndarray, ztz: np.ndarray, n: np.ndarray) -> np.ndarray:
    """:func:`mse` of K coefficient vectors on K sums."""
    sse = np.einsum("ki,kij,kj->k", coef, AtA, coef) - 2.0 * np.einsum("ki,ki->k", coef, Atz) + ztz
    return np.maximum(sse, 0.0) / np.maximum(n, 1.0)


def mse(coef: np.ndarray, AtA: np.ndarray, Atz: np.ndarray, ztz: float, n: float) -> float:
    """Mean square depth error (cm²) of ``coef`` over the points summed in (AtA, Atz, ztz, n)."""
    sse = float(coef @ AtA @ coef - 2.0 * coef @ Atz + ztz)
    return max(sse, 0.0) / max(n, 1.0)


def evaluate(coef: np.ndarray, x, y) -> np.ndarray:
    return design(np.asarray(x, float), np.asarray(y, float)) @ coef


def gradient(coef: np.ndarray, x, y) -> tuple[np.ndarray, np.ndarray]:
    """dZ/dX, dZ/dY (cm per cm) at fit coordinates (x, y)."""
    a, b, c, d, e, _ = coef
    return (2 * a * x + b * y + d) / UNIT_CM, (b * x + 2 * c * y + e) / UNIT_CM


def normal(coef: np.ndarray, x, y) -> np.ndarray:
    """Unit normal of Z = f(X, Y) at (x, y), pointing towards the camera (negative Z)."""
    gx, gy = gradient(coef, np.asarray(x, float), np.asarray(y, float))
    n = np.stack([gx, gy, -np.ones_like(gx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)
