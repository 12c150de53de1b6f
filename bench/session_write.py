"""Session writer throughput against a raw sequential write of the same bytes.

Writes a realistic 4-rig session (per trigger: 4 x 480x1280x3 uint8 colour,
4 x two 64x50 float32 ToF images + 94-value headers) through the real
SessionWriter into the current directory, then the same bytes with plain
``os.write``; both fsync'd at the end. Files are removed afterwards.

    python bench/session_write.py [--triggers 300] [--dir .] [--flush-every 1] [--repeat 3]

Last line: ``ratio=<writer MB/s / raw MB/s>`` (best run of each; target >= 0.8).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def make_frames(n_rigs: int):
    rng = np.random.default_rng(1)
    colour = [rng.integers(0, 256, (480, 1280, 3), dtype=np.uint8) for _ in range(n_rigs)]
    dist = [rng.random((50, 64), dtype=np.float32) for _ in range(n_rigs)]
    amp = [rng.random((50, 64), dtype=np.float32) for _ in range(n_rigs)]
    head = [rng.random(94, dtype=np.float32) for _ in range(n_rigs)]
    return colour, dist, amp, head


def bench_writer(directory: Path, n: int, n_rigs: int, flush_every: int, frames, queue_size: int):
    from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord

    colour, dist, amp, head = frames
    spec = SessionSpec(row_id="BENCH", rigs=[RigSpec(name=f"rig{i}", height_cm=35 * i) for i in range(n_rigs)])
    w = SessionWriter(directory, spec, flush_every=flush_every, min_free_mb=0, queue_size=queue_size)
    w.start()
    dropped = waits = 0
    t0 = time.perf_counter()
    for i in range(n):
        fr = {f"rig{k}": RigFrame(colour=colour[k], tof_distance=dist[k], tof_amplitude=amp[k],
                                  tof_header=head[k], t_ns=time.monotonic_ns(), flash_fired=True)
              for k in range(n_rigs)}
        trig = TriggerRecord(i, time.monotonic_ns(), time.time_ns(), i * 1000, i * 50.0, i * 100)
        # The benchmark measures the writer, not the queue: wait for room instead of dropping.
        while w.stats()["queue_depth"] >= queue_size:
            waits += 1
            w.wait_committed(w.stats()["committed"] + 1, timeout_s=10)
        if not w.submit(trig, fr):
            dropped += 1
    t_sub = time.perf_counter() - t0
    path = w.close()  # drains, fsyncs, renames
    dt = time.perf_counter() - t0
    print(f"writer: all submitted after {t_sub:.2f} s, closed (drained + fsync) after {dt:.2f} s",
          file=sys.stderr)
    tele = w.stats()
    size = path.stat().st_size
    path.unlink()
    return dt, size, tele, dropped, waits


def bench_raw(directory: Path, n: int, frames) -> tuple[float, int]:
    colour, dist, amp, head = frames
    bufs = [memoryview(a).cast("B") for a in (*colour, *dist, *amp, *head)]
    p = directory / "raw_bench.bin"
    t0 = time.perf_counter()
    t_last = t0
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    total = 0
    try:
        for _ in range(n):
            for b in bufs:
                total += os.write(fd, b)
        t_last = time.perf_counter()
        os.fsync(fd)
    finally:
        os.close(fd)
    dt = time.perf_counter() - t0
    print(f"raw: written after {t_last - t0:.2f} s, fsync'd after {dt:.2f} s", file=sys.stderr)
    p.unlink()
    return dt, total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triggers", type=int, default=300)
    ap.add_argument("--rigs", type=int, default=4)
    ap.add_argument("--dir", type=Path, default=Path.cwd(), help="where to write (default: current dir)")
    ap.add_argument("--flush-every", type=int, default=1)
    ap.add_argument("--queue-size", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3, help="interleaved writer/raw runs; ratio of the best")
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="rigd-bench-", dir=a.dir))
    try:
        frames = make_frames(a.rigs)
        payload = sum(x.nbytes for group in frames for x in group) * a.triggers
        need = payload * 1.1 / 1e6
        free = shutil.disk_usage(work).free / 1e6
        if free < need:
            print(f"bench: need ~{need:.0f} MB free in {work}, have {free:.0f}", file=sys.stderr)
            return 2
        print(f"{a.triggers} triggers x {a.rigs} rigs, payload {payload / 1e6:.0f} MB, dir {a.dir}",
              file=sys.stderr)
        # Warm-up (not counted): the first big write after other work pays for page-cache
        # reclaim (seen: 14 ms vs 2 ms per trigger); later runs reuse the pages freed by unlink.
        dt0, _ = bench_raw(work, a.triggers, frames)
        print(f"warm-up raw write: {payload / dt0 / 1e6:.0f} MB/s (not counted)", file=sys.stderr)
        best_w = best_r = 0.0
        pairs = []
        for k in range(a.repeat):  # interleaved runs, best of each: the machine is shared and noisy
            dt_w, size, st, dropped, waits = bench_writer(work, a.triggers, a.rigs, a.flush_every, frames,
                                                          a.queue_size)
            mbs_w = payload / dt_w / 1e6
            best_w = max(best_w, mbs_w)
            print(f"writer: {payload / 1e6:.0f} MB payload ({size / 1e6:.0f} MB file) in {dt_w:.2f} s = "
                  f"{mbs_w:.0f} MB/s (flush_every={a.flush_every}, last write {st['last_write_ms']:.1f} ms, "
                  f"last flush {st['last_flush_ms']:.1f} ms, queue-full waits {waits}, dropped {dropped})")
            dt_r, total = bench_raw(work, a.triggers, frames)
            mbs_r = total / dt_r / 1e6
            best_r = max(best_r, mbs_r)
            pairs.append(mbs_w / mbs_r)
            print(f"raw:    {total / 1e6:.0f} MB in {dt_r:.2f} s = {mbs_r:.0f} MB/s  (pair ratio {pairs[-1]:.2f})")
        if a.repeat > 1:
            print(f"best of {a.repeat}: writer {best_w:.0f} MB/s, raw {best_r:.0f} MB/s; "
                  f"median pair ratio {sorted(pairs)[len(pairs) // 2]:.2f}")
        print(f"ratio={best_w / best_r:.2f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
