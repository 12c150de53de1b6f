"""Seed 000 Table 1, as the paper states it (``segment_method = "table1"``).

1. Take the disparity plane nearest to the camera, ``max{d}``: the not yet visited plant pixels
   whose disparity is within ``plane_tol`` px of the largest one left.
2. On it, the pixel with the smallest combined edge magnitude ``M(I, d, gamma)`` (eq. 19) is the seed.
3. Region growing from the seed: a 4-neighbour of the region joins while its ``M`` differs from the
   region's running mean ``M`` by less than ``T_c``; only plant pixels grow.
4. The leaf's pixels are pushed to the far plane (``min{d}``: never visited again).
5. Repeat for the next leaf.

A grown region under ``min_px`` pixels is not a leaf (a speck on a stem, a noisy pixel of the
disparity); its pixels are pushed back too, so the search moves on to the next plane. The walk
stops at the farthest plant depth (``d_far``) or after ``max_seeds`` seeds. Pixels without a
disparity are never seeds but can be grown over (colour decides there).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _table1(order, dval, M, plant, t_c, plane_tol, min_px, max_seeds, d_stop):
    H, W = M.shape
    out = np.zeros((H, W), np.int32)
    visited = np.zeros((H, W), np.bool_)
    stack_y = np.empty(H * W, np.int32)
    stack_x = np.empty(H * W, np.int32)
    region = np.empty(H * W, np.int32)
    n_leaf = 0
    ptr = 0
    seeds = 0
    n = order.size
    while ptr < n and seeds < max_seeds:
        # 1. the nearest plane left: skip visited pixels at the top of the disparity order.
        while ptr < n and visited[order[ptr] // W, order[ptr] % W]:
            ptr += 1
        if ptr >= n or dval[ptr] < d_stop:
            break
        top = dval[ptr]
        # 2. the smallest M on that plane.
        best, best_m = -1, 1e30
        j = ptr
        while j < n and dval[j] >= top - plane_tol:
            p = order[j]
            y, x = p // W, p % W
            if not visited[y, x] and M[y, x] < best_m:
                best, best_m = p, M[y, x]
            j += 1
        seeds += 1
        # 3. region growing against the region's mean M.
        sy, sx = best // W, best % W
        visited[sy, sx] = True
        stack_y[0], stack_x[0] = sy, sx
        sp, cnt, total = 1, 0, 0.0
        while sp > 0:
            sp -= 1
            y, x = stack_y[sp], stack_x[sp]
            region[cnt] = y * W + x
            cnt += 1
            total += M[y, x]
            mean = total / cnt
            for k in range(4):
                yy = y + (1 if k == 0 else -1 if k == 1 else 0)
                xx = x + (1 if k == 2 else -1 if k == 3 else 0)
                if yy < 0 or yy >= H or xx < 0 or xx >= W or visited[yy, xx] or not plant[yy, xx]:
                    continue
                if abs(M[yy, xx] - mean) < t_c:
                    visited[yy, xx] = True
                    stack_y[sp], stack_x[sp] = yy, xx
                    sp += 1
        # 4. the region is pushed back (visited) either way; a large one is a leaf.
        if cnt >= min_px:
            n_leaf += 1
            for i in range(cnt):
                out[region[i] // W, region[i] % W] = n_leaf
    return out


def segment_table1(plant: np.ndarray, disp: np.ndarray, edges: np.ndarray, *, t_c: float, plane_tol: float,
                   min_px: int, max_seeds: int, d_far: float | None) -> np.ndarray:
    """Label image (int32, 0 = no leaf), labels in the order found (nearest plane first)."""
    valid = plant & np.isfinite(disp)
    flat = np.flatnonzero(valid)
    dv = disp.ravel()[flat]
    o = np.argsort(-dv, kind="stable")
    d_stop = float(d_far) if d_far is not None else -np.inf
    return _table1(flat[o].astype(np.int64), dv[o].astype(np.float64), edges.astype(np.float32),
                   plant.astype(np.bool_), float(t_c), float(plane_tol), int(min_px), int(max_seeds), d_stop)
