#!/usr/bin/env python3
"""Acquisition benchmark on the built-in fake trolley (real daemon, real drivers, real writer).

Phase 1, "as fast as it will go": the fastest time-mode rate at which a run is *clean*
(the writer dropped nothing and every frame of every rig and the depth camera arrived).
Short probe runs climb from 8 Hz in steps of 1.25x until a run is not clean, one more
probe splits the last step, then a full-length run at the best clean rate confirms it
(stepping down 10 % if it is not clean). The rate reported is the confirmed run's
triggers / span of their monotonic times.

Phase 2: time mode at 10 Hz; trigger lateness against the absolute monotonic grid,
p50 / p99 / max in ms, from the session's /triggers table.

Last line: rate_hz=<x> drops=<n> p99_ms=<y>

--with-follow: phase 2 only, with `rigd process --follow` (rig0) processing the session on
the same machine while it is written (idle CPU priority, processing/execute/follow.py).
rate_hz is then the achieved rate of that 10 Hz run, and follow_lag_triggers how many
committed triggers the follow process had not yet processed when the scan closed (it then
finishes the rest on its own; the bench stops it there). Last line:
rate_hz=<x> drops=<n> p99_ms=<y> follow_lag_triggers=<z>

Usage: bench/acquisition.py [--seconds 30] [--hz 10] [--out DIR] [--preset clean|greenhouse] [--with-follow]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rigd.daemon.client import Client  # noqa: E402
from rigd.demo.bank import FrameBank  # noqa: E402
from rigd.sim.presets import CLEAN, PRESETS  # noqa: E402
from rigd.demo.trolley import FakeTrolley  # noqa: E402
from rigd.session import open_session  # noqa: E402


def start_follow(workdir: Path, timeout_s: float = 30.0) -> tuple[subprocess.Popen, Path]:
    """`rigd process --follow` on the session the daemon just created (its .partial file)."""
    deadline = time.monotonic() + timeout_s
    while not (live := sorted((workdir / "sessions").glob("*.h5.partial"))):
        if time.monotonic() > deadline:
            raise RuntimeError("the daemon created no session file")
        time.sleep(0.05)
    out = workdir / "follow"
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    p = subprocess.Popen([sys.executable, "-m", "rigd", "process", "--follow", str(live[0]), "-o", str(out),
                          "--rig", "rig0"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return p, out / "parts"


def run(bank: FrameBank, workdir: Path, interval_s: float, seconds: float, queue_size: int = 256,
        compression: str | None = None, follow: bool = False) -> dict:
    workdir.mkdir(parents=True, exist_ok=True)
    storage = {} if compression is None else {"storage": {"compression": compression}}
    fproc = None
    trolley = FakeTrolley(bank, workdir, depthcam=True, queue_size=queue_size,
                          trigger={"mode": "time", "interval_s": interval_s}, overrides=storage).start()
    daemon = trolley.daemon(qr=True)
    try:
        daemon.start()
        c = Client(trolley.cfg.control.socket, timeout_s=60)
        c.call("scan.start", row="BENCH", operator="bench")
        if follow:
            fproc, parts = start_follow(workdir)
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            time.sleep(0.25)  # the benchmark's own clock, not synchronisation
            st = c.call("status")
            if st["state"] not in ("scanning", "starting"):
                break
        st = c.call("status")
        res = c.call("scan.stop")
        wall = time.monotonic() - t0
        processed = len(list(parts.rglob("*.h5"))) if fproc else 0
    finally:
        daemon.stop()
        trolley.stop()
        if fproc is not None:
            alive = fproc.poll() is None
            fproc.send_signal(signal.SIGINT)
            try:
                fproc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                fproc.kill()
                fproc.wait()
            if not alive:
                print(f"warning: the follow process had exited (code {fproc.returncode})", file=sys.stderr)
    session = Path(res.get("session") or sorted((workdir / "sessions").glob("*.h5"))[-1])
    with open_session(session) as r:
        n = r.n_triggers
        trig = r.triggers
        t = trig["t_monotonic_ns"].astype(np.int64)
        late = trig["late_ms"].astype(float) if "late_ms" in trig.dtype.names else np.zeros(n)
        missing = {name: int(np.count_nonzero(r.rig(name).status != 0)) for name in r.rigs}
    span = (t[-1] - t[0]) / 1e9 if n > 1 else wall
    return {"triggers": n, "rate_hz": (n - 1) / span if n > 1 else 0.0, "drops": int(st.get("dropped") or 0),
            "late_ms": late, "missing": missing, "session": session, "wall_s": wall,
            "follow_lag": n - processed if fproc else None, "follow_done": processed}


def main() -> int:
    import logging

    logging.getLogger("rigd").setLevel(logging.ERROR)  # per-frame events go to the session, not the screen
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=None, help="work directory (default: temporary, removed)")
    ap.add_argument("--preset", choices=PRESETS, default=CLEAN, help="simulated scene the fakes serve")
    ap.add_argument("--compression", default=None,
                    help="storage.compression of the sessions (default: the config's default; 'none' = uncompressed)")
    ap.add_argument("--with-follow", action="store_true", help="phase 2 only, with `rigd process --follow` "
                    "running beside the daemon")
    args = ap.parse_args()
    work = args.out or Path(tempfile.mkdtemp(prefix="rigd-bench-acq-"))
    try:
        print("rendering 8 simulated triggers for the fakes to serve …", file=sys.stderr)
        bank = FrameBank(1, 8, depthcam=True, preset=args.preset)
        from rigd.config import StorageConfig

        print(f"storage.compression = {args.compression or StorageConfig().compression}", file=sys.stderr)
        runs = 0
        if args.with_follow:
            # As the systemd unit does (Nice=-10): needs root or CAP_SYS_NICE here, else stays 0.
            try:
                os.nice(-10)
            except OSError:
                pass
            print(f"daemon process nice {os.nice(0)}; baseline run without --follow, then with it",
                  file=sys.stderr)
            out = {}
            for follow in (False, True):
                t = run(bank, work / f"follow{int(follow)}", 1.0 / args.hz, args.seconds, compression=args.compression,
                        follow=follow)
                lat = t["late_ms"]
                t["p99"] = float(np.percentile(lat, 99))
                out[follow] = t
                print(f"time mode {args.hz:g} Hz {'with' if follow else 'without'} --follow: {t['triggers']} "
                      f"triggers at {t['rate_hz']:.3f} Hz, drops {t['drops']}, lateness p50 "
                      f"{np.percentile(lat, 50):.2f} ms p99 {t['p99']:.2f} ms max {lat.max():.2f} ms, frames not "
                      f"ok {t['missing']}" + (f"; follow processed {t['follow_done']} triggers of rig0 during the "
                                              "scan" if follow else ""), file=sys.stderr)
            t = out[True]
            print(f"p99 lateness with / without --follow: {t['p99']:.2f} / {out[False]['p99']:.2f} ms", file=sys.stderr)
            print(f"rate_hz={t['rate_hz']:.2f} drops={t['drops']} p99_ms={t['p99']:.2f} "
                  f"follow_lag_triggers={t['follow_lag']}")
            return 0

        def attempt(hz: float, seconds: float) -> tuple[bool, dict]:
            nonlocal runs
            runs += 1
            r = run(bank, work / f"fast{runs}", 1.0 / hz, seconds, compression=args.compression)
            shutil.rmtree(work / f"fast{runs}", ignore_errors=True)
            clean = r["drops"] == 0 and not any(r["missing"].values())
            print(f"{'probe' if seconds < args.seconds else 'run'} at {hz:5.1f} Hz for {seconds:g} s: "
                  f"{r['rate_hz']:.2f} Hz achieved over {r['triggers']} triggers, drops {r['drops']}, "
                  f"frames not ok {r['missing']} -> {'clean' if clean else 'NOT clean'}")
            return clean, r

        probe_s = min(5.0, args.seconds)
        good, bad = None, None
        hz = 8.0
        while hz < 400:
            clean, _ = attempt(hz, probe_s)
            if not clean:
                bad = hz
                break
            good, hz = hz, hz * 1.25
        if good is None:
            good = 1.0
        if bad is not None:
            mid = (good * bad) ** 0.5
            if attempt(mid, probe_s)[0]:
                good = mid
        for _ in range(4):
            clean, fast = attempt(good, args.seconds)
            if clean:
                break
            good *= 0.9
        t = run(bank, work / "timed", 1.0 / args.hz, args.seconds, compression=args.compression)
        lat = t["late_ms"]
        p50, p99, mx = (float(np.percentile(lat, 50)), float(np.percentile(lat, 99)), float(lat.max())) \
            if lat.size else (float("nan"),) * 3
        print(f"time mode {args.hz:g} Hz: {t['triggers']} triggers at {t['rate_hz']:.3f} Hz, drops {t['drops']}, "
              f"lateness p50 {p50:.2f} ms  p99 {p99:.2f} ms  max {mx:.2f} ms, frames not ok {t['missing']}")
        print(f"rate_hz={fast['rate_hz']:.2f} drops={fast['drops']} p99_ms={p99:.2f}")
        if not clean:
            print("warning: no full-length run was clean; the rate above had losses", file=sys.stderr)
    finally:
        if args.out is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
