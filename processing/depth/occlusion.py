"""Left-right consistency (occlusion) check between a pair's two disparity maps.

A left pixel x with disparity d should land on a right pixel x - d whose own disparity
(right view: right pixel xr is at xr + d in the left image) is the same within ``tol`` px.
Where it is not, the pixel is occluded in the partner image or mismatched; it is marked
(``MatchResult.occluded``, NaN in ``MatchResult.disparity``), so a leaf border next to an
occlusion does not take the foreground's depth. ``background_fill`` gives the marked pixels a
disparity from the farther surface for a disparity map over every pixel
(``MatchResult.filled``, what Middlebury evaluates); the mask stays with it.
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


def no_partner(d: np.ndarray) -> np.ndarray:
    """Boolean (H, W): pixels whose disparity points outside the partner image (x - d < 0,
    the left strip the partner camera does not see) or that have none."""
    W = d.shape[1]
    xs = np.arange(W, dtype=np.float32)[None, :]
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(d) | (np.rint(xs - d) < 0)


def background_fill(d: np.ndarray, strip: np.ndarray | None = None, tof_mid: np.ndarray | None = None) -> np.ndarray:
    """``d`` with every NaN given a disparity from the farther surface (the caller keeps the mask).

    An occluded pixel belongs to the surface behind the occluder: it takes the smaller of the
    nearest valid disparities left and right of it in its row (the background side; at the
    image border the one side there is). In the no-partner ``strip`` the data term of eq. 10
    is T_d for every candidate, so the stereo holds no evidence there and eq. 9's minimum is
    the valid side's label continued as a constant (wrong on a slanted surface); where the
    ToF gives a range there (``tof_mid``: its midpoint, NaN = none) that measurement is used
    instead. A row without any valid pixel stays NaN.
    """
    H, W = d.shape
    idx = np.broadcast_to(np.arange(W), (H, W))
    ok = np.isfinite(d)
    left = np.maximum.accumulate(np.where(ok, idx, -1), axis=1)
    right = np.minimum.accumulate(np.where(ok, idx, W)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(H)[:, None]
    lv = np.where(left >= 0, d[rows, np.clip(left, 0, W - 1)], np.inf)
    rv = np.where(right < W, d[rows, np.clip(right, 0, W - 1)], np.inf)
    fill = np.minimum(lv, rv)
    out = np.where(ok, d, np.where(np.isfinite(fill), fill, np.nan))
    if strip is not None and tof_mid is not None:
        use = ~ok & strip & np.isfinite(tof_mid)
        out = np.where(use, tof_mid, out)
    return out.astype(np.float32)
