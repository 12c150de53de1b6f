"""How hard are the simulator's images? Per preset, means over a row's images (every rig, consecutive triggers).

    .venv/bin/python bench/sim_difficulty.py [--preset greenhouse] [--seed 1] [--plants 8] [--triggers 6:11] [--png DIR]

``--png DIR`` also writes DIR/sim_presets_colour.png and DIR/sim_presets_tof.png: the first
trigger of the row as every rig sees it, clean next to the other preset (docs/simulator.md).

Per image (trigger i of rig r, paired with trigger i + 1 for stereo):
  leaves_in_view     leaves with >= 200 visible pixels (truth leaf-id mask)
  fully_visible      share of those the truth calls complete (whole leaf in frame, >= 97 % unoccluded)
  near_neighbour     share of leaf pixels whose leaf borders another leaf less than 3 cm away in depth
  specular           share of pixels the truth marks as highlights (>= 20 grey levels of specular light)
  brightness_change  mean |grey(i) - grey(i+1)| of the same surface point (truth depth and ids; grey averaged
                     over 5 x 5 pixels inside one leaf), grey levels, and as % of its mean grey
  tof_flying         share of valid ToF pixels on a depth edge (true 3x3 depths span > 10 cm) that are > 5 cm
                     from every true depth of their 3x3 neighbourhood; in brackets those more than 5 cm
                     outside the span of those depths (no mix of foreground and background explains them)
  sgbm_bad1_leaf     cv2.StereoSGBM (images i, i+1; 128 disparities, block 5) on leaf pixels: share with no
                     disparity or |d - s f / Z| > 1 px (columns < 128, where SGBM cannot see, are left out)

The clean preset is always measured too: it is the baseline of the last line's ratio,
`leaves_in_view=<x> fully_visible=<y> sgbm_bad1_leaf=<z> sgbm_ratio=<preset/clean>`.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from rigd.sim.params import TrolleyParams
from rigd.sim.presets import CLEAN, GREENHOUSE, PRESETS, make_scene
from rigd.sim.render import TOF_INVALID_M, render_trigger

MIN_LEAF_PX = 200
NEAR_CM = 3.0
FLYING_CM = 5.0
NUM_DISP, BLOCK = 128, 5


def _grey(img: np.ndarray) -> np.ndarray:
    return img.astype(np.float32).mean(axis=2)


def near_neighbour_share(leaf_id: np.ndarray, depth: np.ndarray) -> float:
    """Share of leaf pixels whose leaf touches (4-neighbours) another leaf within NEAR_CM in depth."""
    close = set()
    for a, b, za, zb in ((leaf_id[:, :-1], leaf_id[:, 1:], depth[:, :-1], depth[:, 1:]),
                         (leaf_id[:-1], leaf_id[1:], depth[:-1], depth[1:])):
        m = (a > 0) & (b > 0) & (a != b) & (np.abs(za - zb) < NEAR_CM)
        close.update(np.unique(a[m]).tolist())
        close.update(np.unique(b[m]).tolist())
    leaf = leaf_id > 0
    if not leaf.any():
        return 0.0
    return float(np.isin(leaf_id[leaf], list(close)).mean()) if close else 0.0


def _inner(leaf_id: np.ndarray) -> np.ndarray:
    """Leaf pixels whose 5 x 5 neighbourhood is all the same leaf."""
    import cv2

    k = np.ones((5, 5), np.uint8)
    ids = leaf_id.astype(np.float32)
    return (leaf_id > 0) & (cv2.erode(ids, k) == ids) & (cv2.dilate(ids, k) == ids)


def brightness_change(t0, t1, g0: np.ndarray, g1: np.ndarray, shift_px: np.ndarray) -> tuple[float, float]:
    """Mean |grey change| (levels, % of mean grey) of leaf points visible in both images.

    Grey is averaged over 5 x 5 pixels of one leaf, so sensor noise counts little: the
    figure is about the light on the point changing (sun, highlights, shadows).
    """
    import cv2

    g0, g1 = cv2.blur(g0, (5, 5)), cv2.blur(g1, (5, 5))
    inner1 = _inner(t1.colour_leaf_id)
    ys, xs = np.nonzero(_inner(t0.colour_leaf_id))
    x1 = np.rint(xs - shift_px[ys, xs]).astype(int)
    ok = (x1 >= 0) & (x1 < g1.shape[1])
    ys, xs, x1 = ys[ok], xs[ok], x1[ok]
    same = inner1[ys, x1] & (t1.colour_leaf_id[ys, x1] == t0.colour_leaf_id[ys, xs]) & (
        np.abs(t1.colour_depth[ys, x1] - t0.colour_depth[ys, xs]) < 0.5)
    if not same.any():
        return float("nan"), float("nan")
    a, b = g0[ys[same], xs[same]], g1[ys[same], x1[same]]
    d = np.abs(a - b)
    return float(d.mean()), float(100 * d.mean() / max(float(a.mean()), 1e-6))


def flying_share(dist_m: np.ndarray, truth_depth: np.ndarray, model) -> tuple[float, float]:
    """Shares of valid pixels at a depth edge (3x3 truth spans > 2 x FLYING_CM) whose value is > FLYING_CM
    from all of it, and of those outside the span by > FLYING_CM (beyond what mixing fg and bg gives)."""
    valid = dist_m[:48] > TOF_INVALID_M + 0.5
    z = model.z_from_tof(dist_m[:48])
    td = truth_depth[:48]
    pad = np.pad(td, 1, mode="edge")
    best = np.full(td.shape, np.inf)
    lo, hi = np.full(td.shape, np.inf), np.full(td.shape, -np.inf)
    for dy in range(3):
        for dx in range(3):
            n = pad[dy:dy + td.shape[0], dx:dx + td.shape[1]]
            best = np.minimum(best, np.abs(z - n))
            lo, hi = np.minimum(lo, n), np.maximum(hi, n)
    flying = (best > FLYING_CM) & (hi - lo > 2 * FLYING_CM)
    beyond = flying & ((z < lo - FLYING_CM) | (z > hi + FLYING_CM))
    if not valid.any():
        return 0.0, 0.0
    return float(flying[valid].mean()), float(beyond[valid].mean())


def sgbm_bad1(left: np.ndarray, right: np.ndarray, leaf: np.ndarray, gt: np.ndarray) -> tuple[int, int]:
    import cv2

    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=NUM_DISP, blockSize=BLOCK, P1=8 * 3 * BLOCK**2,
                                 P2=32 * 3 * BLOCK**2, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM)
    d = sgbm.compute(left, right).astype(np.float32) / 16.0
    m = leaf.copy()
    m[:, :NUM_DISP] = False
    e = np.abs(d[m] - gt[m])
    bad = (d[m] < 0) | ~(e <= 1.0)
    return int(bad.sum()), int(m.sum())


def measure(preset: str, seed: int, plants: int, lo: int, hi: int) -> dict[str, float]:
    tp = TrolleyParams()
    scene = make_scene(seed, preset, tp, n_plants=plants)
    names = [r.name for r in tp.rigs]
    frames = {i: render_trigger(scene, i, depthcam=False) for i in range(lo, hi + 1)}
    rows: dict[str, list[float]] = {k: [] for k in ("leaves", "full", "near", "spec", "dI", "dIrel", "fly", "beyond")}
    bad = total = 0
    for i in range(lo, hi):
        for ri, name in enumerate(names):
            cp = tp.rigs[ri].camera
            f0, f1 = frames[i].rigs[name], frames[i + 1].rigs[name]
            t0, t1 = frames[i].truth.rigs[name], frames[i + 1].truth.rigs[name]
            seen = [s for s in t0.leaves.values() if s.visible_px >= MIN_LEAF_PX]
            rows["leaves"].append(len(seen))
            if seen:
                rows["full"].append(float(np.mean([s.complete for s in seen])))
            rows["near"].append(near_neighbour_share(t0.colour_leaf_id, t0.colour_depth))
            rows["spec"].append(float(t0.colour_specular.mean()) if t0.colour_specular is not None else 0.0)
            shift = tp.baseline_cm * cp.f / t0.colour_depth
            dI, dIrel = brightness_change(t0, t1, _grey(f0.colour), _grey(f1.colour), shift)
            if np.isfinite(dI):
                rows["dI"].append(dI)
                rows["dIrel"].append(dIrel)
            fly, beyond = flying_share(f0.tof_distance, t0.tof_depth, cp.tof_model())
            rows["fly"].append(fly)
            rows["beyond"].append(beyond)
            b, n = sgbm_bad1(f0.colour, f1.colour, t0.colour_leaf_id > 0, shift)
            bad += b
            total += n
    out = {k: float(np.mean(v)) if v else float("nan") for k, v in rows.items()}
    out["sgbm"] = bad / max(total, 1)
    out["images"] = len(rows["leaves"])
    return out


def figures(frames: dict[str, object], out) -> list:
    """Side-by-side PNGs of one trigger: per rig (highest on top) clean | other preset, colour and ToF."""
    from pathlib import Path

    import cv2

    from rigd.sim.output import tof_false_colour

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(next(iter(frames.values())).rigs)
    written = []
    for what in ("colour", "tof"):
        rows = []
        for name in reversed(names):
            tiles = []
            for preset, r in frames.items():
                im = r.rigs[name]
                if what == "colour":
                    tile = cv2.resize(np.ascontiguousarray(im.colour[:, :, ::-1]), (576, 216), interpolation=cv2.INTER_AREA)
                else:
                    tile = tof_false_colour(im.tof_distance[:48], im.tof_amplitude[:48], scale=4)
                cv2.putText(tile, f"{preset} {name} t{r.index}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                            (255, 255, 255), 2)
                tiles.append(tile)
            rows.append(np.hstack(tiles))
        path = out / f"sim_presets_{what}.png"
        cv2.imwrite(str(path), np.vstack(rows), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        written.append(path)
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=PRESETS, default=GREENHOUSE)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--plants", type=int, default=8)
    ap.add_argument("--triggers", default="6:11", help="first:last trigger; pairs (i, i+1) for i < last")
    ap.add_argument("--png", default=None, help="also write side-by-side PNGs of the first trigger here")
    a = ap.parse_args()
    lo, hi = map(int, a.triggers.split(":"))
    presets = [CLEAN] if a.preset == CLEAN else [CLEAN, a.preset]
    res = {}
    for p in presets:
        print(f"rendering and measuring {p} ...", file=sys.stderr)
        res[p] = m = measure(p, a.seed, a.plants, lo, hi)
        print(f"{p:10s} ({m['images']} images, seed {a.seed}, {a.plants} plants, triggers {lo}..{hi - 1}):\n"
              f"  leaves in view        {m['leaves']:.1f}\n"
              f"  fully visible         {100 * m['full']:.1f} %\n"
              f"  near neighbour (<3cm) {100 * m['near']:.1f} % of leaf pixels\n"
              f"  specular pixels       {100 * m['spec']:.2f} %\n"
              f"  brightness change     {m['dI']:.1f} grey levels ({m['dIrel']:.1f} % of the mean)\n"
              f"  ToF flying pixels     {100 * m['fly']:.2f} % of valid pixels "
              f"({100 * m['beyond']:.2f} % beyond the edge's depth span)\n"
              f"  StereoSGBM bad>1px    {100 * m['sgbm']:.1f} % of leaf pixels")
    if a.png:
        tp = TrolleyParams()
        shots = {p: render_trigger(make_scene(a.seed, p, tp, n_plants=a.plants), lo, depthcam=False) for p in presets}
        for path in figures(shots, a.png):
            print(f"wrote {path}", file=sys.stderr)
    m = res[a.preset]
    ratio = m["sgbm"] / max(res[CLEAN]["sgbm"], 1e-9)
    print(f"leaves_in_view={m['leaves']:.1f} fully_visible={m['full']:.3f} sgbm_bad1_leaf={m['sgbm']:.3f} "
          f"sgbm_ratio={ratio:.2f}")


if __name__ == "__main__":
    main()
