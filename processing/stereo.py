"""Public matcher: ``match(left, right, d_min=None, d_max=None, method=..., params=None)``.

Arrays in, array out. ``left``/``right``: (H, W, 3) uint8 of one size (either channel order:
eqs. 10 and 12 treat the channels alike). A point at x in ``left`` is at x - d in ``right``
(Middlebury convention). ``d_min``/``d_max``: scalars or (H, W) arrays of the search range
per pixel (NaN = no range there -> the full range, section 4.2); ``None`` = full range
everywhere. The full range is ``params.d_full_min .. d_full_max``, by default the widest
range the given arrays span. Returns float32 disparity, NaN where there is none (no partner
pixel inside the image, or failed left-right check when ``params.lr_tol > 0``); with
``fill=True`` those pixels instead get the farther surface's disparity (or, in the left strip
without a partner, the ToF range's midpoint; ``occlusion.background_fill``), so every pixel
has one. ``match_detail`` returns both maps, the mask of the marked pixels and the
intermediate maps (runner, benches, tests).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from processing.depth.energy import energy, terms
from processing.depth.occlusion import background_fill, inconsistent, no_partner
from processing.depth.subpixel import plateau_subpixel
from processing.errors import ProcessingError
from processing.params import METHODS, Params, make_params

MAX_LABELS = 512  # more candidate disparities than this is a mistake (memory: H x W x n floats)


@dataclass
class MatchResult:
    disparity: np.ndarray  # float32, NaN = none (after the left-right check)
    filled: np.ndarray  # float32: ``disparity`` with its NaN from the background side (occlusion.background_fill)
    raw: np.ndarray  # float32 before the left-right check
    right: np.ndarray  # float32 right-view disparity (integer), NaN = none
    occluded: np.ndarray  # bool: failed the left-right check (marked NaN in ``disparity``)
    no_partner: np.ndarray  # bool: the raw disparity points outside the partner image (the left strip)
    has_range: np.ndarray  # bool: the pixel had its own (ToF) range; False = full-range fallback
    full_range: tuple[int, int]
    labels: tuple[int, int]  # d0, n: the integer disparities searched
    energy: float | None  # eq. 9 of the integer solution (when asked)
    seconds: float
    method: str


def _image(a, name: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ProcessingError(f"{name}: expected an (H, W, 3) colour image, got shape {a.shape}")
    if a.dtype != np.uint8:
        raise ProcessingError(f"{name}: expected uint8 pixels, got {a.dtype}")
    if min(a.shape[:2]) < 2:
        raise ProcessingError(f"{name}: image of {a.shape[1]} x {a.shape[0]} px is too small")
    return a


def _range_array(v, name: str, shape) -> np.ndarray | None:
    if v is None:
        return None
    a = np.asarray(v, np.float32)
    if a.ndim == 0:
        if not np.isfinite(a):
            raise ProcessingError(f"{name}={float(a)}: a scalar range must be finite")
        return np.full(shape, float(a), np.float32)
    if a.shape != tuple(shape):
        raise ProcessingError(f"{name}: shape {a.shape} does not match the images' {tuple(shape)}")
    return a


def resolve_range(shape, d_min, d_max, p: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """Integer label bounds lo, hi per pixel (full-range fallback filled in), has_range, full range."""
    lo_f = _range_array(d_min, "d_min", shape)
    hi_f = _range_array(d_max, "d_max", shape)
    if (lo_f is None) != (hi_f is None):
        raise ProcessingError("give both d_min and d_max, or neither")
    if lo_f is None:
        have = np.zeros(shape, bool)
    else:
        have = np.isfinite(lo_f) & np.isfinite(hi_f)
        bad = have & (lo_f > hi_f)
        if bad.any():
            y, x = map(int, np.argwhere(bad)[0])
            raise ProcessingError(f"d_min > d_max at {int(bad.sum())} pixels (first: row {y}, column {x}: "
                                  f"d_min={lo_f[y, x]:g} > d_max={hi_f[y, x]:g})")
    f_lo = p.d_full_min if p.d_full_min is not None else (float(np.min(lo_f[have])) if have.any() else None)
    f_hi = p.d_full_max if p.d_full_max is not None else (float(np.max(hi_f[have])) if have.any() else None)
    if f_lo is None or f_hi is None:
        raise ProcessingError("no disparity range: give d_min/d_max, or the full range as params "
                              "d_full_min/d_full_max")
    full = (math.ceil(f_lo), math.floor(f_hi))
    if full[0] > full[1]:
        raise ProcessingError(f"empty full disparity range [{f_lo:g}, {f_hi:g}] (no integer disparity in it)")
    lo = np.full(shape, full[0], np.int32)
    hi = np.full(shape, full[1], np.int32)
    if have.any():
        lo[have] = np.ceil(lo_f[have]).astype(np.int32)
        hi[have] = np.floor(hi_f[have]).astype(np.int32)
        empty = have & (lo > hi)
        if empty.any():
            y, x = map(int, np.argwhere(empty)[0])
            raise ProcessingError(f"empty search range at {int(empty.sum())} pixels (first: row {y}, column {x}: "
                                  f"[{lo_f[y, x]:g}, {hi_f[y, x]:g}] holds no integer disparity)")
    n = int(hi.max()) - int(lo.min()) + 1
    if n > MAX_LABELS:
        raise ProcessingError(f"disparity range {int(lo.min())}..{int(hi.max())} has {n} labels "
                              f"(at most {MAX_LABELS}); narrow d_min/d_max or d_full_min/d_full_max")
    return lo, hi, have, full


def match_detail(left, right, d_min=None, d_max=None, method: str | None = None,
                 params: Params | dict | None = None, *, want_energy: bool = False) -> MatchResult:
    p = make_params(params)
    method = method or p.method
    if method not in METHODS:
        raise ProcessingError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    L = _image(left, "left")
    R = _image(right, "right")
    if L.shape != R.shape:
        raise ProcessingError(f"left is {L.shape[1]} x {L.shape[0]} px but right is {R.shape[1]} x {R.shape[0]} px; "
                              "the pair must have one size")
    shape = L.shape[:2]
    lo, hi, have, full = resolve_range(shape, d_min, d_max, p)
    d0, n = int(lo.min()), int(hi.max()) - int(lo.min()) + 1
    t0 = time.perf_counter()
    e = None
    if method == "guided":
        from processing.depth.guided import guided_match

        raw, dr = guided_match(L, R, lo, hi, t_d=p.T_d, radius=p.gf_radius, eps=p.gf_eps,
                               data_term=p.data_term)
        if want_energy:
            C, w = terms(L, R, lo, hi, d0, n, p)
            e = energy(C, _labels(raw, d0, n), w, p.T_k)
    else:
        C, w = terms(L, R, lo, hi, d0, n, p, diagonals=p.sgm_paths == 8)
        if method == "sgm":
            from processing.depth.sgm import aggregate, winners

            S = aggregate(C, w, p.T_k, p.sgm_paths)
            raw, dr = winners(S, d0, lo, hi)
            del S
            check = raw  # the left-right check compares SGM's own two views
            none = ~np.isfinite(raw)
            lab = _labels(raw, d0, n)
            if p.icm_iters > 0:
                from processing.depth.icm import icm

                lab, _ = icm(C, lab, lo - d0, hi - d0, w, p.T_k, p.icm_iters)
            raw = plateau_subpixel(np.where(none, np.nan, lab + d0))
        else:
            from processing.depth.expansion import expand
            from processing.depth.sgm import aggregate, winners

            # Start from SGM's solution: the expansion moves can only lower the energy from there.
            init, _ = winners(aggregate(C, w, p.T_k, p.sgm_paths), d0, lo, hi)
            lab, _hist = expand(C, w, p.T_k, init=_labels(init, d0, n), cycles=p.expansion_cycles)
            raw = (lab + d0).astype(np.float32)
            xs = np.arange(shape[1])[None, :]
            raw[(xs - raw < 0) | (xs - raw >= shape[1])] = np.nan
            dr = _right_from_left(raw)
        if want_energy:
            e = energy(C, _labels(raw, d0, n), w, p.T_k)
    if method != "sgm":
        check = raw
    occ = inconsistent(check, dr, p.lr_tol) if p.lr_tol > 0 else np.zeros(shape, bool)
    disp = raw.copy()
    disp[occ] = np.nan
    strip = no_partner(raw)
    filled = background_fill(disp, strip, _range_midpoint(shape, d_min, d_max, have))
    return MatchResult(disparity=disp, filled=filled, raw=raw, right=dr, occluded=occ, no_partner=strip,
                       has_range=have, full_range=full, labels=(d0, n), energy=e,
                       seconds=time.perf_counter() - t0, method=method)


def _range_midpoint(shape, d_min, d_max, have: np.ndarray) -> np.ndarray | None:
    """(d_min + d_max) / 2 where the pixel has its own range, NaN elsewhere; None without one."""
    if not have.any():
        return None
    mid = 0.5 * (_range_array(d_min, "d_min", shape) + _range_array(d_max, "d_max", shape))
    return np.where(have, mid, np.nan).astype(np.float32)


def _labels(disp: np.ndarray, d0: int, n: int) -> np.ndarray:
    """Integer label image of a disparity map (NaN -> the nearest end of the range) for eq. 9."""
    d = np.where(np.isfinite(disp), np.rint(disp), d0)
    return np.clip(d - d0, 0, n - 1).astype(np.int64)


def _right_from_left(dl: np.ndarray) -> np.ndarray:
    """Right-view disparity by forward-warping the left map (largest disparity wins: nearest)."""
    H, W = dl.shape
    dr = np.full((H, W), np.nan, np.float32)
    yy, xx = np.nonzero(np.isfinite(dl))
    d = dl[yy, xx]
    xr = np.rint(xx - d).astype(int)
    ok = (xr >= 0) & (xr < W)
    order = np.argsort(d[ok])
    dr[yy[ok][order], xr[ok][order]] = d[ok][order]
    return dr


def match(left, right, d_min=None, d_max=None, method: str | None = None,
          params: Params | dict | None = None, *, fill: bool = False) -> np.ndarray:
    """Float32 disparity of every left pixel (Middlebury convention), NaN where there is none;
    ``fill=True``: the marked pixels get the background side's disparity (module docstring)."""
    r = match_detail(left, right, d_min, d_max, method, params)
    return r.filled if fill else r.disparity
