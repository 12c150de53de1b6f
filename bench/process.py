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
from rigd.process.area import leaf_area_cm2
from rigd.process.run import process_image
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


MIDDLEBURY = "/work/shared/benchdata/stereo"


def middlebury(noise_px: float = 1.0, block: int = 8, seed: int = 0) -> None:
    """Bad-pixel rate (|d - GT| > 1 px over GT-known pixels) of our matcher with a synthetic
    'ToF' range (GT averaged over block x block cells, + N(0, noise_px), nearest-upsampled,
    eqs. 13-15 min/max over r = 10, k = 1) against plain cv2.StereoSGBM on the same pairs."""
    import json
    from pathlib import Path

    import cv2

    from rigd.process.stereo import match
    from rigd.process.tof_range import DisparityRange

    root = Path(MIDDLEBURY)
    scenes = json.loads((root / "scenes.json").read_text())
    rng_gen = np.random.default_rng(seed)
    print(f"Middlebury ({root}), synthetic ToF: {block}x{block} cells, noise {noise_px} px")
    for name, sc in scenes.items():
        if name.startswith("_"):
            continue
        L = cv2.cvtColor(cv2.imread(str(root / name / sc["left"])), cv2.COLOR_BGR2RGB)
        R = cv2.cvtColor(cv2.imread(str(root / name / sc["right"])), cv2.COLOR_BGR2RGB)
        gt_raw = cv2.imread(str(root / name / sc["disp_left"]), cv2.IMREAD_UNCHANGED).astype(np.float32)
        known = gt_raw != sc["invalid_value"]
        gt = gt_raw / sc["disp_scale"]
        H, W = gt.shape
        hb, wb = -(-H // block), -(-W // block)
        coarse = np.full((hb, wb), np.nan, np.float32)
        for by in range(hb):
            for bx in range(wb):
                c = gt[by * block:(by + 1) * block, bx * block:(bx + 1) * block]
                k = known[by * block:(by + 1) * block, bx * block:(bx + 1) * block]
                if k.any():
                    coarse[by, bx] = c[k].mean() + rng_gen.normal(0, noise_px)
        up = np.repeat(np.repeat(coarse, block, 0), block, 1)[:H, :W]
        ok = np.isfinite(up)
        ker = np.ones((21, 21), np.uint8)
        lo = cv2.erode(np.where(ok, up, 1e9).astype(np.float32), ker)
        hi = cv2.dilate(np.where(ok, up, -1e9).astype(np.float32), ker)
        have = hi > -1e8
        rng = DisparityRange(z_tof=up, d_min=np.where(have, lo - 1, np.nan).astype(np.float32),
                             d_max=np.where(have, hi + 1, np.nan).astype(np.float32))
        t0 = time.perf_counter()
        ours = match(L, R, rng, sign=1)
        t_ours = time.perf_counter() - t0
        nd = 16 * int(np.ceil((gt.max() + 2) / 16))
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=5, P1=8 * 3 * 25,
                                     P2=32 * 3 * 25, uniquenessRatio=10, speckleWindowSize=100,
                                     speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM)
        t0 = time.perf_counter()
        sg = sgbm.compute(L, R).astype(np.float32) / 16.0
        t_sg = time.perf_counter() - t0
        sg[sg < 0] = np.nan

        def bad(d):
            e = np.abs(d[known] - gt[known])
            return 100 * np.mean(~(e <= 1.0))  # no estimate counts as bad

        print(f"  {name:8s} ours {bad(ours):5.1f} % bad ({t_ours:.2f} s)   StereoSGBM {bad(sg):5.1f} % bad "
              f"({t_sg:.2f} s)   range-only (ToF midpoint) {bad((rng.d_min + rng.d_max) / 2):5.1f} %")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--plants", type=int, default=4)
    ap.add_argument("--triggers", default="2:8")
    ap.add_argument("--rigs", default="0,1,2,3")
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
            disp, z, labels, rows, ds, as_ = process_image(f0.colour, f1.colour, f0.tof_distance, cm, tm,
                                                           tp.baseline_cm)
            t_depth.append(ds)
            t_area.append(as_)
            truth = frames[i].truth.rigs[name]
            for lid, s in truth.leaves.items():
                if not s.complete:
                    continue
                tmask = truth.colour_leaf_id == lid
                # Only leaves the ToF range reaches (outside it there is no depth by design).
                if np.isfinite(disp[tmask]).mean() < 0.95:
                    continue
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
    print(f"{n} images ({a.preset} preset, seed {a.seed}, {a.plants} plants, triggers {lo}..{hi - 1}, rigs {rigs})")
    print(f"depth (ToF range + stereo): median {np.median(t_depth):.2f} s/image (paper 61 s)")
    print(f"leaves + area:              median {np.median(t_area):.2f} s/image (paper 44 s)")
    print(f"(0) truth mask + true depth: {stats(g_m, a_t)}  (the mesh method's own limit)")
    print(f"(a) truth mask + our depth: {stats(a_m, a_t)}")
    print(f"(b) end to end:             {stats(e_m, e_t)}  detected {n_found}/{n_complete} complete leaves")


if __name__ == "__main__":
    main()
