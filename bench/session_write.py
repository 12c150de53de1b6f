"""Session writer per codec (storage.compression) against a raw write of the same bytes.

Frames: the simulator's (``rigd.demo.bank.FrameBank``: per trigger 4 x 480x1280x3 uint8 colour
and 4 x two 64x50 float32 ToF images + 94-value headers; ``--depthcam`` adds the RGB-D camera's),
a few rendered triggers cycled. For each codec the real SessionWriter writes ``--triggers``
triggers into ``--dir``, then plain ``os.write`` writes the same *uncompressed* bytes the session
holds (both fsync'd at the end), interleaved ``--repeat`` times; files are removed afterwards.
The write rate is useful bytes per second (the frames' uncompressed bytes / time), so the ratio
against raw compares what gets stored per second, whatever the codec does to the file size.

    python bench/session_write.py [--triggers 200] [--dir .] [--repeat 3] [--codecs none,blosc-lz4]
                                  [--seed 1] [--preset clean|greenhouse] [--depthcam]

Per codec: MB per trigger on disk, compression ratio (frames' bytes / file bytes), writer MB/s,
raw MB/s, ratio (best writer / best raw; target >= 0.8), the load average after them (on a
shared machine load slows the compressing writer, which needs CPU, more than the raw write,
which mostly waits for the disk). Last line, for the default codec (``rigd.session.codecs.DEFAULT``):
``ratio=<x> mb_per_trigger=<y>`` (target <= 5 MB for 4 rigs).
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def make_frames(n_rigs: int, n_distinct: int, depthcam: bool, seed: int = 1, preset: str = "clean"):
    """Per distinct trigger: (colours, distances, amplitudes, headers, depth or None)."""
    from rigd.demo.bank import FrameBank

    bank = FrameBank(seed, n_distinct, depthcam=depthcam, preset=preset)
    head = np.zeros(94, np.float32)
    head[:8] = (1, 0, 0, 0, 500, 2000, 0, 0)
    out = []
    for fr in bank.frames:
        colour = fr.colour[:n_rigs]
        dist = [d for d, _ in fr.tof[:n_rigs]]
        amp = [a for _, a in fr.tof[:n_rigs]]
        depth = None
        if depthcam and fr.depth is not None:
            rgb, levels = fr.depth
            depth = (rgb, (600.0 + levels.astype(np.float32) * 0.78125).astype(np.float32), levels)
        out.append((colour, dist, amp, [head] * len(colour), depth))
    return out


def trigger_bytes(frames) -> int:
    colour, dist, amp, head, depth = frames[0]
    return sum(a.nbytes for a in (*colour, *dist, *amp, *head, *(depth or ())))


def bench_writer(directory: Path, n: int, frames, codec: str, queue_size: int, encode_threads: int | None = None):
    from rigd.session import DepthRecord, RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord

    n_rigs = len(frames[0][0])
    depthcam = frames[0][4] is not None
    spec = SessionSpec(row_id="BENCH", compression=codec, depthcam=depthcam,
                       rigs=[RigSpec(name=f"rig{i}", height_cm=35 * i) for i in range(n_rigs)])
    w = SessionWriter(directory, spec, flush_every=1, min_free_mb=0, queue_size=queue_size,
                      encode_threads=encode_threads)
    w.start()
    waits = 0
    t0 = time.perf_counter()
    for i in range(n):
        colour, dist, amp, head, depth = frames[i % len(frames)]
        fr = {f"rig{k}": RigFrame(colour=colour[k], tof_distance=dist[k], tof_amplitude=amp[k],
                                  tof_header=head[k], t_ns=time.monotonic_ns(), flash_fired=True)
              for k in range(n_rigs)}
        dr = DepthRecord(rgb=depth[0], depth_mm=depth[1], levels=depth[2], frame_id=i) if depth else None
        trig = TriggerRecord(i, time.monotonic_ns(), time.time_ns(), i * 1000, i * 50.0, i * 100)
        # The benchmark measures the writer, not the queue: wait for room instead of dropping.
        while w.stats()["queue_depth"] >= queue_size:
            waits += 1
            w.wait_committed(w.stats()["committed"] + 1, timeout_s=10)
        if not w.submit(trig, fr, depth=dr):
            raise SystemExit("bench: the writer refused a trigger")
    path = w.close()  # drains, fsyncs, renames
    dt = time.perf_counter() - t0
    size = path.stat().st_size
    path.unlink()
    return dt, size, waits


def bench_raw(directory: Path, n: int, frames) -> tuple[float, int]:
    """The same uncompressed bytes as the session's frames, written with os.write, then fsync."""
    bufs = [[memoryview(np.ascontiguousarray(a)).cast("B") for a in (*c, *d, *am, *h, *(dep or ()))]
            for c, d, am, h, dep in frames]
    p = directory / "raw_bench.bin"
    t0 = time.perf_counter()
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    total = 0
    try:
        for i in range(n):
            for b in bufs[i % len(bufs)]:
                total += os.write(fd, b)
        os.fsync(fd)
    finally:
        os.close(fd)
    dt = time.perf_counter() - t0
    p.unlink()
    return dt, total


