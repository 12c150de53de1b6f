"""Sub-pixel disparity from the integer labels: the mean label step over a small window.

On a tilted surface the integer solution of eq. 9 is a staircase of 1-label steps; the
mean of ``l_q - l_p`` over the window's neighbours q with ``|l_q - l_p| <= 1`` (the same
surface: across a depth edge the step is larger and is left out) puts the pixel on the
plane the staircase approximates, so a slanted leaf keeps its slope. On a fronto-parallel
surface (every neighbour on the same label) the label stays an integer. It replaces a
parabola through the pixel's own cost curve, which the truncated-linear smoothness makes a
V (the parabola's offset then follows the neighbours' pull, not the surface) and which
pushed off-by-one labels past 1 px on Middlebury's integer ground truth (tsukuba).
"""

from __future__ import annotations

import numba as nb
import numpy as np

RADIUS = 3  # 7 x 7 window: a leaf slope of 1 px per 7 px and flatter is resolved
HALF = 0.499


NONE = -(1 << 20)  # label of a pixel without a disparity (never within 1 of a real one)


@nb.njit(parallel=True, fastmath=True, cache=True)
def _plateau(lab, radius):
    H, W = lab.shape
    out = np.full((H, W), np.nan, np.float32)
    for y in nb.prange(H):
        y0, y1 = max(y - radius, 0), min(y + radius + 1, H)
        for x in range(W):
            c = lab[y, x]
            if c == NONE:
                continue
            s = 0
            m = 0
            for yy in range(y0, y1):
                for xx in range(max(x - radius, 0), min(x + radius + 1, W)):
                    q = lab[yy, xx] - c
                    if -1 <= q <= 1:
                        s += q
                        m += 1
            out[y, x] = c + min(max(s / m, -HALF), HALF)  # within half a label: rounding gives it back
    return out


def plateau_subpixel(labels: np.ndarray, radius: int = RADIUS) -> np.ndarray:
    """Float32 disparity from an integer disparity map (NaN kept), see the module docstring."""
    lab = np.where(np.isfinite(labels), np.rint(np.nan_to_num(labels)), NONE).astype(np.int32)
    return _plateau(lab, int(radius))
