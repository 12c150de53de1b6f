#!/usr/bin/env python3
"""Processing-at-scale benchmark: images per second with 1 and 2 local workers, and the ratio.

    .venv/bin/python bench/process_scale.py [--triggers 15] [--rigs 2] [--no-dask]

One simulated demo row (seed 1) is processed three or four times through the same plan
(``processing.execute``), one trigger per task, each run into a fresh output directory:

1. the embedded default, a process pool with 1 worker;
2. the same pool with 2 workers (the ratio 2/1 is the scaling figure; target >= 1.7 on 2 cores);
3. a ``distributed.LocalCluster`` with 2 single-threaded workers (the alternative the
   embedded default was chosen against; skipped without the rigd[scale] extra or --no-dask).

Every worker runs one numba thread (NUMBA_NUM_THREADS=1), so 2 workers on 2 cores is a
fair doubling, not 2 x all-cores fighting. Wall time includes starting the workers, as a
user sees it. The peak RSS is the largest worker's peak resident memory (getrusage).
Other load on the machine (parallel builds, tests) lowers the ratio: rerun on a quiet one.

Last line: speedup=<x> images_per_s=<y> peak_rss_mb=<z>   (y: 2 workers; z: the largest worker)
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ["NUMBA_NUM_THREADS"] = "1"  # before anything imports numba (the workers inherit it)
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from processing.execute.executors import DaskExecutor, PoolExecutor  # noqa: E402
from processing.execute.run import run_processing  # noqa: E402
from processing.results import comparable, read_results  # noqa: E402
from rigd.demo.run import run_demo  # noqa: E402


def timed(session: Path, out: Path, executor, rigs: list[str], triggers: str) -> dict:
    t0 = time.perf_counter()
    run = run_processing([session], out, rigs=rigs, triggers=triggers, chunk=1, executor=executor)
    wall = time.perf_counter() - t0
    assert not run["failed"], run["failed"]
    images = sum(len(rigs) for _ in range(*map(int, triggers.split(":"))))
    return dict(wall=wall, images=images, ips=images / wall, rss=max(run["peak_rss_mb_per_worker"]),
                workers=len(run["peak_rss_mb_per_worker"]),
                results=comparable(read_results(out / f"{session.stem}.results.h5")))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--triggers", type=int, default=15, help="triggers of the simulated row (all processed)")
    ap.add_argument("--rigs", type=int, default=2, help="rigs processed (of 4)")
    ap.add_argument("--no-dask", action="store_true", help="skip the LocalCluster comparison")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="process_scale_"))
    try:
        print(f"simulating a row of {args.triggers} triggers …", file=sys.stderr)
        s = run_demo(work / "demo", triggers=args.triggers, seed=1, quiet=True, preview=False, depthcam=False)
        session = next((work / "demo" / "sessions").glob("*.h5"))
        _ = s
        rigs = [f"rig{k}" for k in range(args.rigs)]
        trig = f"0:{args.triggers}"
        runs = {}
        for name, ex in (("pool-1", PoolExecutor(1)), ("pool-2", PoolExecutor(2))):
            runs[name] = timed(session, work / name, ex, rigs, trig)
            r = runs[name]
            print(f"{name}: {r['images']} images in {r['wall']:.1f} s = {r['ips']:.3f} images/s, "
                  f"peak RSS {r['rss']:.0f} MB per worker", file=sys.stderr)
        if not args.no_dask:
            try:
                from distributed import LocalCluster
            except ImportError:
                print("LocalCluster: skipped (no rigd[scale] extra)", file=sys.stderr)
            else:
                t0 = time.perf_counter()
                with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as lc:
                    start = time.perf_counter() - t0
                    r = timed(session, work / "dask-2", DaskExecutor(lc.scheduler_address), rigs, trig)
                r["wall"] += start
                r["ips"] = r["images"] / r["wall"]
                runs["dask-2"] = r
                print(f"LocalCluster 2 workers: {r['images']} images in {r['wall']:.1f} s (cluster start "
                      f"{start:.1f} s) = {r['ips']:.3f} images/s, peak RSS {r['rss']:.0f} MB per worker",
                      file=sys.stderr)
        ref = runs["pool-1"]["results"]
        same = all(r["results"] == ref for r in runs.values())
        print(f"results identical across executors (timings excluded): {same}", file=sys.stderr)
        speedup = runs["pool-2"]["ips"] / runs["pool-1"]["ips"]
        print(f"speedup 2 workers / 1 worker: {speedup:.2f} (target >= 1.7)", file=sys.stderr)
        print(f"speedup={speedup:.2f} images_per_s={runs['pool-2']['ips']:.3f} "
              f"peak_rss_mb={max(r['rss'] for r in runs.values()):.0f}")
        return 0 if same else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
