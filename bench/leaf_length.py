"""Leaf length from the RGB-D camera (seed 003) against the simulator's midrib lengths.

    .venv/bin/python bench/leaf_length.py [--preset greenhouse] [--seed 1] [--rows 8]
                                          [--masks detected|truth] [--png DIR] [--per-leaf]

Scored leaves, chosen from the truth alone (never from what the measurement found): every
truth leaf of rows ``seed .. seed + rows - 1`` that some trigger shows complete (whole leaf
in the image, >= 97 % unoccluded) and inside the depth camera's working range (truth depth
between level 1 and level 255 on >= 95 % of its pixels: seed 003 placed its plant in the
camera's range; a leaf beyond it has no depth, so no AC and no 3-D length). Each such leaf
is scored once, in the trigger that shows it largest; the frame goes through
``processing.length.measure.measure_frame`` (the simulator's level -> mm mapping) and the
leaf counts as detected when a measured leaf matches it (IoU >= 0.5,
processing/length/score.py). ``--masks truth`` feeds the simulator's leaf masks into the
same length path instead of the segmentation: it separates segmentation error from
length-measurement error.

The method marks each leaf it measures as wholly seen or not (``complete``:
processing/length/visible.py: cut by the image border, an end at the depth range's limit
where the leaf may go on or without depth, seen edge-on, something nearer beside an end). The method table and the last
line are over the detected leaves it marks complete (how many of the visible ones: printed
as ``leaves=<complete>/<visible>`` on the line before the last); the 3-D midline over every detected
leaf, complete or not, is printed beside them. ``--per-leaf`` prints for every scored leaf
what went wrong (tip or base off, merged, petiole stub, split; bench.leaf_length.verdict).

Methods: rgb (RGB-only, the paper's fixed scale), paper (L = sqrt(BC² + AC²)), midline (3-D
length along the midline through the depth map). R² is of the measurement as a predictor of
the true length (no regression refit; the paper's R² is of a fitted regression, which can
only be higher). ``clean`` runs alongside. Last line (chosen preset):
``r2=<best> rmse_pct=<best> r2_paper_method=<x>`` (the issue's format; the scored set's size
``leaves=<complete>/<visible>`` is the line before it).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from processing.length.measure import measure_frame
from processing.length.params import LengthParams
from processing.length.score import METHODS, fit_stats, matches
from processing.length.visible import COMPLETE
from rigd.sim.presets import CLEAN, GREENHOUSE, make_scene
from rigd.sim.render import depth_rgb_camera, leaf_ids, render_depthcam, surface
from rigd.sim.mesh import Kind
from rigd.sim.scene import LEAF_NU, LEAF_NV
from rigd.sim.truth import leaf_sightings

MIN_IN_RANGE = 0.95  # share of a leaf's pixels inside the depth camera's range for it to be scored


def depth_range_mm(d) -> tuple[float, float]:
    """Depths the camera reports (levels 1..255 after rounding), mm."""
    return d.depth_offset_mm + 0.5 * d.depth_mm_per_level, d.depth_offset_mm + 255.5 * d.depth_mm_per_level


def scored_leaves(scene, triggers: range) -> tuple[dict[int, list[int]], int]:
    """({trigger: [truth leaf ids scored there]}, complete leaves left out as beyond the range), from truth only."""
    lo, hi = depth_range_mm(scene.trolley.depthcam)
    best: dict[int, tuple[int, int]] = {}  # leaf -> (visible px, trigger)
    complete = set()
    for t in triggers:
        cam = depth_rgb_camera(scene, t)
        sf = surface(scene, cam)
        ids = leaf_ids(sf)
        for k, s in leaf_sightings(scene, cam, ids).items():
            if not s.complete:
                continue
            complete.add(k)
            z = 10.0 * sf.Z[ids == k]
            if ((z > lo) & (z < hi)).mean() >= MIN_IN_RANGE and s.visible_px > best.get(k, (0, 0))[0]:
                best[k] = (s.visible_px, t)
    out: dict[int, list[int]] = {}
    for k, (_, t) in best.items():
        out.setdefault(t, []).append(k)
    return out, len(complete - set(best))


def truth_ends(scene, cam, tid: int) -> tuple[np.ndarray, np.ndarray]:
    """(base, tip) of a truth leaf's midrib projected into the camera's image, px."""
    mid = scene.leaves[tid - 1].mesh.vertices.reshape(LEAF_NU, LEAF_NV, 3)[:, LEAF_NV // 2]
    x, y = cam.project(mid[[0, -1]])
    return np.array([x[0], y[0]]), np.array([x[1], y[1]])


def diagnose(scene, cam, labels, ids, kind, tid: int, row: dict | None) -> dict:
    """What went wrong with one scored leaf's mask and ends (the --per-leaf table).

    cover: share of the truth leaf inside the measured mask; other / stem: shares of the
    measured mask on other leaves (merged) and on stems/petioles (a stub); pieces: measured
    leaves holding >= 5 % of the truth leaf (split); base / tip: distance of the measured
    ends from the truth midrib's ends, px (swapped = base and tip exchanged)."""
    t = ids == tid
    on = labels[t]
    pieces = int(sum(c >= 0.05 * t.sum() for c in np.bincount(on[on > 0])[1:])) if on.any() else 0
    out = dict(pieces=pieces, cover=0.0, other=0.0, stem=0.0, base=np.nan, tip=np.nan, swapped=False)
    if row is None:
        return out
    m = labels == row["leaf"]
    out.update(cover=float((m & t).sum() / t.sum()), other=float((m & (ids > 0) & ~t).sum() / m.sum()),
               stem=float((m & (kind == Kind.STEM)).sum() / m.sum()))
    b, e = truth_ends(scene, cam, tid)
    mb, me = np.array([row["base_x"], row["base_y"]]), np.array([row["tip_x"], row["tip_y"]])
    straight = np.linalg.norm(mb - b) + np.linalg.norm(me - e)
    swapped = np.linalg.norm(mb - e) + np.linalg.norm(me - b)
    if swapped < straight:
        out["swapped"] = True
        mb, me = me, mb
    out.update(base=float(np.linalg.norm(mb - b)), tip=float(np.linalg.norm(me - e)))
    return out


