"""Leaf detection alone on cached simulated images (issue 11): recall, false segments, why each miss.

Two steps, so that detection can be iterated on in seconds:

* ``cache``: render simulated rows and run the real depth pipeline once per image; each image that
  shows a complete leaf (wholly in frame, >= 97 % visible) is saved under DIR with its colour
  image, the stereo disparity, the simulator's exact disparity, the truth leaf ids and which
  leaves are complete;
* ``score``: run ``segment()`` (any ``--set`` parameters) on the cached images and score it the
  way ``bench/leaf_area.py`` does: a complete leaf is found when a detection in one of its
  complete views has IoU >= 0.5 with it.

Per set it prints the leaves found, false segments (detections mostly on no leaf), the mean share
of a found leaf's detection lying outside the leaf (``bleed``: it spoils the area) and each missed
leaf's diagnosis in its best view: ``dark`` / ``not green`` / ``far vote`` (under 60 % of the leaf
in the plant mask, and which test dropped it), ``merged+<ids>`` (one detection covers >= 50 % of the
leaf but also other leaves; ``bg`` = background), ``split`` (its largest piece covers < 50 %; with
the pieces' grey levels: a highlight is a bright piece), ``dropped`` (in the mask, no detection).

    .venv/bin/python bench/leaf_detect.py cache /tmp/d13 --preset greenhouse --seed 1 --rigs 1,2
    .venv/bin/python bench/leaf_detect.py score /tmp/d13 [--set t_int=0.3] [--disparity truth] [-v]
    .venv/bin/python bench/leaf_detect.py          # both on greenhouse seed 1, rigs 1, 2, in a temporary folder
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from calibration.models import ColourModel
from processing.errors import ProcessingError
from processing.params import make_params
from processing.report import truth_overlaps
from processing.segment.leaves import green_lit, segment
from processing.segment.watershed import plant_pixels

IOU = 0.5


def cache(out: Path, preset: str, seed: int, plants: int, sunlight: float, rigs: list[int], step: int) -> None:
    from processing.depth.pipeline import depth_image
    from rigd.sim.params import TrolleyParams
    from rigd.sim.presets import make_scene
    from rigd.sim.render import render_trigger

    out.mkdir(parents=True, exist_ok=True)
    tp = TrolleyParams(sunlight=sunlight)
    scene = make_scene(seed, preset, tp, n_plants=plants)
    hi = int(np.ceil((scene.plants[-1].x_cm + 60) / tp.baseline_cm))
    tag = f"{preset}_s{seed}_sun{sunlight:g}"
    p = make_params()
    for t in range(0, hi, step):
        f0, f1 = (render_trigger(scene, k, depthcam=False, rigs=rigs) for k in (t, t + 1))
        for ri in rigs:
            name, cp = tp.rigs[ri].name, tp.rigs[ri].camera
            truth = f0.truth.rigs[name]
            complete = [lid for lid, s in truth.leaves.items() if s.complete]
            if not complete:
                continue
            cm = ColourModel(cp.f)
            a, b = f0.rigs[name], f1.rigs[name]
            try:
                disp = depth_image(a.colour, b.colour, a.tof_distance, cm, cp.tof_model(), tp.baseline_cm, p).disparity
            except ProcessingError as exc:  # refused by the depth stage: skipped, as the bench counts it
                print(f"{tag} {name} t{t}: {exc}", file=sys.stderr)
                continue
            z = truth.colour_depth.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                exact = np.where(z > 0, abs(tp.baseline_cm) * cm.f / z, np.nan).astype(np.float32)
            np.savez_compressed(out / f"{tag}_{name}_t{t:03d}.npz", rgb=a.colour, disp=disp, disp_exact=exact,
                                truth=truth.colour_leaf_id.astype(np.int32), complete=np.array(complete, np.int32),
                                d_far=abs(tp.baseline_cm) * cm.f / p.plant_z_max_cm)
            print(f"{tag} {name} t{t}: {len(complete)} complete", file=sys.stderr)


def diagnose(lid: int, labels: np.ndarray, truth: np.ndarray, rgb: np.ndarray, plant: np.ndarray,
             lit: np.ndarray, bright: np.ndarray) -> str:
    """Why leaf ``lid`` has no detection with IoU >= 0.5 in this view (see the module docstring)."""
    lm = truth == lid
    n = lm.sum()
    if plant[lm].mean() < 0.6:
        if bright[lm].mean() < 0.6:
            return "dark"
        return "not green" if lit[lm].mean() < 0.6 else "far vote"
    ids, cnt = np.unique(labels[lm], return_counts=True)
    cnt = cnt[ids > 0]
    ids = ids[ids > 0]
    if not ids.size:
        return "dropped"
    big = ids[np.argmax(cnt)]
    if cnt.max() >= 0.5 * n:
        dm = labels == big
        t_ids, t_cnt = np.unique(truth[dm], return_counts=True)
        other = [f"{'bg' if t == 0 else int(t)}:{c / dm.sum():.0%}" for t, c in zip(t_ids, t_cnt)
                 if t != lid and c >= 0.1 * dm.sum()]
        return "merged+" + ",".join(other) if other else "merged(small)"
    grey = rgb.astype(np.float32).mean(axis=2)
    pieces = sorted(zip(cnt, ids), reverse=True)[:4]
    desc = " ".join(f"{c / n:.0%}@{grey[lm & (labels == i)].mean():.0f}" for c, i in pieces)
    return f"split({desc}; unlabelled {(labels[lm] == 0).mean():.0%})"


def score(cache_dir: Path, params, disparity: str, verbose: bool, pattern: str) -> dict:
    files = sorted(cache_dir.glob(pattern))
    sets: dict[str, dict] = defaultdict(lambda: dict(complete=set(), found=set(), fp=0, det=0, bleed=[],
                                                     cover=[], miss={}, images=0))
    seconds = []
    for f in files:
        z = np.load(f)
        tag = f.name.split("_rig")[0] if "_rig" in f.name else f.name.rsplit("_", 2)[0]
        view = f.name[len(tag) + 1:-4]
        s = sets[tag]
        s["images"] += 1
        rgb, truth = z["rgb"], z["truth"]
        disp = z["disp_exact" if disparity == "truth" else "disp"]
        d_far = float(z["d_far"])
        t0 = time.process_time()
        labels, leaves = segment(rgb, disp, params=params, d_far=d_far)
        seconds.append(time.process_time() - t0)
        s["det"] += len(leaves)
        best: dict[int, float] = {}
        for lf in leaves:
            lm = labels == lf.label
            ids, ious, cnt = truth_overlaps(lm, truth)
            background = int(lm.sum()) - int(cnt.sum())
            if not ids.size or (background > 0 and background >= cnt.max()):  # mostly on no leaf (ties: no leaf)
                s["fp"] += 1
            for lid, iou, c in zip(ids, ious, cnt):
                if iou > best.get(int(lid), 0):
                    best[int(lid)] = iou
                if iou >= IOU and int(lid) in z["complete"]:
                    s["bleed"].append(1 - c / lm.sum())
                    s["cover"].append(c / (truth == lid).sum())
        plant = lit = bright = None
        for lid in map(int, z["complete"]):
            s["complete"].add(lid)
            if best.get(lid, 0) >= IOU:
                s["found"].add(lid)
                continue
            if plant is None:
                plant = plant_pixels(rgb, disp, params, d_far)
                lit = green_lit(rgb, params.exg_t, 0)
                bright = green_lit(rgb, -3.0, params.min_grey)  # brightness alone (any colour passes)
            why = diagnose(lid, labels, truth, rgb, plant, lit, bright)
            prev = s["miss"].get(lid)
            if prev is None or best.get(lid, 0) > prev[0]:
                s["miss"][lid] = (best.get(lid, 0), view, why, int((truth == lid).sum()))
    tot = dict(complete=0, found=0, fp=0, det=0, bleed=[], cover=[])
    by_preset: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
    for tag, s in sorted(sets.items()):
        found = s["found"] & s["complete"]
        print(f"{tag:<26} {s['images']:3d} images  found {len(found):3d}/{len(s['complete']):3d}  "
              f"false {s['fp']:4d}/{s['det']:4d}  bleed {np.mean(s['bleed']) if s['bleed'] else 0:.3f}  "
              f"cover {np.mean(s['cover']) if s['cover'] else 0:.3f}")
        if verbose:
            for lid, (iou, view, why, px) in sorted(s["miss"].items()):
                if lid not in found:
                    print(f"    miss leaf {lid:4d} ({px:6d} px) best IoU {iou:.2f} in {view}: {why}")
        bp = by_preset[tag.split("_")[0]]
        bp[0] += len(found)
        bp[1] += len(s["complete"])
        bp[2] += s["fp"]
        tot["complete"] += len(s["complete"])
        tot["found"] += len(found)
        tot["fp"] += s["fp"]
        tot["det"] += s["det"]
        tot["bleed"] += s["bleed"]
        tot["cover"] += s["cover"]
    for name, (fd, cp, fp) in sorted(by_preset.items()):
        print(f"{name:<26} found {fd}/{cp} ({100 * fd / max(cp, 1):.1f} %)  false {fp}")
    print(f"{'all':<26} found {tot['found']}/{tot['complete']} ({100 * tot['found'] / max(tot['complete'], 1):.1f} %)  "
          f"false {tot['fp']}/{tot['det']}  bleed {np.mean(tot['bleed']) if tot['bleed'] else 0:.3f}  "
          f"cover {np.mean(tot['cover']) if tot['cover'] else 0:.3f}  detection {np.median(seconds) if seconds else float('nan'):.3f} CPU s/image (median)")
    return tot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    # No step given (``make bench``): cache one small greenhouse set in a temporary folder and score it.
    sub = ap.add_subparsers(dest="cmd")
    c = sub.add_parser("cache")
    c.add_argument("dir", type=Path)
    c.add_argument("--preset", default="greenhouse")
    c.add_argument("--seed", type=int, default=1)
    c.add_argument("--plants", type=int, default=2)
    c.add_argument("--sunlight", type=float, default=0.0)
    c.add_argument("--rigs", default="1,2")
    c.add_argument("--step", type=int, default=2, help="every STEP-th trigger of the row")
    s = sub.add_parser("score")
    s.add_argument("dir", type=Path)
    s.add_argument("--glob", default="*.npz", help="which cached images (e.g. 'greenhouse_s[12]_*')")
    s.add_argument("--disparity", choices=("stereo", "truth"), default="stereo")
    s.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    s.add_argument("-v", "--verbose", action="store_true", help="one line per missed leaf")
    a = ap.parse_args()
    if a.cmd is None:
        import tempfile

        with tempfile.TemporaryDirectory(prefix="leaf_detect_") as tmp:
            cache(Path(tmp), "greenhouse", 1, 2, 0.0, [1, 2], 2)
            score(Path(tmp), make_params({}, where="leaf_detect"), "stereo", False, "*.npz")
        return
    if a.cmd == "cache":
        cache(a.dir, a.preset, a.seed, a.plants, a.sunlight, [int(x) for x in a.rigs.split(",")], a.step)
        return
    try:
        p = make_params(dict(item.partition("=")[::2] for item in a.set), where="leaf_detect --set")
    except ProcessingError as exc:
        sys.exit(str(exc))
    score(a.dir, p, a.disparity, a.verbose, a.glob)


if __name__ == "__main__":
    main()
