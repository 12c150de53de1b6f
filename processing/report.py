"""What people read from a results file: CSV tables, PNG plots, and the comparison with a simulator's truth.

* :func:`write_csv` — ``leaves.csv`` (one row per physical leaf) and ``plants.csv``.
* :func:`write_plots` — ``plants.png`` (leaf area per plant, stacked by leaf), and with a
  truth ``truth_scatter.png`` (measured vs true area per physical leaf, r and RMSE, as
  seed 000's Fig. 12). Leaf outlines with areas are the overlays of ``--overlay``.
* :func:`match_truth` — physical leaves to the simulator's leaves (``truth.json``, rigd.sim)
  by 3-D centroid: the leaf's position along the row and its rig-frame height and depth
  against the truth leaf's centroid in the world frame (the rig's height from the truth's
  trolley). A truth file of another scene (none of the session's plant ids, or no leaf
  within reach) is a ProcessingError, never a silently wrong scatter.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from processing.errors import ProcessingError

LEAF_COLUMNS = ("leaf_id", "plant_id", "rig", "area_cm2", "area_raw_cm2", "n_views", "n_used", "spread", "whole",
                "x_cm", "y_cm", "z_cm", "first_trigger", "last_trigger")
PLANT_COLUMNS = ("plant_id", "known", "x_cm", "n_leaves", "total_area_cm2", "mean_area_cm2", "mean_height_cm")
MATCH_CM = 4.0  # a physical leaf's centroid this close to a truth leaf's is that leaf


def _text(v):
    return v.decode() if isinstance(v, bytes) else v


def _rows(table) -> list[dict]:
    return [{k: _text(r[k]).item() if hasattr(_text(r[k]), "item") else _text(r[k]) for k in table.dtype.names}
            for r in table]


def area_stats(measured, true) -> dict:
    """``n``, Pearson ``r``, ``rmse_cm2`` and ``rmse_pct`` (of the mean true area); None where undefined."""
    m, t = np.asarray(measured, float), np.asarray(true, float)
    out = dict(n=int(t.size), r=None, rmse_cm2=None, rmse_pct=None)
    if t.size:
        rmse = float(np.sqrt(np.mean((m - t) ** 2)))
        out.update(rmse_cm2=rmse, rmse_pct=100 * rmse / float(t.mean()))
    if t.size > 1 and m.std() > 0 and t.std() > 0:
        out["r"] = float(np.corrcoef(m, t)[0, 1])
    return out


def truth_overlaps(mask: np.ndarray, truth_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The simulator's leaves a detection's ``mask`` lies on: (their ids > 0, ascending; each one's
    IoU with the mask; the pixels they share). The benches' matching rule is IoU >= 0.5."""
    ids, cnt = np.unique(truth_ids[mask], return_counts=True)
    on = ids > 0
    ids, cnt = ids[on], cnt[on]
    iou = np.array([c / (mask | (truth_ids == t)).sum() for t, c in zip(ids, cnt)], float)
    return ids, iou, cnt


