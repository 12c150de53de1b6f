"""Alpha-expansion on the eq. 9 energy (the paper's optimiser, Boykov et al.): the reference.

Needs PyMaxflow (GPL-3.0), the optional extra ``rigd[gc]``; it is never imported by default.
Each move asks every pixel "keep your label or take alpha?" and solves that binary problem
exactly with one min-cut: eq. 11's truncated linear term is a metric, so every move's
pairwise term is submodular. The graph is built with per-edge weights (eq. 12 makes every
edge's weight its own) from the Kolmogorov-Zabih decomposition of each edge's 2x2 table.
Slow (minutes per 1280 x 480 pair): benchmarks use it on smaller pairs to see how close the
default SGM gets to its energy.
"""

from __future__ import annotations

import numpy as np

from processing.depth.energy import energy
from processing.errors import ProcessingError


def _maxflow():
    try:
        import maxflow
    except ImportError:
        raise ProcessingError("method 'expansion' needs PyMaxflow (GPL): pip install 'rigd[gc]'") from None
    return maxflow


def _vt(a, b, t_k):
    return np.minimum(np.abs(a - b), t_k).astype(np.float64)


def expand(C: np.ndarray, w: dict[str, np.ndarray], t_k: int, init: np.ndarray | None = None,
           cycles: int = 2, seed: int = 0) -> tuple[np.ndarray, list[float]]:
    """Label image (int, index into C's last axis) and the energy after each cycle."""
    maxflow = _maxflow()
    H, W, n = C.shape
    Cd = C.astype(np.float64)
    lab = np.argmin(C, axis=2) if init is None else init.astype(np.int64).copy()
    e = energy(C, lab, w, t_k)
    history = [e]
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    right = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 0]])
    down = np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0]])
    for _ in range(cycles):
        changed = False
        for alpha in rng.permutation(n):
            # unary: x = 0 keep, x = 1 take alpha
            u0 = Cd[yy, xx, lab].copy()
            u1 = Cd[:, :, alpha].copy()
            g = maxflow.Graph[float]()
            ids = g.add_grid_nodes((H, W))
            for struct, wt, sl_p, sl_q in (
                (right, w["h"][:, 1:], (slice(None), slice(0, W - 1)), (slice(None), slice(1, W))),
                (down, w["v"][1:, :], (slice(0, H - 1), slice(None)), (slice(1, H), slice(None))),
            ):
                lp, lq = lab[sl_p], lab[sl_q]
                A = wt * _vt(lp, lq, t_k)          # (0, 0)
                B = wt * _vt(lp, alpha, t_k)       # (0, 1)
                Cc = wt * _vt(alpha, lq, t_k)      # (1, 0)
                # E = A + (Cc - A) x_p + (0 - Cc) x_q + (B + Cc - A) (1 - x_p) x_q
                u1[sl_p] += Cc - A
                u1[sl_q] += -Cc
                ew = np.zeros((H, W))
                ew[sl_p] = np.maximum(B + Cc - A, 0.0)
                g.add_grid_edges(ids, weights=ew, structure=struct, symmetric=False)
            # tedges: source cap is paid when the node is in the sink segment (x = 1)
            m = np.minimum(u0, u1)
            g.add_grid_tedges(ids, u1 - m, u0 - m)
            g.maxflow()
            take = g.get_grid_segments(ids)
            if not take.any():
                continue
            cand = np.where(take, alpha, lab)
            e_new = energy(C, cand, w, t_k)
            if e_new < e - 1e-6:
                lab, e, changed = cand, e_new, True
        history.append(e)
        if not changed:
            break
    return lab, history
