"""Parameter tuning by the quality score (seed 000 section 4.4).

Maximise the sum of S (eq. 18) over a labelled set: one parameter at a time, every candidate
value with the others held, keep the best; repeat for a few iterations, the order of the
parameters randomised in each. The result is a Params (written as a params file that
``rigd process --params FILE`` takes).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from processing.depth.quality import total_score
from processing.errors import ProcessingError
from processing.params import Params, make_params

# Candidate values per tuned parameter (the energy of eq. 9 and the ToF range of eqs. 13-15).
GRID: dict[str, list] = {
    "T_d": [10.0, 15.0, 20.0, 30.0, 40.0],
    "T_e": [10.0, 25.0, 40.0, 60.0],
    "T_k": [2, 4, 6, 10],
    "alpha_v": [1.0, 2.0, 4.0, 8.0],
    "n_v": [1.0, 2.0, 4.0, 8.0],
    "r": [5, 10, 15],
    "k": [0.0, 1.0, 2.0, 3.0],
}


def select_grid(only: str | None) -> dict[str, list]:
    """GRID restricted to the comma-separated names in ``only`` (None: all)."""
    if not only:
        return dict(GRID)
    names = [x.strip() for x in only.split(",") if x.strip()]
    unknown = [x for x in names if x not in GRID]
    if unknown:
        raise ProcessingError(f"--only {only!r}: cannot tune {', '.join(unknown)} (tunable: {', '.join(GRID)})")
    return {k: GRID[k] for k in names}


@dataclass
class Sample:
    """One labelled image: ``depth(params) -> disparity`` and its leaf label image."""
    depth: Callable[[Params], np.ndarray]
    labels: np.ndarray


def score(samples: Sequence[Sample], params: Params) -> float:
    return float(sum(total_score(s.depth(params), s.labels) for s in samples))


def tune(samples: Sequence[Sample], start: Params | None = None, grid: dict[str, list] | None = None,
         iterations: int = 2, seed: int = 0,
         progress: Callable[[str, object, float], None] | None = None) -> tuple[Params, float, list[dict]]:
    """(best params, its sum of S, history rows {iteration, param, value, score})."""
    grid = grid or GRID
    best = start or Params()
    best_s = score(samples, best)
    history = [dict(iteration=0, param=None, value=None, score=best_s)]
    rng = np.random.default_rng(seed)
    cache = {}
    for it in range(1, iterations + 1):
        for name in rng.permutation(list(grid)):
            for v in grid[name]:
                cand = make_params(best, where="tune", **{name: v})
                key = tuple(sorted(cand.model_dump().items(), key=lambda kv: kv[0]))
                if key not in cache:
                    cache[key] = score(samples, cand)
                s = cache[key]
                history.append(dict(iteration=it, param=str(name), value=v, score=s))
                if progress:
                    progress(str(name), v, s)
                if s > best_s + 1e-12:
                    best, best_s = cand, s
    return best, best_s, history
