"""Census data term: eq. 10 with the colour difference replaced by a census-transform distance.

Each pixel's code is one bit per neighbour of its (2 R + 1)^2 window (bit set where the
neighbour is brighter than the centre, grey = mean of the channels); the cost of a match is
the Hamming distance of the two codes, scaled so that half the bits differing (what two
unrelated windows give on average) costs T_d, and truncated at T_d like eq. 10. Outside
the pixel's range or the partner image it is T_d, as in ``energy._cost_volume``, so the
rest of eq. 9 (smoothness, weights, optimisers) is unchanged.

Why: the code depends only on the order of the grey levels inside each window, so a gain
or offset between the two views (the greenhouse preset: sun flecks moving between
triggers, specular leaves; the two images of a pair differ by a median 9.7 grey levels at
the true match against ~2 of leaf texture) does not enter the cost, while eq. 10's
absolute difference is dominated by it.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from processing.depth.energy import COST_SCALE, label_span

CENSUS_RADIUS = 3  # 7 x 7 window: 48 bits, one uint64 code per pixel


@nb.njit(parallel=True, cache=True)
def census_codes(grey: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) uint64 census codes of a grey image (borders clamped)."""
    H, W = grey.shape
    out = np.zeros((H, W), np.uint64)
    for y in nb.prange(H):
        for x in range(W):
            c = grey[y, x]
            code = np.uint64(0)
            for dy in range(-radius, radius + 1):
                yy = min(max(y + dy, 0), H - 1)
                for dx in range(-radius, radius + 1):
                    if dy == 0 and dx == 0:
                        continue
                    xx = min(max(x + dx, 0), W - 1)
                    code = (code << np.uint64(1)) | np.uint64(1 if grey[yy, xx] > c else 0)
            out[y, x] = code
    return out


@nb.njit(inline="always")
def _popcount(v):
    v = v - ((v >> np.uint64(1)) & np.uint64(0x5555555555555555))
    v = (v & np.uint64(0x3333333333333333)) + ((v >> np.uint64(2)) & np.uint64(0x3333333333333333))
    v = (v + (v >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return np.int64((v * np.uint64(0x0101010101010101)) >> np.uint64(56))


@nb.njit(parallel=True, fastmath=True, cache=True)
def _census_volume(ca, cb, lo, hi, d0, n, t_d, half_bits):
    H, W = ca.shape
    C = np.empty((H, W, n), np.int16)
    td = np.int16(round(t_d * COST_SCALE))
    scale = np.float32(t_d * COST_SCALE / half_bits)
    for y in nb.prange(H):
        for x in range(W):
            out = C[y, x]
            l0, l1 = label_span(out, lo[y, x], hi[y, x], x, d0, W, td)
            a = ca[y, x]
            for li in range(l0, l1 + 1):
                h = _popcount(a ^ cb[y, x - d0 - li])
                out[li] = np.int16(min(np.float32(h) * scale + np.float32(0.5), np.float32(td)))
    return C


@nb.njit(parallel=True, fastmath=True, cache=True)
def census_slice(ca, cb, d, t_d, half_bits):
    """Float32 (H, W) census cost of disparity ``d`` (T_d where x - d is outside the image)."""
    H, W = ca.shape
    out = np.full((H, W), np.float32(t_d))
    scale = np.float32(t_d / half_bits)
    for y in nb.prange(H):
        for x in range(max(d, 0), min(W, W + d)):
            out[y, x] = min(np.float32(_popcount(ca[y, x] ^ cb[y, x - d])) * scale, np.float32(t_d))
    return out


def half_bits(radius: int = CENSUS_RADIUS) -> float:
    return ((2 * radius + 1) ** 2 - 1) / 2.0


def codes_of(img: np.ndarray, radius: int = CENSUS_RADIUS) -> np.ndarray:
    return census_codes(np.ascontiguousarray(np.asarray(img, np.float32).mean(axis=2)), int(radius))


def census_volume(left: np.ndarray, right: np.ndarray, lo: np.ndarray, hi: np.ndarray, d0: int, n: int,
                  t_d: float, radius: int = CENSUS_RADIUS) -> np.ndarray:
    """(H, W, n) int16 census costs (1/COST_SCALE grey-level units) for labels d0 .. d0 + n - 1."""
    return _census_volume(codes_of(left, radius), codes_of(right, radius), np.ascontiguousarray(lo, np.int32),
                          np.ascontiguousarray(hi, np.int32), int(d0), int(n), float(t_d), half_bits(radius))
