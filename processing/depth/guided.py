"""Guided-filter cost aggregation (the first matcher, kept as a comparison method).

Data term: eq. 10 as in ``energy.py`` (T_d outside the pixel's range or the partner image).
Instead of minimising eq. 9, each cost slice is filtered with a guided filter (cost-volume
filtering, guide = the left image's grey levels): it smooths inside uniform regions and
stops at intensity edges, the intent of eq. 12's weights, but a local method, so T_k,
alpha_v, n_v and T_e are not used. Winner-take-all inside the pixel's own range, parabola
sub-pixel. Streams over disparities: memory of a few images, not a cost volume. The right
view's winner (for the left-right check) is tracked from the same slices.
"""

from __future__ import annotations

import cv2
import numpy as np


def _box(a: np.ndarray, r: int) -> np.ndarray:
    return cv2.boxFilter(a, cv2.CV_32F, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_REFLECT)


class _GuidedFilter:
    def __init__(self, guide: np.ndarray, r: int, eps: float):
        self.I, self.r = guide, r
        self.mI = _box(guide, r)
        self.den = _box(guide * guide, r) - self.mI * self.mI + np.float32(eps)

    def __call__(self, p: np.ndarray) -> np.ndarray:
        mp = _box(p, self.r)
        a = (_box(self.I * p, self.r) - self.mI * mp) / self.den
        b = mp - a * self.mI
        return _box(a, self.r) * self.I + _box(b, self.r)


def guided_match(left: np.ndarray, right: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, t_d: float,
                 radius: int, eps: float, data_term: str = "abs") -> tuple[np.ndarray, np.ndarray]:
    """(left disparity with sub-pixel, right-view integer disparity), NaN where none.

    ``data_term``: "abs" (eq. 10) or "census" (depth/census.py), both truncated at T_d."""
    H, W = left.shape[:2]
    a = left.astype(np.float32)
    b = right.astype(np.float32)
    gf = _GuidedFilter(a.mean(axis=2) / 255.0, radius, eps)
    best = np.full((H, W), np.inf, np.float32)
    best_d = np.full((H, W), -(10 ** 6), np.int32)
    c_before = np.full((H, W), np.nan, np.float32)  # cost at best_d - 1
    c_after = np.full((H, W), np.nan, np.float32)  # cost at best_d + 1
    prev = np.full((H, W), np.inf, np.float32)
    best_r = np.full((H, W), np.inf, np.float32)
    dr = np.full((H, W), np.nan, np.float32)
    td = np.float32(t_d)
    if data_term == "census":
        from processing.depth.census import census_slice, codes_of, half_bits

        ca, cb, hb = codes_of(a), codes_of(b), half_bits()
    for d in range(int(lo.min()), int(hi.max()) + 1):
        cost = np.full((H, W), td, np.float32)
        if data_term == "census":
            if -W < d < W:
                cost = census_slice(ca, cb, d, float(t_d), hb)
        elif 0 <= d < W:
            cost[:, d:] = np.minimum(np.abs(a[:, d:] - b[:, : W - d]).mean(axis=2), td)
        elif -W < d < 0:
            cost[:, : W + d] = np.minimum(np.abs(a[:, : W + d] - b[:, -d:]).mean(axis=2), td)
        xs = np.arange(W)
        inr = (d >= lo) & (d <= hi) & ((xs - d >= 0) & (xs - d < W))[None, :]
        cost[~inr] = td
        agg = gf(cost)
        agg[~inr] = np.inf
        just = best_d == d - 1
        c_after[just] = agg[just]
        better = agg < best
        best[better] = agg[better]
        best_d[better] = d
        c_before[better] = prev[better]
        c_after[better] = np.nan
        prev = agg
        # right pixel xr = x - d sees this slice at left x
        if 0 <= d < W:
            sl, sr = agg[:, d:], best_r[:, : W - d]
            upd = sl < sr
            sr[upd] = sl[upd]
            dr[:, : W - d][upd] = d
        elif -W < d < 0:
            sl, sr = agg[:, : W + d], best_r[:, -d:]
            upd = sl < sr
            sr[upd] = sl[upd]
            dr[:, -d:][upd] = d
    have = np.isfinite(best)
    den = c_before - 2 * best + c_after
    ok = have & np.isfinite(c_before) & np.isfinite(c_after) & (den > 1e-6)
    off = np.zeros((H, W), np.float32)
    off[ok] = np.clip(0.5 * (c_before[ok] - c_after[ok]) / den[ok], -0.5, 0.5)
    out = np.full((H, W), np.nan, np.float32)
    out[have] = best_d[have] + off[have]
    return out, dr
