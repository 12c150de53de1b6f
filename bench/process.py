"""Processing-stage benchmark on a simulated row: speed per image and leaf-area accuracy.

    .venv/bin/python bench/process.py [--seed 1] [--plants 4] [--triggers 2:8] [--rigs 0,1,2,3] [--preset greenhouse]

Prints: seconds per image for depth (ToF range + stereo) and for leaves + area (paper:
61 s + 44 s per image); the correlation / RMSE of measured vs true area over the fully
visible leaves (truth ``complete``), (a) measured on the truth leaf mask with our stereo
depth — the depth + area part alone — and (b) end to end, our detected leaves matched to
the truth leaf with IoU >= 0.5 (paper: r = 0.97, RMSE 10.97 cm² over 149 leaves).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calibration.models import ColourModel
from processing.measure.area import leaf_area_cm2
from processing.params import Params
from processing.runner import process_image
from rigd.sim.params import TrolleyParams
from rigd.sim.render import render_trigger
from rigd.sim.presets import PRESETS, PROCESSING_DEFAULT, make_scene


def stats(m, t):
    m, t = np.asarray(m), np.asarray(t)
    if m.size < 2:
        return f"n={m.size}"
    r = np.corrcoef(m, t)[0, 1]
    rmse = np.sqrt(np.mean((m - t) ** 2))
    rel = np.median(np.abs(m / t - 1))
    return f"n={m.size}  r={r:.3f}  RMSE={rmse:.2f} cm²  median |rel err|={100 * rel:.1f} %  mean true {t.mean():.1f} cm²"


def middlebury() -> None:
    """Bad-pixel rates on the Middlebury pairs: bench/stereo.py's tables (every method, with and
    without the synthetic ToF range, against StereoSGBM; held-out pairs; eq. 9 energies)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import stereo

    stereo.middlebury_table(stereo.have_expansion())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--plants", type=int, default=4)
    ap.add_argument("--triggers", default="2:8")
    ap.add_argument("--rigs", default="0,1,2,3")
    ap.add_argument("--method", default=None, help="Stereo optimiser (default: the params default, sgm).")
    ap.add_argument("--middlebury", action="store_true", help="Also run the Middlebury stereo comparison.")
    ap.add_argument("--preset", choices=PRESETS, default=PROCESSING_DEFAULT, help="simulated scene (default greenhouse)")
    a = ap.parse_args()
    if a.middlebury:
        middlebury()
    lo, hi = map(int, a.triggers.split(":"))
    rigs = [int(x) for x in a.rigs.split(",")]
    tp = TrolleyParams()
    scene = make_scene(a.seed, a.preset, tp, n_plants=a.plants)
    true_area = {lf.id: lf.area_cm2 for lf in scene.leaves}
    frames = {i: render_trigger(scene, i, depthcam=False, rigs=rigs) for i in range(lo, hi + 1)}
    t_depth, t_area = [], []
    a_m, a_t, e_m, e_t, g_m = [], [], [], [], []
    n_complete = n_found = 0
    for i in range(lo, hi):
        for ri in rigs:
            name = tp.rigs[ri].name
            cp = tp.rigs[ri].camera
            cm, tm = ColourModel(cp.f), cp.tof_model()
            f0, f1 = frames[i].rigs[name], frames[i + 1].rigs[name]
            params = Params(method=a.method) if a.method else Params()
            dep, labels, rows, as_ = process_image(f0.colour, f1.colour, f0.tof_distance, cm, tm,
                                                   tp.baseline_cm, params)
            disp, z = dep.disparity, dep.z_cm
            t_depth.append(dep.seconds)
            t_area.append(as_)
            truth = frames[i].truth.rigs[name]
            for lid, s in truth.leaves.items():
                if not s.complete:
                    continue
                tmask = truth.colour_leaf_id == lid
                # Depth over the whole image: every fully visible leaf counts (ToF range or not).
                n_complete += 1
                a_m.append(leaf_area_cm2(z, tmask, cm))
                a_t.append(true_area[lid])
                g_m.append(leaf_area_cm2(truth.colour_depth, tmask, cm))
                best, best_row = 0.0, None
                for row in rows:
                    lm = labels == row["leaf"]
                    inter = (lm & tmask).sum()
                    if inter:
                        iou = inter / (lm | tmask).sum()
                        if iou > best:
                            best, best_row = iou, row
                if best >= 0.5:
                    n_found += 1
                    e_m.append(best_row["area_cm2"])
                    e_t.append(true_area[lid])
    n = len(t_depth)
    print(f"{n} images ({a.preset} preset, seed {a.seed}, {a.plants} plants, triggers {lo}..{hi - 1}, "
          f"rigs {rigs}), method {a.method or Params().method}")
    print(f"depth (ToF range + stereo): median {np.median(t_depth):.2f} s/image (paper 61 s)")
    print(f"leaves + area:              median {np.median(t_area):.2f} s/image (paper 44 s)")
    print(f"(0) truth mask + true depth: {stats(g_m, a_t)}  (the mesh method's own limit)")
    print(f"(a) truth mask + our depth: {stats(a_m, a_t)}")
    print(f"(b) end to end:             {stats(e_m, e_t)}  detected {n_found}/{n_complete} complete leaves")


if __name__ == "__main__":
    main()