def pair_stats(pairs: list[tuple[dict, dict]]) -> dict:
    """:func:`area_stats` of (physical leaf, truth leaf) pairs."""
    return area_stats([a["area_cm2"] for a, _ in pairs], [b["area_cm2"] for _, b in pairs])


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_csv(res: dict, out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    paths = []
    for name, key, cols in (("leaves.csv", "physical_leaves", LEAF_COLUMNS), ("plants.csv", "plants", PLANT_COLUMNS)):
        p = out_dir / name
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for r in _rows(res[key]):
                w.writerow([round(r[c], 3) if isinstance(r[c], float) else r[c] for c in cols])
        paths.append(p)
    return paths


def load_truth(path: Path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ProcessingError(f"--truth {path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise ProcessingError(f"--truth {path}: not JSON (line {exc.lineno}, column {exc.colno})") from None
    for key in ("leaves", "plants", "trolley"):
        if key not in doc:
            raise ProcessingError(f"--truth {path}: not a simulator truth.json (no {key!r})")
    return doc


def match_truth(res: dict, truth: dict, where: str = "--truth") -> list[tuple[dict, dict]]:
    """(physical leaf, truth leaf) pairs over the physical leaves with a whole view; raises when
    the truth is of another scene."""
    phys = _rows(res["physical_leaves"])
    plants = {r["plant_id"] for r in _rows(res["plants"]) if r["known"]}
    truth_ids = {p["id"] for p in truth["plants"]}
    if plants and not plants & truth_ids:
        raise ProcessingError(f"{where}: of another scene: none of the session's plants "
                              f"({', '.join(sorted(plants)[:3])}...) is in it ({', '.join(sorted(truth_ids)[:3])}...)")
    heights = {r["name"]: r["height_cm"] for r in truth["trolley"]["rigs"]}
    leaves = truth["leaves"]
    if not leaves or not phys:
        return []
    C = np.array([lf["centroid_cm"] for lf in leaves], float)
    # Leaves seen only cut by the frame are left out (their area is a part; the paper ignores them too).
    phys = [p for p in phys if p["whole"]]
    pairs = []
    for p in phys:
        if p["rig"] not in heights:
            raise ProcessingError(f"{where}: has no rig {p['rig']!r} (rigs {', '.join(heights)})")
        q = np.array([p["x_cm"], p["y_cm"] - heights[p["rig"]], p["z_cm"]])
        d = np.linalg.norm(C - q, axis=1)
        i = int(np.argmin(d))
        if d[i] <= MATCH_CM:
            pairs.append((p, leaves[i]))
    if phys and len(pairs) < 0.2 * len(phys):
        raise ProcessingError(f"{where}: of another scene: only {len(pairs)} of {len(phys)} leaves are within "
                              f"{MATCH_CM} cm of a truth leaf")
    return pairs


def write_plots(res: dict, out_dir: Path, truth: dict | None = None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    paths = []
    plants = _rows(res["plants"])
    phys = _rows(res["physical_leaves"])
    fig, ax = plt.subplots(figsize=(max(4, 1.2 * len(plants) + 2), 4))
    for i, pl in enumerate(plants):
        areas = sorted((p["area_cm2"] for p in phys if p["plant_id"] == pl["plant_id"]), reverse=True)
        bottom = 0.0
        for a in areas:
            ax.bar(i, a, bottom=bottom, color="tab:green" if pl["known"] else "tab:grey", edgecolor="white", lw=0.5)
            bottom += a
        ax.text(i, bottom, f"{len(areas)}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(plants)))
    ax.set_xticklabels([(p["plant_id"] or "(no plant)") + ("" if p["known"] else "\n(unknown)") for p in plants],
                       rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("leaf area, cm² (one block per leaf; count on top)")
    ax.set_title("Leaf area per plant")
    paths.append(_save(fig, out_dir / "plants.png"))
    if truth is not None:
        pairs = match_truth(res, truth)
        m = np.array([a["area_cm2"] for a, _ in pairs])
        r_ = np.array([a["area_raw_cm2"] for a, _ in pairs])
        t = np.array([b["area_cm2"] for _, b in pairs])
        fig, ax = plt.subplots(figsize=(5, 5))
        if len(t):
            lim = [0, 1.1 * max(t.max(), m.max())]
            ax.plot(lim, lim, "k--", lw=0.8)
            ax.scatter(t, r_, s=10, c="tab:orange", alpha=0.6, label="raw (no smoothing)")
            ax.scatter(t, m, s=14, c="tab:green", label="smoothed, fused")
            st = pair_stats(pairs)
            title = f"n={st['n']}"
            if st["r"] is not None:
                title += f"  r={st['r']:.3f}  RMSE={st['rmse_cm2']:.1f} cm² ({st['rmse_pct']:.1f} %)"
            ax.set_title(title, fontsize=9)
            ax.legend(fontsize=8)
        ax.set_xlabel("true leaf area, cm²")
        ax.set_ylabel("measured leaf area, cm²")
        paths.append(_save(fig, out_dir / "truth_scatter.png"))
    return paths
