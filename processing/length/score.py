"""Scoring leaf lengths against truth (tests and bench/leaf_length.py share it).

A measured leaf is matched to the truth leaf most of its pixels lie on when their IoU is
>= 0.5; only truth leaves the simulator calls complete (whole leaf in the image, >= 97 %
unoccluded) are scored, against their midrib arc length.
"""

from __future__ import annotations

import numpy as np

METHODS = ("rgb_mm", "paper_mm", "midline_mm")


def matches(labels: np.ndarray, truth_ids: np.ndarray, rows: list[dict], wanted: set[int]) -> list[tuple[int, dict]]:
    out = []
    t_px = np.bincount(truth_ids.ravel())
    for r in rows:
        m = labels == r["leaf"]
        ids = truth_ids[m]
        if not ids.any():
            continue
        t = int(np.bincount(ids[ids > 0]).argmax())
        inter = int((ids == t).sum())
        if t in wanted and inter / (m.sum() + t_px[t] - inter) >= 0.5:
            out.append((t, r))
    return out


def fit_stats(measured: np.ndarray, truth: np.ndarray) -> dict:
    """R² of measured as a predictor of truth (1 - SS_res / SS_tot, no regression refit) and RMSE."""
    measured, truth = np.asarray(measured, float), np.asarray(truth, float)
    res = measured - truth
    ss_tot = float(np.sum((truth - truth.mean()) ** 2))
    r2 = 1.0 - float(np.sum(res**2)) / ss_tot if ss_tot > 0 else float("nan")
    rmse = float(np.sqrt(np.mean(res**2)))
    return dict(n=len(truth), r2=r2, rmse_mm=rmse, rmse_pct=100.0 * rmse / float(truth.mean()),
                bias_pct=100.0 * float(res.mean()) / float(truth.mean()))