def verdict(d: dict) -> str:
    """The per-leaf diagnosis in words (several may hold)."""
    w = []
    if d["cover"] == 0.0:
        return "missed" + (" (split)" if d["pieces"] >= 2 else "")
    if d["pieces"] >= 2:
        w.append("split")
    if d["other"] > 0.05:
        w.append("merged")
    if d["stem"] > 0.02:
        w.append("stub")
    if d["tip"] > 15:
        w.append("tip-off")
    if d["base"] > 15:
        w.append("base-off")
    if d["swapped"]:
        w.append("swapped")
    return ",".join(w) or "ok"


def _overlay(path: Path, rgb, ids, wanted, fr) -> None:
    import cv2

    img = rgb[:, :, ::-1].copy()
    for k in wanted:
        cs, _ = cv2.findContours((ids == k).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, cs, -1, (0, 255, 255), 2)
    for i in range(1, int(fr.labels.max()) + 1):
        cs, _ = cv2.findContours((fr.labels == i).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, cs, -1, (255, 0, 255), 1)
    for r in fr.rows:
        pts = fr.midlines.get(r["leaf"])
        if pts is not None:
            cv2.polylines(img, [np.rint(pts).astype(np.int32)], False, (255, 255, 255), 2)
        cv2.circle(img, (int(r["base_x"]), int(r["base_y"])), 7, (0, 0, 255), 2)
        cv2.circle(img, (int(r["tip_x"]), int(r["tip_y"])), 5, (0, 0, 255), -1)
    cv2.imwrite(str(path), img)


