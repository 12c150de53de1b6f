"""Left-right consistency (occlusion) check between a pair's two disparity maps.

A left pixel x with disparity d should land on a right pixel x - d whose own disparity
(right view: right pixel xr is at xr + d in the left image) is the same within ``tol`` px.
Where it is not, the pixel is occluded in the partner image or mismatched; it is marked,
never filled, so a leaf border next to an occlusion does not take the foreground's depth.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def inconsistent(d_left: np.ndarray, d_right: np.ndarray, tol: float) -> np.ndarray:
    """Boolean (H, W): left pixels failing the check (pixels without a disparity are not marked)."""
    H, W = d_left.shape
    have = np.isfinite(d_left)
    xs = np.broadcast_to(np.arange(W, dtype=np.float32), (H, W))
    xr = np.rint(xs - np.where(have, d_left, 0)).astype(np.int64)
    inside = have & (xr >= 0) & (xr < W)
    back = np.full((H, W), np.nan, np.float32)
    yy = np.broadcast_to(np.arange(H)[:, None], (H, W))
    back[inside] = d_right[yy[inside], xr[inside]]
    ok = inside & (np.abs(d_left - back) <= tol)
    return have & ~ok


def nearest_fill(d: np.ndarray) -> np.ndarray:
    """``d`` with each NaN replaced by its nearest valid pixel's value (for edge filters only:
    the depth itself stays marked). All NaN -> zeros."""
    bad = ~np.isfinite(d)
    if not bad.any():
        return d.astype(np.float32)
    if bad.all():
        return np.zeros(d.shape, np.float32)
    idx = ndimage.distance_transform_edt(bad, return_distances=False, return_indices=True)
    return d[tuple(idx)].astype(np.float32)