def main(argv=None) -> int:
    from rigd.session.codecs import CODECS, DEFAULT, NAMES
    from rigd.session.encode import default_threads
    from rigd.sim.presets import PRESETS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triggers", type=int, default=200)
    ap.add_argument("--rigs", type=int, default=4)
    ap.add_argument("--distinct", type=int, default=4, help="simulated triggers rendered (then cycled)")
    ap.add_argument("--depthcam", action="store_true", help="add the RGB-D depth camera's frames")
    ap.add_argument("--seed", type=int, default=1, help="the simulated scene's seed")
    ap.add_argument("--preset", default="clean", choices=PRESETS, help="simulator preset")
    ap.add_argument("--dir", type=Path, default=Path.cwd(), help="where to write (default: current dir)")
    ap.add_argument("--queue-size", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3, help="interleaved writer/raw runs per codec; best of each")
    ap.add_argument("--codecs", default=",".join(NAMES), help=f"comma-separated, of {', '.join(NAMES)}")
    ap.add_argument("--encode-threads", type=int, default=None,
                    help="the writer's encoder threads (default: its own, rigd.session.encode.default_threads)")
    a = ap.parse_args(argv)
    codecs = [c.strip() for c in a.codecs.split(",") if c.strip()]
    codecs += [DEFAULT] if DEFAULT not in codecs else []  # the last line is the default's
    bad = [c for c in codecs if c not in CODECS]
    if bad:
        print(f"bench: --codecs: unknown {', '.join(bad)} (have {', '.join(NAMES)})", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="rigd-bench-", dir=a.dir))
    try:
        print(f"rendering {a.distinct} simulated triggers …", file=sys.stderr)
        frames = make_frames(a.rigs, a.distinct, a.depthcam, a.seed, a.preset)
        per = trigger_bytes(frames)
        payload = per * a.triggers
        need = payload * 1.1 / 1e6
        free = shutil.disk_usage(work).free / 1e6
        if free < need:
            print(f"bench: need ~{need:.0f} MB free in {work}, have {free:.0f}", file=sys.stderr)
            return 2
        print(f"{a.triggers} triggers x {a.rigs} rigs{' + depth camera' if a.depthcam else ''} "
              f"(scene seed {a.seed}, preset {a.preset}), "
              f"{per / 1e6:.2f} MB of frames per trigger, payload {payload / 1e6:.0f} MB, dir {a.dir}; "
              f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", file=sys.stderr)
        print("write rates are useful bytes/s: the frames' uncompressed bytes over the time taken; the raw "
              "baseline writes those same uncompressed bytes with os.write + fsync", file=sys.stderr)
        print(f"writer: {a.encode_threads if a.encode_threads is not None else default_threads()} encoder "
              f"threads (rigd/session/encode.py)", file=sys.stderr)
        # Warm-up (not counted): the first big write after other work pays for page-cache reclaim.
        dt0, _ = bench_raw(work, a.triggers, frames)
        print(f"warm-up raw write: {payload / dt0 / 1e6:.0f} MB/s (not counted)", file=sys.stderr)
        print(f"{'codec':<11} {'MB/trigger':>10} {'comp.ratio':>10} {'writer MB/s':>11} {'raw MB/s':>9} "
              f"{'ratio':>6} {'load':>5}  queue-full waits")
        results = {}
        for name in codecs:
            best_w = best_r = 0.0
            size = waits = 0
            for _ in range(a.repeat):  # interleaved runs, best of each: the machine is shared and noisy
                dt_w, size, waits = bench_writer(work, a.triggers, frames, name, a.queue_size, a.encode_threads)
                best_w = max(best_w, payload / dt_w / 1e6)
                dt_r, total = bench_raw(work, a.triggers, frames)
                best_r = max(best_r, total / dt_r / 1e6)
            mb = size / a.triggers / 1e6
            results[name] = (best_w / best_r, mb)
            print(f"{name:<11} {mb:>10.2f} {payload / size:>10.2f} {best_w:>11.0f} {best_r:>9.0f} "
                  f"{best_w / best_r:>6.2f} {os.getloadavg()[0]:>5.1f}  {waits}", flush=True)
        print(f"default storage.compression = {DEFAULT}", file=sys.stderr)
        ratio, mb = results[DEFAULT]
        print(f"ratio={ratio:.2f} mb_per_trigger={mb:.2f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
