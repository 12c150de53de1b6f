"""Leaf length from the RGB-D camera (seed 003) against the simulator's midrib lengths.

    .venv/bin/python bench/leaf_length.py [--preset greenhouse] [--seed 1] [--rows 3] [--triggers 0:40:4]

Simulated rows ``seed .. seed + rows - 1``; the depth camera's RGB + levels at each trigger
through ``processing.length.measure.measure_frame`` (the simulator's level -> mm mapping);
leaves matched to complete truth leaves (processing/length/score.py), each truth leaf
scored once (its first sighting). Methods: rgb (RGB-only, the paper's fixed scale), paper
(L = sqrt(BC² + AC²)), midline (3-D length along the midline through the depth map).
R² is of the measurement as a predictor of the true length (no regression refit; the
paper's R² is of a fitted regression, which can only be higher). ``clean`` runs alongside.
Last line (chosen preset): ``r2=<best> rmse_pct=<best> r2_paper_method=<x>``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from processing.length.measure import measure_frame
from processing.length.params import LengthParams
from processing.length.score import METHODS, fit_stats, matches
from rigd.sim.presets import CLEAN, GREENHOUSE, make_scene
from rigd.sim.render import depth_rgb_camera, leaf_ids, render_depthcam
from rigd.sim.truth import leaf_sightings


def run(preset: str, seeds: list[int], triggers: range, p: LengthParams) -> dict:
    got: dict[tuple[int, int], dict] = {}
    truth_mm: dict[tuple[int, int], float] = {}
    secs, frames, found = [], 0, 0
    for seed in seeds:
        scene = make_scene(seed, preset)
        d = scene.trolley.depthcam
        for t in triggers:
            rgb, levels, sf_rgb, _ = render_depthcam(scene, t)
            ids = leaf_ids(sf_rgb)
            complete = {k for k, s in leaf_sightings(scene, depth_rgb_camera(scene, t), ids).items() if s.complete}
            t0 = time.perf_counter()
            fr = measure_frame(rgb, levels, d.depth_offset_mm, d.depth_mm_per_level, p)
            secs.append(time.perf_counter() - t0)
            frames += 1
            found += len(fr.rows)
            for tid, row in matches(fr.labels, ids, fr.rows, complete):
                key = (seed, tid)
                if key not in got and all(np.isfinite(row[m]) for m in METHODS):
                    got[key] = row
                    truth_mm[key] = 10.0 * scene.leaves[tid - 1].length_cm
    keys = sorted(got)
    tr = np.array([truth_mm[k] for k in keys])
    stats = {m: fit_stats(np.array([got[k][m] for k in keys]), tr) if len(keys) >= 3 else None for m in METHODS}
    return dict(frames=frames, found=found, scored=len(keys), stats=stats,
                s_per_frame=float(np.median(secs)) if secs else float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default=GREENHOUSE)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rows", type=int, default=3)
    ap.add_argument("--triggers", default="0:40:4", help="START:END:STEP")
    a = ap.parse_args()
    t = [int(x) for x in a.triggers.split(":")]
    triggers = range(*t)
    seeds = list(range(a.seed, a.seed + a.rows))
    p = LengthParams()
    res = {}
    print(f"{'preset':11s} {'method':8s} {'n':>4s} {'R2':>7s} {'RMSE mm':>8s} {'RMSE %':>7s} {'bias %':>7s}")
    for preset in [a.preset] + ([CLEAN] if a.preset != CLEAN else []):
        r = res[preset] = run(preset, seeds, triggers, p)
        for m in METHODS:
            s = r["stats"][m]
            if s is None:
                print(f"{preset:11s} {m[:-3]:8s} {r['scored']:4d}   (fewer than 3 scored leaves)")
                continue
            print(f"{preset:11s} {m[:-3]:8s} {s['n']:4d} {s['r2']:7.3f} {s['rmse_mm']:8.1f} {s['rmse_pct']:7.1f} "
                  f"{s['bias_pct']:7.1f}")
        print(f"{preset:11s} frames={r['frames']} leaves_found={r['found']} scored={r['scored']} "
              f"s_per_frame={r['s_per_frame']:.2f}", flush=True)
    st = res[a.preset]["stats"]
    ok = {m: s for m, s in st.items() if s is not None}
    if not ok:
        print("r2=nan rmse_pct=nan r2_paper_method=nan")
        return
    best = max(ok.values(), key=lambda s: s["r2"])
    paper = ok.get("paper_mm")
    print(f"r2={best['r2']:.3f} rmse_pct={best['rmse_pct']:.1f} "
          f"r2_paper_method={paper['r2'] if paper else float('nan'):.3f}")


if __name__ == "__main__":
    main()
