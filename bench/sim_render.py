"""Benchmark: seconds per simulated trigger (four rigs, colour + ToF; then with the depth camera), per preset.

    .venv/bin/python bench/sim_render.py [--preset clean|greenhouse] [--triggers 10] [--plants 6] [--profile]

Target (issues 3 and 9): under 1 s per trigger of four rigs (colour + ToF) on the 2-core
CI machine, for both presets. Wall time follows the load of other jobs; CPU time
(process time of this single-threaded renderer) does so much less, so both are printed.
Last line: `clean_s=<median wall s/trigger> greenhouse_s=<...> ratio=<greenhouse/clean>`.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from rigd.sim.presets import PRESETS, make_scene
from rigd.sim.render import render_trigger


def bench(preset: str, triggers: int, plants: int, profile: bool) -> float:
    t0 = time.perf_counter()
    scene = make_scene(1, preset, n_plants=plants)
    render_trigger(scene, 0)  # builds the triangle soup, texture, noise bank (and the greenhouse's shadow map) once
    setup = time.perf_counter() - t0
    print(f"{preset}: {len(scene.leaves)} leaves, {len(scene.soup.tris)} triangles, setup {setup:.2f} s")
    medians = {}
    for depthcam in (False, True):
        times, cpu = [], []
        for i in range(1, triggers + 1):
            t, c = time.perf_counter(), time.process_time()
            render_trigger(scene, i * 3, depthcam=depthcam)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        what = "4 rigs colour+ToF" + (" + depth camera" if depthcam else "")
        medians[depthcam] = statistics.median(times)
        print(f"  {what}: median {medians[depthcam]:.3f} s/trigger wall (min {min(times):.3f}, max {max(times):.3f}), "
              f"{statistics.median(cpu):.3f} s CPU (n={len(times)})")
    if profile:
        import cProfile
        import pstats

        pr = cProfile.Profile()
        pr.enable()
        for i in range(1, 4):
            render_trigger(scene, i * 3, depthcam=False)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(12)
    return medians[False]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=PRESETS, default=None, help="only this preset (default: both)")
    ap.add_argument("--triggers", type=int, default=10)
    ap.add_argument("--plants", type=int, default=6)
    ap.add_argument("--profile", action="store_true", help="also print where the time goes (cProfile)")
    args = ap.parse_args()
    res = {p: bench(p, args.triggers, args.plants, args.profile) for p in ([args.preset] if args.preset else PRESETS)}
    print(f"load average now: {os.getloadavg()[0]:.1f} (other jobs slow the wall-clock figure)")
    if len(res) == 2:
        c, g = res["clean"], res["greenhouse"]
        print(f"clean_s={c:.3f} greenhouse_s={g:.3f} ratio={g / c:.2f}")


if __name__ == "__main__":
    main()
