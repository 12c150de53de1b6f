"""One reference image's depth: ToF range (eqs. 13-15) -> match (eq. 9) -> left-right check -> Z.

The partner image was taken after the trolley travelled ``baseline_cm`` (negative when the
partner is the previous trigger); a point at reference x appears at ``x - sign * d`` in it
(eqs. 3-5: ``d = x_0 - x_1 = s f / Z``). For sign -1 both images are mirrored so the
matcher always sees the Middlebury convention.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from calibration.models import ColourModel, ToFModel
from processing.depth.tof_range import range_for
from processing.params import Params
from processing.stereo import MatchResult, match_detail


@dataclass
class DepthImage:
    disparity: np.ndarray  # float32 px, NaN = none (incl. failed left-right check)
    z_cm: np.ndarray  # float32 cm, NaN = none
    match: MatchResult
    tof_share: float  # share of colour pixels with a ToF range (the rest: full-range fallback)
    seconds: float
    tof_dropped: int = 0  # ToF pixels dropped as nearer than z_near_cm (flying pixels, tof_range.py)


def depth_from_disparity(disp: np.ndarray, f: float, baseline_cm: float) -> np.ndarray:
    """Eq. 5 inverted: Z = |s| f / d (cm); NaN where there is no positive disparity."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(disp > 0, abs(baseline_cm) * f / disp, np.nan).astype(np.float32)


def depth_image(ref: np.ndarray, partner: np.ndarray, dist_m: np.ndarray | None, cm: ColourModel, tm: ToFModel,
                baseline_cm: float, params: Params | None = None, method: str | None = None) -> DepthImage:
    p = params or Params()
    t0 = time.perf_counter()
    s = abs(float(baseline_cm))
    mirror = baseline_cm < 0
    d_min = d_max = None
    overrides = {}
    dropped = 0
    if p.use_tof and dist_m is not None:
        rng = range_for(dist_m, cm, tm, s, p)
        d_min, d_max, dropped = rng.d_min, rng.d_max, rng.n_dropped
    if d_min is None or not np.isfinite(d_min).any():
        # No ToF range anywhere: the row's whole depth span (the paper's GC baseline).
        d_min = d_max = None
        overrides = dict(d_full_min=p.d_full_min if p.d_full_min is not None else s * cm.f / p.z_far_cm,
                         d_full_max=p.d_full_max if p.d_full_max is not None else s * cm.f / p.z_near_cm)
    pp = p.model_copy(update=overrides) if overrides else p
    if mirror:
        ref, partner = ref[:, ::-1], partner[:, ::-1]
        if d_min is not None:
            d_min, d_max = d_min[:, ::-1], d_max[:, ::-1]
    m = match_detail(np.ascontiguousarray(ref), np.ascontiguousarray(partner), d_min, d_max, method, pp)
    if mirror:
        for k in ("disparity", "filled", "raw", "occluded", "no_partner", "has_range"):
            setattr(m, k, np.ascontiguousarray(getattr(m, k)[:, ::-1]))
        m.right = np.ascontiguousarray(m.right[:, ::-1])  # (in the mirrored frame's convention)
    z = depth_from_disparity(m.disparity, cm.f, s)
    return DepthImage(disparity=m.disparity, z_cm=z, match=m, tof_share=float(m.has_range.mean()),
                      seconds=time.perf_counter() - t0, tof_dropped=dropped)
