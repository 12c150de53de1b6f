"""Stereo benchmark: every matcher with and without the ToF range, on Middlebury and the simulator.

    .venv/bin/python bench/stereo.py [--preset greenhouse,clean] [--seed 1] [--no-expansion] [--repeats 3]
                                     [--params '{"data_term": "census"}']

1. Middlebury (../shared/benchdata/stereo, SOURCE.md there): bad > 1 px over GT-known pixels
   of each method with the synthetic low-resolution ToF range (bench/middlebury.py) and
   without it (the paper's GC: the full range 0..StereoSGBM's numDisparities-1), against
   cv2.StereoSGBM. 'raw' = the matcher's disparity before the occlusion marking; 'marked' =
   the output of processing.stereo.match (left-right check failures NaN, counted bad);
   'filled' = match(..., fill=True) (MatchResult.filled: the marked pixels from the
   background side, the no-partner strip from the ToF range's midpoint), the headline.
   Then the same on held-out pairs the defaults were never chosen on (teddy and cones from
   their right view, Middlebury 2014 Motorcycle from scikit-image).
2. Energy of eq. 9 reached by SGM, SGM + ICM (the default) and alpha-expansion (the paper's
   optimiser, rigd[gc], from winner-take-all) on the Middlebury pairs with the ToF range.
3. Simulated row (rigd.sim; --preset passed to the simulator if it has presets): on the leaf
   pixels of the whole colour image, median |disparity error| and bad > 1 px, the share of
   pixels with a ToF range, and the sum of S (eqs. 16-18) against the truth leaf ids.
4. Seconds per 1280 x 480 pair for every method (median of --repeats; paper: 61 s).
Last line: ``s_per_pair=<default method, with ToF> bad1_mean=<Middlebury mean, default, ToF, filled>``.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from middlebury import bad1, full_range, held_out_pairs, pairs, synthetic_tof_range  # noqa: E402

from calibration.models import ColourModel  # noqa: E402
from processing.depth.energy import energy, terms  # noqa: E402
from processing.depth.pipeline import depth_image  # noqa: E402
from processing.depth.quality import total_score  # noqa: E402
from processing.depth.tof_range import range_for  # noqa: E402
from processing.errors import ProcessingError  # noqa: E402
from processing.params import Params, make_params  # noqa: E402
from processing.stereo import _labels, match_detail, resolve_range  # noqa: E402

METHODS = ("sgm", "guided")
EXTRA: dict = {}  # --params: parameter overrides for every run (e.g. {"data_term": "census"})


def have_expansion() -> bool:
    try:
        import maxflow  # noqa: F401
    except ImportError:
        return False
    return True


def sgbm(L, R, nd):
    m = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
                              uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                              mode=cv2.STEREO_SGBM_MODE_SGBM)
    d = m.compute(L, R).astype(np.float32) / 16.0
    d[d < 0] = np.nan
    return d


def middlebury_table(expansion: bool) -> float:
    mean = bad_table(pairs(), "Middlebury")
    bad_table(held_out_pairs(), "held-out pairs")
    energy_table(expansion)
    return mean


def bad_table(source, title: str) -> float:
    """Print bad > 1 of every method with and without the ToF range; the default's mean (filled, ToF)."""
    print(f"== {title}: bad > 1 px (% of GT-known pixels; no estimate = bad), raw / marked / filled")
    hdr = "  pair      " + "".join(f"{m + ('+ToF' if t else ' GC'):>26s}" for m in METHODS for t in (True, False))
    print(hdr + "   StereoSGBM  ToF midpoint")
    default_tof, default_raw = [], []
    for name, L, R, gt, known in source:
        lo, hi = synthetic_tof_range(gt, known)
        f0, f1 = full_range(gt)
        cells = []
        for m in METHODS:
            for tof in (True, False):
                r = match_detail(L, R, lo if tof else None, hi if tof else None, m,
                                 dict(d_full_min=f0, d_full_max=f1, **EXTRA))
                cells.append(f"{bad1(r.raw, gt, known):9.1f} /{bad1(r.disparity, gt, known):5.1f} /"
                             f"{bad1(r.filled, gt, known):5.1f}  ")
                if m == Params().method and tof:
                    default_tof.append(bad1(r.filled, gt, known))
                    default_raw.append(bad1(r.raw, gt, known))
        print(f"  {name:10s}" + "".join(f"{c:>26s}" for c in cells)
              + f"{bad1(sgbm(L, R, f1 + 1), gt, known):11.1f}  {bad1((lo + hi) / 2, gt, known):9.1f}")
    mean = float(np.mean(default_tof))
    print(f"  mean bad>1 of the default ({Params().method}) with the ToF range, filled: {mean:.2f} %, "
          f"raw: {np.mean(default_raw):.2f} %")
    return mean


