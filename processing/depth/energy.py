"""The energy of eq. 9 over integer disparities, shared by every optimiser.

``E(d) = sum_p D_p(d_p) + sum_{p,q 4-neighbours} u_pq min(|d_p - d_q|, T_k)``

- data term (eq. 10): ``D_p(d) = min(mean_c |I_p - I'_{p - d}|, T_d)``, and ``T_d`` where ``d``
  is outside the pixel's search range ``[lo_p, hi_p]`` or ``p - d`` is outside the partner
  image (section 4.2). Middlebury convention: left pixel x is at x - d in the right image.
- smoothness (eq. 11) truncated linear at ``T_k``, weight (eq. 12) ``alpha_v`` across an
  intensity edge (``sum_c |I_p - I_q| > T_e``), ``n_v alpha_v`` on a surface.

Labels are ``d0 + l`` for ``l = 0 .. n - 1``; the per-pixel range is given as integer label
bounds ``lo``/``hi`` (already the full-range fallback where the ToF has none).
"""

from __future__ import annotations

import numba as nb
import numpy as np


COST_SCALE = 8  # costs are stored as int16 in 1/8 grey levels: half the memory of float32, exact sums
BRIGHT_PERCENTILE = 99.5  # the pair's bright end that normalise_pair maps to BRIGHT_TARGET
BRIGHT_TARGET = 128.0
MAX_GAIN = 16.0  # a black pair is not amplified without bound (noise)


@nb.njit(inline="always")
def label_span(out, lo, hi, x, d0, W, td):
    """Set every label's cost ``out`` to T_d; return the first and last label inside the
    pixel's range [lo, hi] whose partner x - d lies in the image (those get a real cost)."""
    n = out.shape[0]
    for li in range(n):
        out[li] = td
    return max(lo - d0, x - d0 - (W - 1), 0), min(hi - d0, x - d0, n - 1)


@nb.njit(parallel=True, fastmath=True, cache=True)
def _cost_volume(a, b, amin, amax, bmin, bmax, lo, hi, d0, n, t_d, bt):
    """a, b, ... channel-planar (3, H, W) float32; returns (H, W, n) int16 scaled costs."""
    _, H, W = a.shape
    C = np.empty((H, W, n), np.int16)
    td = np.int16(round(t_d * COST_SCALE))
    for y in nb.prange(H):
        scale = np.float32(COST_SCALE / 3.0)
        for x in range(W):
            out = C[y, x]
            l0, l1 = label_span(out, lo[y, x], hi[y, x], x, d0, W, td)
            for li in range(l0, l1 + 1):  # branch-free: vectorises over the labels
                xr = x - d0 - li
                s = np.float32(0.0)
                for ch in range(3):
                    if bt:
                        # sampling-insensitive |I - I'| (Birchfield-Tomasi): distance to the
                        # partner's half-pixel interval, the smaller of both ways round
                        u = max(np.float32(0.0), max(a[ch, y, x] - bmax[ch, y, xr], bmin[ch, y, xr] - a[ch, y, x]))
                        v = max(np.float32(0.0), max(b[ch, y, xr] - amax[ch, y, x], amin[ch, y, x] - b[ch, y, xr]))
                        s += min(u, v)
                    else:
                        s += abs(a[ch, y, x] - b[ch, y, xr])
                out[li] = np.int16(min(s * scale + np.float32(0.5), np.float32(td)))
    return C


def normalise_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Both images (float32) times one gain that maps the pair's BRIGHT_PERCENTILE to BRIGHT_TARGET.

    The energy's constants (T_d, T_e in grey levels against n_v alpha_v per label) assume a
    full-contrast image; the rig's flash-lit plants are dark (mean grey ~5-30), so eq. 10's
    differences are a few grey levels and the smoothness term flattens tilted leaves.
    One gain for the pair keeps eq. 10 a plain intensity difference (the paper's tuning loop
    would absorb the same factor into T_d, T_e and alpha_v); a full-contrast pair (Middlebury)
    is left as it is (gain clipped to 1 .. MAX_GAIN)."""
    a = np.asarray(left, np.float32)
    b = np.asarray(right, np.float32)
    top = float(np.percentile(np.concatenate([a[::4, ::4].ravel(), b[::4, ::4].ravel()]), BRIGHT_PERCENTILE))
    gain = float(np.clip(BRIGHT_TARGET / max(top, 1.0), 1.0, MAX_GAIN))
    if gain == 1.0:
        return a, b, gain
    return a * gain, b * gain, gain


def _half_pixel_range(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of the linearly interpolated row within +-0.5 px of each pixel."""
    m = img.copy()
    m[..., 1:] = 0.5 * (img[..., 1:] + img[..., :-1])
    p = img.copy()
    p[..., :-1] = 0.5 * (img[..., :-1] + img[..., 1:])
    return np.minimum(np.minimum(m, p), img), np.maximum(np.maximum(m, p), img)


