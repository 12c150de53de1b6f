"""Semi-global path aggregation of the eq. 9 energy (the default optimiser), JIT-compiled with numba.

Along each of 4 or 8 straight image paths r the cost of eq. 9 restricted to that path is
minimised exactly by dynamic programming,
``L_r(p, d) = C(p, d) + min_d' [L_r(p - r, d') + u min(|d - d'|, T_k)] - min_d' L_r(p - r, d')``,
with the eq. 11 truncated-linear smoothness and the eq. 12 weight ``u`` of the edge between
``p - r`` and ``p``; the per-pixel sum ``S = sum_r L_r`` is the aggregated cost and its
minimum is the disparity (Hirschmueller's SGM, with the paper's smoothness in place of
SGM's P1/P2). Truncation at ``T_k`` makes the inner minimum a window of ``2 T_k - 1``
labels, which vectorises (no running min along the label axis).

Integer arithmetic (costs in 1/8 grey levels, energy.COST_SCALE). Memory: the int16 cost
volume and the int32 S (1280 x 480 x 96 labels: 118 + 236 MB).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(inline="always", fastmath=True)
def _step(prev, c, u, t_k, out, f, g):
    """out = c + min_d' [prev(d') + u min(|d - d'|, t_k)] - min prev (int32 arithmetic).

    The linear part is t_k - 1 passes of a 3-tap min-plus kernel (linear penalties compose:
    k passes reach every d' within k labels at u per label), then capped at min prev + u t_k.
    """
    n = prev.shape[0]
    mp = prev[0]
    for d in range(1, n):
        mp = min(mp, prev[d])
    src = prev
    for k in range(1, t_k):
        dst = f if k % 2 == 1 else g
        if n == 1:
            dst[0] = src[0]
        else:
            dst[0] = min(src[0], src[1] + u)
            for d in range(1, n - 1):
                dst[d] = min(src[d], min(src[d - 1], src[d + 1]) + u)
            dst[n - 1] = min(src[n - 1], src[n - 2] + u)
        src = dst
    cap = mp + u * t_k
    for d in range(n):
        out[d] = c[d] + min(src[d], cap) - mp


@nb.njit(inline="always", fastmath=True)
def _line(C, w, t_k, S, y, x, dy, dx, steps, wy, wx, a, b, f, g):
    """One path: ``steps`` pixels from (y, x) in direction (dy, dx); the edge into pixel p
    has weight ``w[p + (wy, wx)]`` (eq. 12's weights are stored at the edge's far end)."""
    for d in range(C.shape[2]):
        a[d] = C[y, x, d]
        S[y, x, d] += a[d]
    for _ in range(1, steps):
        y += dy
        x += dx
        _step(a, C[y, x], w[y + wy, x + wx], t_k, b, f, g)
        for d in range(C.shape[2]):
            S[y, x, d] += b[d]
            a[d] = b[d]


@nb.njit(parallel=True, fastmath=True, cache=True)
def _straight(C, w, t_k, S, vertical):
    """Rows (both ways; ``w`` = the horizontal weights) or columns (``w`` = the vertical
    ones), one thread per line: no barrier per step, unlike the diagonal sweep."""
    H, W, n = C.shape
    lines = H
    if vertical:
        lines = W
    for ii in nb.prange(lines):
        i = np.int64(ii)
        a, b = np.empty(n, np.int32), np.empty(n, np.int32)
        f, g = np.empty(n, np.int32), np.empty(n, np.int32)
        if vertical:  # edge (y, y+1) has weight w[y+1, x]
            _line(C, w, t_k, S, 0, i, 1, 0, H, 0, 0, a, b, f, g)
            _line(C, w, t_k, S, H - 1, i, -1, 0, H, 1, 0, a, b, f, g)
        else:  # edge (x, x+1) has weight w[y, x+1]
            _line(C, w, t_k, S, i, 0, 0, 1, W, 0, 0, a, b, f, g)
            _line(C, w, t_k, S, i, W - 1, 0, -1, W, 0, 1, a, b, f, g)


@nb.njit(parallel=True, fastmath=True, cache=True)
def _row(C, S, prev, cur, y, wv, wd1, wd2, t_k, m, down, fbuf, gbuf):
    """One row of the downward (or upward) sweep: vertical path and, if m == 3, the diagonals.

    ``wv``/``wd1``/``wd2`` are the weight rows of the edges to the predecessor row (row y for
    the downward sweep, row y + 1 upward; upward, the diagonal weights sit at the
    predecessor's column)."""
    W = C.shape[1]
    n = C.shape[2]
    for xx in nb.prange(W):
        x = np.int64(xx)  # the parfor index may be unsigned: x - 1 would turn float
        f = fbuf[x]
        g = gbuf[x]
        for j in range(m):
            # j = 0 vertical, 1 and 2 diagonals; px = the predecessor's column
            if j == 0:
                px = x
            elif j == 1:
                px = x - 1 if down else x + 1
            else:
                px = x + 1 if down else x - 1
            if px < 0 or px >= W:
                for d in range(n):
                    cur[j, x, d] = C[y, x, d]
            else:
                if j == 0:
                    u = wv[x]
                elif j == 1:
                    u = wd1[x] if down else wd1[px]
                else:
                    u = wd2[x] if down else wd2[px]
                _step(prev[j, px], C[y, x], u, t_k, cur[j, x], f, g)
            for d in range(n):
                S[y, x, d] += cur[j, x, d]


def _columns(C, wv, wd1, wd2, t_k, diag, S):
    """Downward and upward sweeps, row by row (each row's pixels in parallel)."""
    H, W, n = C.shape
    m = 3 if diag else 1
    for down in (True, False):
        y0 = 0 if down else H - 1
        prev = np.repeat(C[y0][None], m, axis=0).astype(np.int32)
        cur = np.empty_like(prev)
        fbuf = np.empty((W, n), np.int32)
        gbuf = np.empty((W, n), np.int32)
        S[y0] += m * C[y0]
        for i in range(1, H):
            y = i if down else H - 1 - i
            yw = y if down else y + 1
            _row(C, S, prev, cur, y, wv[yw], wd1[yw], wd2[yw], t_k, m, down, fbuf, gbuf)
            prev, cur = cur, prev


def aggregate(C: np.ndarray, w: dict[str, np.ndarray], t_k: int, paths: int = 8) -> np.ndarray:
    """S = sum over paths of L_r (H, W, n int32, in C's units)."""
    S = np.zeros(C.shape, np.int32)
    _straight(C, w["h"], int(t_k), S, False)
    if paths == 8:
        _columns(C, w["v"], w["d1"], w["d2"], int(t_k), True, S)
    else:
        _straight(C, w["v"], int(t_k), S, True)
    return S


@nb.njit(parallel=True, fastmath=True, cache=True)
def winners(S, d0, lo, hi):
    """Left and right disparity maps from the aggregated cost (NaN where no candidate in image).

    Left: per pixel the minimum over the labels of its range, with a parabola through its
    neighbours for sub-pixel. A label whose partner pixel is outside the image has the data
    cost T_d (eq. 10) but is allowed, as in the energy: such pixels (the left strip) take the
    disparity their neighbours' smoothness gives them, and fail the left-right check. Right view without a second aggregation:
    right pixel xr takes the label minimising S(y, xr + d, d) (Hirschmueller's shortcut).
    """
    H, W, n = S.shape
    dl = np.full((H, W), np.nan, np.float32)
    dr = np.full((H, W), np.nan, np.float32)
    for y in nb.prange(H):
        for x in range(W):
            best = np.iinfo(np.int32).max
            bl = -1
            for li in range(lo[y, x] - d0, hi[y, x] - d0 + 1):
                if S[y, x, li] < best:
                    best = S[y, x, li]
                    bl = li
            if bl >= 0:
                off = 0.0
                if 0 < bl < n - 1:
                    cm, cp = np.float64(S[y, x, bl - 1]), np.float64(S[y, x, bl + 1])
                    den = cm - 2.0 * best + cp
                    if den > 1e-6:
                        off = 0.5 * (cm - cp) / den
                        off = min(max(off, -0.5), 0.5)
                dl[y, x] = d0 + bl + off
        for xr in range(W):
            best = np.iinfo(np.int32).max
            bl = -1
            for li in range(n):
                x = xr + d0 + li
                if x >= 0 and x < W and lo[y, x] <= d0 + li <= hi[y, x] and S[y, x, li] < best:
                    best = S[y, x, li]
                    bl = li
            if bl >= 0:
                dr[y, xr] = d0 + bl
    return dl, dr