def energy_table(expansion: bool) -> None:
    print("== Energy of eq. 9 with the ToF range (lower is better; alpha-expansion from winner-take-all);"
          " bad>1 of the integer labels")
    for name, L, R, gt, known in pairs():
        lo_f, hi_f = synthetic_tof_range(gt, known)
        f0, f1 = full_range(gt)
        p = Params(d_full_min=f0, d_full_max=f1, **EXTRA)
        lo, hi, _, _ = resolve_range(L.shape[:2], lo_f, hi_f, p)
        d0, n = int(lo.min()), int(hi.max() - lo.min() + 1)
        C, w = terms(L, R, lo, hi, d0, n, p)
        row = [f"WTA {energy(C, np.argmin(C, 2), w, p.T_k):11.0f}"]
        for label, extra in (("SGM", dict(icm_iters=0)), ("SGM+ICM", {})):
            r = match_detail(L, R, lo_f, hi_f, "sgm", p.model_copy(update=extra))
            row.append(f"{label} {energy(C, _labels(r.raw, d0, n), w, p.T_k):11.0f} "
                       f"(bad>1 {bad1(np.rint(r.raw), gt, known):4.1f} %)")
        if expansion:
            from processing.depth.expansion import expand

            t0 = time.perf_counter()
            lab, hist = expand(C, w, p.T_k, cycles=2)
            row.append(f"alpha-exp {hist[-1]:11.0f} (bad>1 {bad1(lab + d0, gt, known):4.1f} %, "
                       f"{time.perf_counter() - t0:.0f} s)")
        print(f"  {name:9s} " + "   ".join(row))


def _preset_scene(preset: str | None, seed: int, n_plants: int):
    """A Scene of the installed simulator; ``preset`` passed through where it is supported."""
    from rigd.sim.params import TrolleyParams
    from rigd.sim.scene import Scene

    tp = TrolleyParams()
    if "preset" in inspect.signature(Scene.generate).parameters:
        return Scene.generate(seed, tp, n_plants=n_plants, preset=preset or "greenhouse"), tp, preset or "greenhouse"
    if preset not in (None, "clean"):
        raise SystemExit(f"--preset {preset}: the installed simulator has no presets (it renders the clean row)")
    return Scene.generate(seed, tp, n_plants=n_plants), tp, "clean"


def simulated(preset: str | None, seed: int, repeats: int, expansion: bool,
              full_pair_expansion: bool = False, timing: bool = True) -> float | None:
    from rigd.sim.render import render_trigger

    scene, tp, used = _preset_scene(preset, seed, 4)
    print(f"== Simulated row (preset {used}, seed {seed}): leaf pixels of the whole colour image")
    rows = {}
    pairs_ = []
    for rig, i in ((1, 3), (2, 3), (2, 5), (3, 4)):
        a = render_trigger(scene, i, depthcam=False, rigs=[rig])
        b = render_trigger(scene, i + 1, depthcam=False, rigs=[rig])
        n = tp.rigs[rig].name
        cp = tp.rigs[rig].camera
        pairs_.append((a.rigs[n], b.rigs[n], a.truth.rigs[n], ColourModel(cp.f), cp.tof_model(), cp.f))
    for m in METHODS:
        for tof in (True, False):
            errs, raws, fills, scores, shares, secs = [], [], [], [], [], []
            for f0, f1, t, cm, tm, f in pairs_:
                dep = depth_image(f0.colour, f1.colour, f0.tof_distance, cm, tm, tp.baseline_cm,
                                  Params(method=m, use_tof=tof, **EXTRA))
                leaf = t.colour_leaf_id > 0
                d_true = tp.baseline_cm * f / t.colour_depth[leaf]
                errs.append(np.abs(dep.disparity[leaf] - d_true))
                raws.append(np.abs(dep.match.raw[leaf] - d_true))
                fills.append(np.abs(dep.match.filled[leaf] - d_true))
                scores.append(total_score(dep.disparity, t.colour_leaf_id))
                shares.append(dep.tof_share)
                secs.append(dep.seconds)
            e, er, ef = np.concatenate(errs), np.concatenate(raws), np.concatenate(fills)
            rows[(m, tof)] = sum(scores)
            print(f"  {m + ('+ToF' if tof else ' GC'):11s} median |err| {np.nanmedian(e):5.2f} px   "
                  f"bad>1 {100 * np.mean(~(e <= 1)):5.1f} % (marked count bad; raw {np.median(er):4.2f} px, "
                  f"{100 * np.mean(~(er <= 1)):4.1f} %; filled {np.median(ef):4.2f} px, "
                  f"{100 * np.mean(~(ef <= 1)):4.1f} %)   "
                  f"marked {100 * np.mean(np.isnan(e)):4.1f} %   sum S {sum(scores):6.2f}   "
                  f"ToF range on {100 * np.mean(shares):4.1f} % of pixels")
    tof_coverage(pairs_, tp.baseline_cm)
    for m in METHODS:
        gain = rows[(m, True)] / rows[(m, False)] - 1 if rows[(m, False)] > 0 else float("inf")
        print(f"  {m}: sum S with ToF vs GC: {100 * gain:+.0f} % (paper, Table 3: +24 % .. +112 %)")
    if not timing:
        return None
    print(f"== Seconds per 1280 x 480 pair (median of {repeats}; paper: 61 s)")
    f0, f1, t, cm, tm, f = pairs_[0]
    default_s = None
    for m in METHODS + (("expansion",) if expansion and full_pair_expansion else ()):
        for tof in (True, False):
            if m == "expansion" and not tof:
                continue
            ts = []
            for _ in range(repeats if m != "expansion" else 1):
                t0 = time.perf_counter()
                depth_image(f0.colour, f1.colour, f0.tof_distance, cm, tm, tp.baseline_cm,
                            Params(method=m, use_tof=tof, **EXTRA))
                ts.append(time.perf_counter() - t0)
            s = float(np.median(ts))
            if m == Params().method and tof:
                default_s = s
            print(f"  {m + ('+ToF' if tof else ' GC'):11s} {s:6.2f} s")
    return default_s


