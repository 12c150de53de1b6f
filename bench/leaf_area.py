"""Leaves and plants on a simulated row: detection, per-view and fused leaf areas, per-plant totals.

    .venv/bin/python bench/leaf_area.py [--preset greenhouse|clean] [--seed N] [--plants P]
        [--sunlight X] [--triggers A:B] [--rigs 0,1,2,3]

Renders the row in-process (rigd.sim), runs the per-image step (processing.runner.process_image:
depth, leaves, surface, area) and the row step (processing.fuse.row_results: trolley
coordinates, linking, fusion, plants) exactly as `rigd process` does, and scores them
against the simulator's truth over the leaves fully visible (truth ``complete``) in at
least one view:

* detected: share of those leaves matched (IoU >= 0.5) by a detection in one of their complete views;
* per view: measured vs true area of every matched complete view (smoothed and raw);
* fused: each physical leaf's fused area vs the truth leaf most of its detections matched;
* plants: per plant, the sum of the fused areas of its (assigned) physical leaves that are
  truth-complete leaves, against the true total of those leaves;
* speed: seconds per image of detection + surface + area (depth printed beside).

The /plants table comes from the truth label sightings of the lowest rig (first trigger a
label is wholly in view, as the daemon reads it). Last line:
``detected=<fraction> r=<r> rmse_pct=<x> plant_err_pct=<y> s_per_image=<z>``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

import numpy as np

from calibration.models import ColourModel
from processing.errors import ProcessingError
from processing.fuse import row_results
from processing.fuse.ends import leaf_ends
from processing.params import Params, make_params
from processing.report import area_stats, truth_overlaps
from processing.depth.pipeline import depth_image
from processing.measure.leaves import labelled_leaves, measure_leaves
from processing.measure.tof_tilt import tof_samples
from processing.runner import process_image
from processing.segment.leaves import segment
from rigd.sim.params import TrolleyParams
from rigd.sim.presets import PRESETS, PROCESSING_DEFAULT, make_scene
from rigd.sim.render import render_trigger


def rstats(m, t) -> tuple[float, float, float]:
    """(r, RMSE cm², RMSE as % of the mean true area); NaN where undefined."""
    st = area_stats(m, t)
    return tuple(float("nan") if st[k] is None else st[k] for k in ("r", "rmse_cm2", "rmse_pct"))


def fmt(name, m, t) -> str:
    r, rmse, pct = rstats(m, t)
    return f"{name:<28} n={len(m):4d}  r={r:.3f}  RMSE={rmse:6.2f} cm² ({pct:.1f} % of mean {np.mean(t):.1f})"


MEASURE_CPU: list[tuple[float, int]] = []  # (CPU s of surface + area, leaves) per image (truth-mask runs)


def _view(f0, f1, truth, cm, tm, baseline_cm, params, masks: str, disparity: str):
    """(labels, rows, detection + surface + area seconds, depth seconds) of one image."""
    if masks == "detected" and disparity == "stereo":
        dep, labels, rows, as_ = process_image(f0.colour, f1.colour, f0.tof_distance, cm, tm, baseline_cm, params)
        return labels, rows, as_, dep.seconds
    t0 = time.perf_counter()
    if disparity == "truth":
        z = truth.colour_depth.astype(np.float32)
    else:
        z = depth_image(f0.colour, f1.colour, f0.tof_distance, cm, tm, baseline_cm, params).z_cm
    ds = time.perf_counter() - t0
    t1 = time.perf_counter()
    if masks == "truth":
        labels, leaves = labelled_leaves(truth.colour_leaf_id, params.min_px)
    else:
        disp = np.where(z > 0, abs(baseline_cm) * cm.f / z, np.nan).astype(np.float32)
        labels, leaves = segment(f0.colour, disp, params=params, d_far=abs(baseline_cm) * cm.f / params.plant_z_max_cm)
    c0 = time.process_time()
    rows = leaf_ends(labels, measure_leaves(z, labels, leaves, cm, params,
                                            tof=tof_samples(f0.tof_distance, cm, tm, params.z_near_cm)), cm)
    MEASURE_CPU.append((time.process_time() - c0, len(leaves)))
    return labels, rows, time.perf_counter() - t1, ds


def run(preset: str, seed: int, plants: int, sunlight: float, triggers: str | None, rigs: list[int],
        params: Params, log=print, masks: str = "detected", disparity: str = "stereo") -> dict:
    tp = TrolleyParams(sunlight=sunlight)
    scene = make_scene(seed, preset, tp, n_plants=plants)
    if triggers:
        lo, hi = map(int, triggers.split(":"))
    else:  # the whole row: from the first plant entering the view to the last one leaving it
        lo, hi = 0, int(np.ceil((scene.plants[-1].x_cm + 60) / tp.baseline_cm)) if scene.plants else 8
    true_area = {lf.id: lf.area_cm2 for lf in scene.leaves}
    plant_of = {lf.id: lf.plant_index for lf in scene.leaves}
    frames = {}
    dets, t_area, t_depth = [], [], []
    truth_of_det, view_scores = [], []  # per detection: matched truth leaf id (or 0)
    view_truth = []  # per detection: (truth leaf overlapped most, its IoU, pixels / that leaf's visible pixels)
    overlaps = []  # per detection: (its pixels, {truth leaf: (shared pixels, that leaf's visible pixels)})
    complete_views: dict[int, list[tuple[str, int]]] = {}
    found_in_complete: set[int] = set()
    label_first: dict[int, int] = {}
    n_img = (hi - lo) * len(rigs)
    truth_only = masks == "truth" and disparity == "truth"
    failed: list[str] = []
    done = 0
    for i in range(lo, hi):
        for t in (i, i + 1):
            if t not in frames:
                # Truth masks and depth need no images: the noise-free render is ~8x faster.
                frames[t] = render_trigger(scene, t, depthcam=False, rigs=rigs, noise=not truth_only)
        frames.pop(i - 1, None)
        for ri in rigs:
            name = tp.rigs[ri].name
            cp = tp.rigs[ri].camera
            cm, tm = ColourModel(cp.f), cp.tof_model()
            f0, f1 = frames[i].rigs[name], frames[i + 1].rigs[name]
            truth = frames[i].truth.rigs[name]
            try:
                labels, rows, as_, ds = _view(f0, f1, truth, cm, tm, tp.baseline_cm, params, masks, disparity)
            except ProcessingError as exc:  # the depth stage refused the image: counted, not hidden
                failed.append(f"{name} trigger {i}: {exc}")
                rows, labels, as_ = [], None, None
            if as_ is not None:
                t_depth.append(ds)
                t_area.append(as_)
            tid = truth.colour_leaf_id
            for row in rows:
                ids, ious, shared = truth_overlaps(labels == row["leaf"], tid)
                px = int((labels == row["leaf"]).sum())
                overlaps.append((px, {int(t): (int(c), int(round(c / u - px + c))) for t, c, u in zip(ids, shared, ious)}))
                best, best_iou = (int(ids[np.argmax(ious)]), float(ious.max())) if ids.size else (0, 0.0)
                match = best if best_iou >= 0.5 else 0
                dets.append(dict(row, rig=name, trigger=i, baseline_cm=tp.baseline_cm))
                # Diagnostics only (the worst-leaf lines): this view against the truth leaf it overlaps most.
                view_truth.append((best, float(best_iou), row["pixels"] / max(int((tid == best).sum()), 1) if best else 0.0))
                truth_of_det.append(match)
                if match and truth.leaves[match].complete:
                    found_in_complete.add(match)
                    view_scores.append((row["area_cm2"], row["area_raw_cm2"], true_area[match]))
            for lid, s in truth.leaves.items():
                if s.complete:
                    complete_views.setdefault(lid, []).append((name, i))
            done += 1
            print(f"\r  image {done}/{n_img}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    # The session's /plants table as the daemon would write it: a label is read at the first
    # trigger its card is wholly inside the lowest rig's colour view (geometry; occlusion ignored).
    low = min(range(len(tp.rigs)), key=lambda r: tp.rigs[r].height_cm)
    cml = ColourModel(tp.rigs[low].camera.f)
    for pl in scene.plants:
        for t in range(lo, hi):
            cx, cy, _ = scene.colour_centre(low, t)
            c = pl.label_corners()
            u, v = cml.project(c[:, 0] - cx, c[:, 1] - cy, c[:, 2])
            if (u >= 0).all() and (u <= 2 * cml.xm).all() and (v >= 0).all() and (v <= 2 * cml.ym).all():
                label_first[pl.index] = t
                break
    order = sorted(label_first, key=lambda k: label_first[k])
    plant_rows = [dict(plant_id=scene.plants[k].id, first_trigger=label_first[k]) for k in order]
    position_cm = np.array([scene.shift_cm(t) for t in range(hi + 1)])
    cm0 = ColourModel(tp.rigs[min(rigs)].camera.f)
    t0 = time.perf_counter()
    placed, phys, plants_out = row_results(dets, position_cm, plant_rows, cm0.xm * params.label_z_cm / cm0.f,
                                           params, start=lo)
    fuse_s = time.perf_counter() - t0
    # Truth of each physical leaf: the truth leaf most of its detections matched.
    votes: dict[int, Counter] = {}
    for d, lid in zip(placed, truth_of_det):
        votes.setdefault(d["physical"], Counter())[lid] += 1
    targets = set(complete_views)
    fm, fr, ft, seen = [], [], [], Counter()
    phys_truth = {}
    worst = []
    for pl in phys:
        lid, _ = votes[pl["leaf_id"]].most_common(1)[0]
        phys_truth[pl["leaf_id"]] = lid
        if lid in targets and lid in found_in_complete and pl["whole"]:
            seen[lid] += 1
            worst.append((abs(pl["area_cm2"] - true_area[lid]), pl, lid))
            fm.append(pl["area_cm2"])
            fr.append(pl["area_raw_cm2"])
            ft.append(true_area[lid])
    # Plants: measured = fused areas assigned to the plant (our assignment), over truth-complete leaves.
    id_of = {pl.index: pl.id for pl in scene.plants}
    index_of = {v: i for i, v in id_of.items()}

    def plant_sums(truth_of: dict) -> list[tuple[dict, int | None, float, float]]:
        """(plant row, its scene index, measured, true) per /plants row, each physical leaf counted
        for the truth leaf ``truth_of`` gives it."""
        out = []
        for prow in plants_out:
            k = index_of.get(prow["plant_id"])
            true_set = {lid for lid in targets if plant_of.get(lid) == k}
            meas = sum(pl["area_cm2"] for pl in phys
                       if pl["plant_id"] == prow["plant_id"] and truth_of[pl["leaf_id"]] in true_set)
            out.append((prow, k, meas, sum(true_area[lid] for lid in true_set)))
        return out

    plant_err = []
    lines = []
    for prow, k, meas, tru in plant_sums(phys_truth):
        pid = prow["plant_id"]
        if tru > 0:
            plant_err.append(100 * abs(meas / tru - 1))
        where = f" x {prow['x_cm']:6.1f} (true {scene.plants[k].x_cm:6.1f})" if k is not None else ""
        lines.append(f"  plant {pid or '(none)':<18}{where} leaves {prow['n_leaves']:3d}  total {prow['total_area_cm2']:8.1f} cm²"
                     f"  | complete leaves: measured {meas:8.1f} true {tru:8.1f} cm²")
    # Plant assignment: fused leaves of a truth-complete leaf given to the truth leaf's own plant.
    assigned = [pl["plant_id"] == id_of.get(plant_of.get(phys_truth[pl["leaf_id"]])) for pl in phys
                if phys_truth[pl["leaf_id"]] in targets]
    lines.append(f"  plant assignment: {sum(assigned)}/{len(assigned)} leaves on their own plant")
    # Where each plant's error comes from (diagnostic; it adds up to the scored error): the true area of
    # complete leaves that no detection matched (missed), that were matched but no physical leaf is
    # mostly theirs (pieces: split detections, or tracks mostly of other segments), whose physical
    # leaves all went to another plant (assignment), and the fused areas' error over the rest (area,
    # duplicates included).
    matched_any = set(truth_of_det) - {0}
    parts = []
    for prow, k, meas, tru in plant_sums(phys_truth):
        if tru <= 0:
            continue
        miss = piece = asg = area = 0.0
        for lid in (lid for lid in targets if plant_of.get(lid) == k):
            own = [pl for pl in phys if phys_truth[pl["leaf_id"]] == lid]
            on = [pl["area_cm2"] for pl in own if pl["plant_id"] == prow["plant_id"]]
            if on:
                area += sum(on) - true_area[lid]
            elif own:
                asg += true_area[lid]
            elif lid in matched_any:
                piece += true_area[lid]
            else:
                miss += true_area[lid]
        row = 100 * np.array([-miss, -piece, -asg, area]) / tru
        parts.append(row)
        lines.append(f"  plant {prow['plant_id']:<18} error {100 * (meas / tru - 1):+6.1f} % = missed {row[0]:+6.1f} "
                     f"pieces {row[1]:+6.1f} assignment {row[2]:+6.1f} area {row[3]:+6.1f} (% of its true total)")
    if parts:
        m = np.mean(parts, 0)
        lines.append(f"  plant error parts, mean over plants: missed {m[0]:+.1f} pieces {m[1]:+.1f} assignment {m[2]:+.1f} "
                     f"area {m[3]:+.1f} %")
    vm, vr, vt = (np.array(x) for x in zip(*view_scores)) if view_scores else (np.zeros(0),) * 3
    detected = len(found_in_complete & targets) / max(len(targets), 1)
    r, rmse, pct = rstats(fm, ft)
    s_img = float(np.median(t_area)) if t_area else float("nan")
    log(f"{n_img} images ({preset} preset, seed {seed}, {plants} plants, sunlight {sunlight}, triggers {lo}..{hi - 1}, "
        f"rigs {rigs}); surface {params.surface}, stereo {params.method}; masks {masks}, disparity {disparity}")
    log(f"depth: median {np.median(t_depth):.2f} s/image; detection + surface + area: median {s_img:.2f} s/image "
        f"(paper 1 s + 44 s); row step (fuse + plants) {fuse_s:.2f} s")
    if MEASURE_CPU:
        cpu = np.array(MEASURE_CPU, float)
        log(f"surface + area alone: median {np.median(cpu[:, 0]):.2f} CPU s/image ({cpu[:, 1].mean():.1f} leaves/image, "
            f"{cpu[:, 0].sum() / max(cpu[:, 1].sum(), 1):.3f} CPU s/leaf; CPU time, less inflated by other jobs than wall)")
    for f in failed:
        log(f"depth failed: {f}")
    log(f"leaves complete in >= 1 view: {len(targets)}; detected (IoU >= 0.5 in a complete view): "
        f"{len(found_in_complete & targets)} ({100 * detected:.1f} %)")
    log(f"physical leaves: {len(phys)} tracks from {len(dets)} detections; complete truth leaves split over "
        f"several tracks: {sum(1 for v in seen.values() if v > 1)}")
    for lid in sorted(k for k, v in seen.items() if v > 1):
        parts = [f"{pl['rig']} t{pl['first_trigger']}-{pl['last_trigger']} n={pl['n_views']} x={pl['x_cm']:.1f} "
                 f"y={pl['y_cm']:.1f} z={pl['z_cm']:.1f} {pl['area_cm2']:.0f} cm²"
                 for pl in phys if phys_truth[pl["leaf_id"]] == lid and pl["whole"]]
        log(f"  split: truth leaf {lid} ({true_area[lid]:.0f} cm²): " + "; ".join(parts))
    log(fmt("single view, smoothed", vm, vt))
    log(fmt("single view, raw", vr, vt))
    log(fmt("fused per leaf, smoothed", fm, ft))
    log(fmt("fused per leaf, raw", fr, ft))
    # The worst fused leaves and why: masks (IoU of its whole views with the truth leaf, their pixels
    # against the leaf's visible pixels: < 1 partial, > 1 bled) or depth (good masks, area still off:
    # the median area of its views whose IoU >= 0.8 says what fusing only good masks would give).
    for err, pl, lid in sorted(worst, key=lambda w: -w[0])[:10]:
        mine = [(d, vt) for d, vt in zip(placed, view_truth) if d["physical"] == pl["leaf_id"]]
        on = [(d, vt) for d, vt in mine if d["whole"] and vt[0] == lid]
        good = [d["area_cm2"] for d, vt in on if vt[1] >= 0.8]
        views = [f"{d['area_cm2']:.0f}/{d['facing']:.2f}/{d.get('occluded', 0):.2f}/{vt[1] if vt[0] == lid else 0:.2f}"
                 f"{'' if d['whole'] else 'b'}" for d, vt in mine]
        iou = np.median([vt[1] for _, vt in on]) if on else 0.0
        pxr = np.median([vt[2] for _, vt in on]) if on else float("nan")
        log(f"  worst fused: truth leaf {lid} {true_area[lid]:.1f} cm², fused {pl['area_cm2']:.1f} "
            f"({pl['n_used']}/{pl['n_views']} views used); its whole views: median IoU {iou:.2f}, pixels / true "
            f"{pxr:.2f}; {len(good)} with IoU >= 0.8" + (f" (median {np.median(good):.0f} cm²)" if good else "")
            + f"; views (area/facing/occluded/IoU, b = cut by the frame) {' '.join(views)}")
    for ln in lines:
        log(ln)
    pe = float(np.mean(plant_err)) if plant_err else float("nan")
    log(f"per-plant total over complete leaves: mean |error| {pe:.1f} %, max {max(plant_err, default=float('nan')):.1f} %")
    # Diagnostic, not the scored figures above: a physical leaf whose views are mostly poor segments
    # (IoU < 0.5) has majority truth 0, so its area is left out of the plant sums above even when its
    # matched views (IoU >= 0.5) are all of one complete leaf. Here each physical leaf with a matched
    # view is that leaf's: every physical leaf a leaf is split over counts (as /plants counts it).
    def diagnostic(title: str, truth_of: dict) -> tuple[str, tuple]:
        """(log line, (r, RMSE, RMSE %, per-plant mean |error| %, complete leaves over several physical
        leaves)) with each physical leaf judged the leaf ``truth_of`` gives it."""
        m_, t_ = [], []
        for pl in phys:
            lid = truth_of[pl["leaf_id"]]
            if lid in targets and lid in found_in_complete and pl["whole"]:
                m_.append(pl["area_cm2"])
                t_.append(true_area[lid])
        err = [100 * abs(meas / tru - 1) for _, _, meas, tru in plant_sums(truth_of) if tru > 0]
        n_split = sum(1 for c in Counter(v for v in truth_of.values() if v in targets).values() if c > 1)
        pe_ = float(np.mean(err)) if err else float("nan")
        return (f"diagnostic, {title}: " + fmt("fused", m_, t_).strip() + f"; complete leaves over several physical "
                f"leaves {n_split}; per-plant total mean |error| {pe_:.1f} %"), (*rstats(m_, t_), pe_, n_split)

    any_truth = {k: next((lid for lid, _ in c.most_common() if lid), 0) for k, c in votes.items()}
    line, any_vote = diagnostic("each physical leaf given the leaf its matched views matched most", any_truth)
    log(line)
    # Diagnostic: the row step may fuse one image's pieces into one view of a leaf; here each physical
    # leaf's detections of one image count as one view, matched when their union has IoU >= 0.5 with a
    # truth leaf (pieces are disjoint), and the physical leaf is the leaf most of its views matched.
    view_votes: dict[int, Counter] = {}
    for key, members in _image_groups(placed).items():
        px = sum(overlaps[i][0] for i in members)
        shared: Counter = Counter()
        size = {}
        for i in members:
            for lid, (c, n) in overlaps[i][1].items():
                shared[lid] += c
                size[lid] = n
        ious = {lid: c / (px + size[lid] - c) for lid, c in shared.items()}
        best = max(ious, key=ious.get) if ious else 0
        view_votes.setdefault(key[0], Counter())[best if best and ious[best] >= 0.5 else 0] += 1
    view_truth_of = {k: c.most_common(1)[0][0] for k, c in view_votes.items()}
    log(diagnostic("each image's detections of a physical leaf as one view (their union's IoU)", view_truth_of)[0])
    return dict(detected=detected, r=r, rmse_pct=pct, plant_err_pct=pe, s_per_image=s_img,
                view=rstats(vm, vt), view_raw=rstats(vr, vt), fused_raw=rstats(fr, ft), n_targets=len(targets),
                any_vote=any_vote,
                # For diagnostics (scripts that call run()): the row step's tables and their truth.
                details=dict(placed=placed, physical=phys, phys_truth=phys_truth, truth_of_det=truth_of_det, view_truth=view_truth,
                             true_area=true_area, targets=targets, found=found_in_complete, plant_of=plant_of))


def _image_groups(placed: list[dict]) -> dict[tuple, list[int]]:
    """(physical leaf, rig, trigger) -> indices of its detections in that image."""
    out: dict[tuple, list[int]] = {}
    for i, d in enumerate(placed):
        out.setdefault((d["physical"], d["rig"], d["trigger"]), []).append(i)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", choices=PRESETS, default=PROCESSING_DEFAULT)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--plants", type=int, default=3)
    ap.add_argument("--sunlight", type=float, default=0.0)
    ap.add_argument("--triggers", default=None, help="START:END (default: the whole row)")
    ap.add_argument("--rigs", default="0,1,2,3")
    ap.add_argument("--surface", default=None, help="loess (default), local-linear, raw")
    ap.add_argument("--method", default=None, help="stereo optimiser (default: the params default)")
    ap.add_argument("--masks", choices=("detected", "truth"), default="detected",
                    help="truth: the simulator's visible leaf masks instead of detection (isolates surface, "
                         "area, fusion and plant errors)")
    ap.add_argument("--disparity", choices=("stereo", "truth"), default="stereo",
                    help="truth: the simulator's exact depth instead of stereo (isolates depth errors)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override one processing parameter (repeatable), e.g. --set data_term=census")
    a = ap.parse_args()
    over = {k: v for k, v in (("surface", a.surface), ("method", a.method)) if v}
    for item in a.set:
        name, _, value = item.partition("=")
        over[name] = value
    try:
        p = make_params(over, where="leaf_area --set")  # the CLI's one message for a bad parameter
    except ProcessingError as exc:
        sys.exit(str(exc))
    res = run(a.preset, a.seed, a.plants, a.sunlight, a.triggers, [int(x) for x in a.rigs.split(",")], p,
              masks=a.masks, disparity=a.disparity)
    print(f"detected={res['detected']:.3f} r={res['r']:.3f} rmse_pct={res['rmse_pct']:.1f} "
          f"plant_err_pct={res['plant_err_pct']:.1f} s_per_image={res['s_per_image']:.2f}")


if __name__ == "__main__":
    main()