def run(preset: str, seeds: list[int], triggers: range, p: LengthParams, truth_masks: bool = False,
        png: Path | None = None, per_leaf: bool = False) -> dict:
    got: dict[tuple[int, int], dict] = {}
    truth_mm: dict[tuple[int, int], float] = {}
    secs, wanted_n, beyond, found = [], 0, 0, 0
    for seed in seeds:
        scene = make_scene(seed, preset)
        d = scene.trolley.depthcam
        plan, out_of_range = scored_leaves(scene, triggers)
        beyond += out_of_range
        for t, wanted in sorted(plan.items()):
            wanted_n += len(wanted)
            rgb, levels, sf_rgb, _ = render_depthcam(scene, t)
            ids = leaf_ids(sf_rgb)
            t0 = time.perf_counter()
            fr = measure_frame(rgb, levels, d.depth_offset_mm, d.depth_mm_per_level, p,
                               labels=ids if truth_masks else None)
            secs.append(time.perf_counter() - t0)
            found += len(fr.rows)
            matched = dict(matches(fr.labels, ids, fr.rows, set(wanted)))
            for tid, row in matched.items():
                got[(seed, tid)] = row
                truth_mm[(seed, tid)] = 10.0 * scene.leaves[tid - 1].length_cm
            if per_leaf:
                cam = depth_rgb_camera(scene, t)
                for tid in sorted(wanted):
                    row = matched.get(tid)
                    dg = diagnose(scene, cam, fr.labels, ids, sf_rgb.kind, tid, row)
                    tru = 10.0 * scene.leaves[tid - 1].length_cm
                    err = 100.0 * (row["midline_mm"] - tru) / tru if row is not None else np.nan
                    seen = row["complete"] if row is not None else "-"
                    print(f"  leaf {preset} s{seed} t{t} id{tid} [{seen}]: true {tru:6.1f} mm midline {err:+6.1f} % "
                          f"cover {dg['cover']:.2f} other {dg['other']:.2f} stem {dg['stem']:.2f} "
                          f"pieces {dg['pieces']} base {dg['base']:5.1f} tip {dg['tip']:5.1f} px: {verdict(dg)}",
                          file=sys.stderr, flush=True)
            if png is not None:
                png.mkdir(parents=True, exist_ok=True)
                _overlay(png / f"{preset}_s{seed}_t{t:04d}.png", rgb, ids, wanted, fr)
            print(f"  {preset} row {seed} trigger {t}: {len(wanted)} scored leaf(s), "
                  f"{sum(k[0] == seed and k[1] in wanted for k in got)} detected", file=sys.stderr, flush=True)
    def stats_of(keys: list) -> dict:
        tr = np.array([truth_mm[k] for k in keys])
        out = {}
        for m in METHODS:
            ok = [i for i, k in enumerate(keys) if np.isfinite(got[k][m])]
            out[m] = fit_stats(np.array([got[keys[i]][m] for i in ok]), tr[ok]) if len(ok) >= 3 else None
        return out

    keys = sorted(got)
    whole = [k for k in keys if got[k]["complete"] == COMPLETE]
    reasons = {}
    for k in keys:
        reasons[got[k]["complete"]] = reasons.get(got[k]["complete"], 0) + 1
    return dict(wanted=wanted_n, beyond=beyond, detected=len(keys), complete=len(whole), reasons=reasons,
                found=found, stats=stats_of(whole), stats_all=stats_of(keys),
                s_per_frame=float(np.median(secs)) if secs else float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default=GREENHOUSE)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rows", type=int, default=8)
    ap.add_argument("--triggers", default="0:60:3", help="START:END:STEP searched for the scored leaves")
    ap.add_argument("--masks", choices=("detected", "truth"), default="detected",
                    help="truth = the simulator's leaf masks into the same length path")
    ap.add_argument("--png", type=Path, default=None, help="write an overlay per scored frame here")
    ap.add_argument("--per-leaf", action="store_true",
                    help="print per scored leaf (stderr) what went wrong: tip/base off, merged, stub, split")
    a = ap.parse_args()
    triggers = range(*[int(x) for x in a.triggers.split(":")])
    seeds = list(range(a.seed, a.seed + a.rows))
    p = LengthParams()
    res = {}
    print(f"masks: {a.masks}; rows {seeds[0]}..{seeds[-1]}")
    print(f"{'preset':11s} {'method':8s} {'n':>4s} {'R2':>7s} {'RMSE mm':>8s} {'RMSE %':>7s} {'bias %':>7s}")
    for preset in [a.preset] + ([CLEAN] if a.preset != CLEAN else []):
        r = res[preset] = run(preset, seeds, triggers, p, a.masks == "truth", a.png, a.per_leaf)
        for m in METHODS:
            s = r["stats"][m]
            if s is None:
                print(f"{preset:11s} {m[:-3]:8s}    -   (fewer than 3 scored leaves with this length)")
                continue
            print(f"{preset:11s} {m[:-3]:8s} {s['n']:4d} {s['r2']:7.3f} {s['rmse_mm']:8.1f} {s['rmse_pct']:7.1f} "
                  f"{s['bias_pct']:7.1f}")
        s = r["stats_all"]["midline_mm"]
        if s is not None:
            print(f"{preset:11s} {'(all det)':8s} {s['n']:4d} {s['r2']:7.3f} {s['rmse_mm']:8.1f} {s['rmse_pct']:7.1f} "
                  f"{s['bias_pct']:7.1f}   <- 3-D midline over every detected leaf, complete or not")
        det = r["detected"] / r["wanted"] if r["wanted"] else float("nan")
        why = " ".join(f"{k}:{v}" for k, v in sorted(r["reasons"].items()) if k != COMPLETE) or "none"
        print(f"{preset:11s} visible_leaves={r['wanted']} detected={r['detected']} ({det:.2f}) "
              f"measured_complete={r['complete']} (marked incomplete: {why}) complete_beyond_depth_range={r['beyond']} leaves_found={r['found']} "
              f"s_per_frame={r['s_per_frame']:.2f}", flush=True)
    st = res[a.preset]["stats"]
    ok = {m: s for m, s in st.items() if s is not None}
    print(f"leaves={res[a.preset]['complete']}/{res[a.preset]['wanted']} (scored: detected and marked complete / visible)")
    if not ok:
        print("r2=nan rmse_pct=nan r2_paper_method=nan")
        return
    best = max(ok.values(), key=lambda s: s["r2"])
    paper = ok.get("paper_mm")
    print(f"r2={best['r2']:.3f} rmse_pct={best['rmse_pct']:.1f} "
          f"r2_paper_method={paper['r2'] if paper else float('nan'):.3f}")


if __name__ == "__main__":
    main()