def tof_coverage(pairs_, baseline_cm: float) -> None:
    """Share of the leaf pixels with a ToF range whose true disparity lies inside it (the
    integer labels searched), with the default margins for the ToF's error modes (params
    tof_reads_far / tof_reads_near) and with 5 % each way."""
    p = Params(**EXTRA)
    cells = []
    for label, far, near in (("default", p.tof_reads_far, p.tof_reads_near), ("margins", 0.05, 0.05)):
        inside, width = [], []
        for f0, _f1, t, cm, tm, f in pairs_:
            rng = range_for(f0.tof_distance, cm, tm, baseline_cm,
                            p.model_copy(update=dict(tof_reads_far=far, tof_reads_near=near)))
            sel = (t.colour_leaf_id > 0) & rng.valid
            d = baseline_cm * f / t.colour_depth[sel]
            lo, hi = np.ceil(rng.d_min[sel]), np.floor(rng.d_max[sel])
            inside.append((np.rint(d) >= lo) & (np.rint(d) <= hi))
            width.append(hi - lo + 1)
        cells.append(f"{label} (far {far:g}, near {near:g}): {100 * np.mean(np.concatenate(inside)):.1f} %, "
                     f"median {np.median(np.concatenate(width)):.0f} labels")
    print("  ToF range holds the true disparity on the leaf pixels it covers: " + "; ".join(cells))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="greenhouse,clean",
                    help="simulator presets, comma-separated (the seconds per pair: the first one's)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-expansion", action="store_true", help="skip the alpha-expansion reference")
    ap.add_argument("--expansion-full-pair", action="store_true",
                    help="also time alpha-expansion on a 1280 x 480 pair (minutes)")
    ap.add_argument("--params", default="{}", help='JSON parameter overrides, e.g. \'{"data_term": "census"}\'')
    a = ap.parse_args()
    try:
        EXTRA.update(json.loads(a.params))
        make_params(EXTRA)  # an unknown key or bad value stops here, naming it
    except (ValueError, ProcessingError) as e:
        print(f"--params: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    expansion = have_expansion() and not a.no_expansion
    if not expansion:
        print("(alpha-expansion reference skipped: install the rigd[gc] extra, PyMaxflow, GPL)")
    match_detail(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 3), np.uint8), 0, 2)  # JIT warm-up
    bad = middlebury_table(expansion)
    s = None
    for i, preset in enumerate(a.preset.split(",")):
        t = simulated(preset.strip(), a.seed, a.repeats, expansion, a.expansion_full_pair, timing=i == 0)
        s = t if i == 0 else s
    print(f"s_per_pair={s:.2f} bad1_mean={bad:.1f}")


if __name__ == "__main__":
    main()
