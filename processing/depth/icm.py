"""Iterated conditional modes on the eq. 9 energy: the clean-up pass after SGM.

SGM minimises eq. 9 along each path separately; where the data term is nearly flat (the
black, flash-lit background, dark leaves) its per-pixel argmin follows noise and the full
4-neighbour energy stays far from its minimum. ICM then gives every pixel the label that
minimises its own term of eq. 9 with its 4 neighbours' labels held,
``C_p(l) + sum_q u_pq min(|l - l_q|, T_k)``, over the candidate labels its own and its
neighbours' labels +-1, on a checkerboard (half the pixels at a time,
so no two neighbours move at once): each sweep can only lower E. Cheap (one pass over
the labels per pixel) and exact to the energy, a local optimiser: the result is compared
with alpha-expansion's in bench/stereo.py.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(inline="always")
def _local(C, lab, wh, wv, t_k, y, x, li):
    H, W, _ = C.shape
    e = np.int64(C[y, x, li])
    if x > 0:
        e += wh[y, x] * min(abs(li - lab[y, x - 1]), t_k)
    if x + 1 < W:
        e += wh[y, x + 1] * min(abs(li - lab[y, x + 1]), t_k)
    if y > 0:
        e += wv[y, x] * min(abs(li - lab[y - 1, x]), t_k)
    if y + 1 < H:
        e += wv[y + 1, x] * min(abs(li - lab[y + 1, x]), t_k)
    return e


@nb.njit(parallel=True, cache=True)
def _sweep(C, lab, lo, hi, wh, wv, t_k, colour):
    H, W, _ = C.shape
    changed = np.zeros(H, np.int64)
    for y in nb.prange(H):
        for x in range((y + colour) % 2, W, 2):
            cur = lab[y, x]
            best = _local(C, lab, wh, wv, t_k, y, x, cur)
            bl = cur
            # Candidates: the current label and the 4 neighbours' labels, each +-1 (the labels
            # the smoothness term can favour; the data term's own pick is SGM's start).
            for k in range(5):
                if k == 0:
                    base = cur
                elif k == 1:
                    base = lab[y, x - 1] if x > 0 else cur
                elif k == 2:
                    base = lab[y, x + 1] if x + 1 < W else cur
                elif k == 3:
                    base = lab[y - 1, x] if y > 0 else cur
                else:
                    base = lab[y + 1, x] if y + 1 < H else cur
                for li in range(max(base - 1, lo[y, x]), min(base + 1, hi[y, x]) + 1):
                    e = _local(C, lab, wh, wv, t_k, y, x, li)
                    if e < best:
                        best = e
                        bl = li
            if bl != cur:
                lab[y, x] = bl
                changed[y] += 1
    return changed.sum()


def icm(C: np.ndarray, labels: np.ndarray, lo: np.ndarray, hi: np.ndarray, w: dict[str, np.ndarray], t_k: int,
        iterations: int) -> tuple[np.ndarray, int]:
    """(labels after up to ``iterations`` sweeps, sweeps run); sub-pixel: depth/subpixel.py.

    ``lo``/``hi``: the label-index bounds each pixel may take (its search range)."""
    lab = np.ascontiguousarray(labels, np.int64)
    lo = np.ascontiguousarray(lo, np.int64)
    hi = np.ascontiguousarray(hi, np.int64)
    done = 0
    for _ in range(iterations):
        done += 1
        moved = _sweep(C, lab, lo, hi, w["h"], w["v"], int(t_k), 0) + _sweep(C, lab, lo, hi, w["h"], w["v"], int(t_k), 1)
        if moved == 0:
            break
    return lab, done