def cost_volume(left: np.ndarray, right: np.ndarray, lo: np.ndarray, hi: np.ndarray, d0: int, n: int,
                t_d: float, sampling_insensitive: bool = True) -> np.ndarray:
    """(H, W, n) int16 data costs of eq. 10 (in 1/COST_SCALE grey levels) for labels d0 .. d0 + n - 1."""
    a = np.ascontiguousarray(np.moveaxis(np.asarray(left, np.float32), 2, 0))
    b = np.ascontiguousarray(np.moveaxis(np.asarray(right, np.float32), 2, 0))
    amin, amax = _half_pixel_range(a)
    bmin, bmax = _half_pixel_range(b)
    return _cost_volume(a, b, amin, amax, bmin, bmax, np.ascontiguousarray(lo, np.int32),
                        np.ascontiguousarray(hi, np.int32), int(d0), int(n), float(t_d), bool(sampling_insensitive))


def _weight(diff_sum: np.ndarray, t_e: float, alpha_v: float, n_v: float) -> np.ndarray:
    w = np.where(diff_sum > t_e, alpha_v, n_v * alpha_v) * COST_SCALE
    return np.rint(w).astype(np.int32)


def edge_weights(img: np.ndarray, t_e: float, alpha_v: float, n_v: float,
                 diagonals: bool = True) -> dict[str, np.ndarray]:
    """Eq. 12 weights of the edge from each pixel to its predecessor in each direction.

    ``h[y, x]``: (y, x-1)-(y, x); ``v[y, x]``: (y-1, x)-(y, x); ``d1[y, x]``: (y-1, x-1)-(y, x);
    ``d2[y, x]``: (y-1, x+1)-(y, x). The diagonals (used only by 8-path SGM) take the same
    rule on the diagonal pixel pair. Edges leaving the image get weight 0. In 1/COST_SCALE
    units (int32), like the data costs.
    """
    a = img.astype(np.float32)
    H, W = a.shape[:2]
    out = {k: np.zeros((H, W), np.int32) for k in ("h", "v", "d1", "d2")}
    out["h"][:, 1:] = _weight(np.abs(a[:, 1:] - a[:, :-1]).sum(2), t_e, alpha_v, n_v)
    out["v"][1:, :] = _weight(np.abs(a[1:] - a[:-1]).sum(2), t_e, alpha_v, n_v)
    if diagonals:
        out["d1"][1:, 1:] = _weight(np.abs(a[1:, 1:] - a[:-1, :-1]).sum(2), t_e, alpha_v, n_v)
        out["d2"][1:, :-1] = _weight(np.abs(a[1:, :-1] - a[:-1, 1:]).sum(2), t_e, alpha_v, n_v)
    return out


def terms(left: np.ndarray, right: np.ndarray, lo: np.ndarray, hi: np.ndarray, d0: int, n: int, p,
          diagonals: bool = False) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Eq. 10 costs (``p.data_term``: abs = eq. 10, census = depth/census.py) and eq. 12 weights
    of a pair after ``normalise_pair`` (``p``: Params), the one place the matchers and the
    benches build the energy from."""
    a, b, _gain = normalise_pair(left, right)
    if p.data_term == "census":
        from processing.depth.census import census_volume

        C = census_volume(a, b, lo, hi, d0, n, p.T_d)
    else:
        C = cost_volume(a, b, lo, hi, d0, n, p.T_d, p.bt)
    return (C,
            edge_weights(a, p.T_e, p.alpha_v, p.n_v, diagonals=diagonals))


def energy(C: np.ndarray, labels: np.ndarray, w: dict[str, np.ndarray], t_k: int) -> float:
    """Eq. 9 (grey levels) of an integer label image (index into C's last axis), 4-neighbourhood."""
    L = labels.astype(np.int64)
    H, W = L.shape
    data = np.take_along_axis(C, L[..., None], axis=2)[..., 0].astype(np.float64).sum()
    sh = (w["h"][:, 1:] * np.minimum(np.abs(L[:, 1:] - L[:, :-1]), t_k)).astype(np.float64).sum()
    sv = (w["v"][1:, :] * np.minimum(np.abs(L[1:] - L[:-1]), t_k)).astype(np.float64).sum()
    return float(data + sh + sv) / COST_SCALE
