"""Benchmark: seconds per simulated trigger (four rigs, colour + ToF; then with the depth camera).

    .venv/bin/python bench/sim_render.py [--triggers 10] [--plants 6]

Target (issue 3): under 1 s per trigger of four rigs on the 2-core CI machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from rigd.sim.render import render_trigger
from rigd.sim.scene import Scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triggers", type=int, default=10)
    ap.add_argument("--plants", type=int, default=6)
    args = ap.parse_args()
    t0 = time.perf_counter()
    scene = Scene.generate(1, n_plants=args.plants)
    render_trigger(scene, 0)  # builds the triangle soup, texture and noise bank once
    setup = time.perf_counter() - t0
    print(f"scene: {len(scene.leaves)} leaves, {len(scene.soup.tris)} triangles, setup {setup:.2f} s")
    for depthcam in (False, True):
        times, cpu = [], []
        for i in range(1, args.triggers + 1):
            t, c = time.perf_counter(), time.process_time()
            render_trigger(scene, i * 3, depthcam=depthcam)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        what = "4 rigs colour+ToF + depth camera" if depthcam else "4 rigs colour+ToF"
        print(f"{what}: median {statistics.median(times):.3f} s/trigger wall "
              f"(min {min(times):.3f}, max {max(times):.3f}), {statistics.median(cpu):.3f} s CPU (n={len(times)})")
    print(f"load average now: {os.getloadavg()[0]:.1f} (other jobs slow the wall-clock figure)")


if __name__ == "__main__":
    main()
