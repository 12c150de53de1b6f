"""Dense stereo between two consecutive colour images of one rig, inside the ToF search range.

Data term: eq. 10, the truncated mean absolute RGB difference ``min(mean_c |I - I'|, T_d)``,
set to T_d where the candidate disparity is outside the pixel's [d_min, d_max] or its
partner pixel is outside the image (section 4.2). Instead of eq. 9's alpha-expansion over
the 4-neighbour smoothness term (eqs. 11-12) each cost slice is aggregated with a guided
filter (cost-volume filtering, guide = the reference image's grey levels): it smooths
inside uniform regions and stops at intensity edges, which is what eq. 12's ``n_v alpha_v``
versus ``alpha_v`` weights aim at. The winner per pixel (restricted to its own range) gets a
parabola fit on its neighbours' costs for sub-pixel disparity. Streaming over disparities,
so memory is a few images, not a cost volume.

Geometry: the partner image was taken after the trolley travelled ``sign * |s|``; a point at
reference pixel x appears at ``x - sign * d`` in it (eqs. 3-5: ``d = x_0 - x_1 = s f / Z``).
"""

from __future__ import annotations

import cv2
import numpy as np

from rigd.process.tof_range import DisparityRange

T_D = 20.0  # truncation of the data term, grey levels (seed 000 section 4.4)
RADIUS = 4  # guided-filter window radius, px
EPS = 1e-3  # guided-filter regulariser on (grey/255)^2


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


def match(ref: np.ndarray, partner: np.ndarray, rng: DisparityRange, sign: int = 1, *,
          t_d: float = T_D, radius: int = RADIUS, eps: float = EPS) -> np.ndarray:
    """Disparity (px, float32) of every reference pixel that has a ToF range; NaN elsewhere."""
    H, W = ref.shape[:2]
    a = ref.astype(np.float32)
    b = partner.astype(np.float32)
    out = np.full((H, W), np.nan, np.float32)
    valid = rng.valid
    if not valid.any():
        return out
    lo = int(np.floor(np.nanmin(rng.d_min[valid])))
    hi = int(np.ceil(np.nanmax(rng.d_max[valid])))
    lo = max(lo, 0)
    hi = min(hi, W - 1)
    gf = _GuidedFilter(a.mean(axis=2) / 255.0, radius, eps)
    dmin = np.where(valid, rng.d_min, np.inf)
    dmax = np.where(valid, rng.d_max, -np.inf)
    best = np.full((H, W), np.inf, np.float32)
    best_d = np.full((H, W), -1, np.int32)
    c_before = np.full((H, W), np.nan, np.float32)  # cost at best_d - 1
    c_after = np.full((H, W), np.nan, np.float32)  # cost at best_d + 1
    prev = np.full((H, W), np.inf, np.float32)
    td = np.float32(t_d)
    for d in range(lo, hi + 1):
        cost = np.full((H, W), td, np.float32)
        if sign > 0:  # ref x <-> partner x - d, defined for x >= d
            diff = np.abs(a[:, d:] - b[:, : W - d]).mean(axis=2)
            cost[:, d:] = np.minimum(diff, td)
        else:  # ref x <-> partner x + d
            diff = np.abs(a[:, : W - d] - b[:, d:]).mean(axis=2)
            cost[:, : W - d] = np.minimum(diff, td)
        inr = (d >= dmin) & (d <= dmax)
        cost[~inr] = td
        agg = gf(cost)
        agg[~inr] = np.inf
        # The previous winner's right-hand neighbour is this slice.
        just = best_d == d - 1
        c_after[just] = agg[just]
        better = agg < best
        best[better] = agg[better]
        best_d[better] = d
        c_before[better] = prev[better]
        c_after[better] = np.nan
        prev = agg
    have = best_d >= 0
    cm, c0, cp = c_before, best, c_after
    den = cm - 2 * c0 + cp
    ok = have & np.isfinite(cm) & np.isfinite(cp) & (den > 1e-6)
    off = np.zeros((H, W), np.float32)
    off[ok] = np.clip(0.5 * (cm[ok] - cp[ok]) / den[ok], -0.5, 0.5)
    out[have] = best_d[have] + off[have]
    return out


def depth_from_disparity(disp: np.ndarray, f: float, baseline_cm: float) -> np.ndarray:
    """Eq. 5 inverted: Z = |s| f / d (cm); NaN where there is no positive disparity."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(disp > 0, abs(baseline_cm) * f / disp, np.nan).astype(np.float32)
