"""Trigger timing of the daemon against the fake trolley: lateness, interval jitter, rig skew.

    .venv/bin/python bench/daemon_timing.py [--triggers 100] [--interval 0.1] [--no-qr] [--switch 0.005]

By default the controller fake and the four O3D201 fakes run in a child process (as real
devices would be outside the daemon); ``--fakes-in-process`` puts them in the daemon's process
too (the test-suite set-up, pessimistic). The colour fakes are always in-process (they stand
behind the cv2.VideoCapture interface). Prints one line per setting: trigger lateness
p50/p99/max, host trigger-interval std, inter-rig frame skew p50/p99.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import multiprocessing as mp  # noqa: E402

from daemon_trolley import build, config_dict, wait_until  # noqa: E402
from drivers.colour.fake import FakeCaptureFactory  # noqa: E402
from rigd.config import parse_config  # noqa: E402
from rigd.demo.trolley import FakeTrolley  # noqa: E402


def _serve_fakes(conn) -> None:
    """Child process: the controller + four O3D201 fakes, until the parent says stop."""
    from drivers.o3d201.fake import FakeO3D201
    from drivers.trigger.fake import FakeController

    ctl = FakeController(speed_mm_s=500.0, ticks_per_mm=4.0)
    port = ctl.start()
    tofs = [FakeO3D201(rig=i).start() for i in range(4)]
    conn.send((port, [(f.xmlrpc_port, f.data_port) for f in tofs]))
    conn.recv()
    for f in tofs:
        f.stop()
    ctl.stop()


class _Ports:
    def __init__(self, x, d):
        self.xmlrpc_port, self.data_port = x, d


def _external_trolley(tmp: Path, interval: float, clock: str = "host"):
    parent, child = mp.Pipe()
    proc = mp.get_context("fork").Process(target=_serve_fakes, args=(child,), daemon=True)
    proc.start()
    port, ports = parent.recv()
    cfg = parse_config(config_dict(tmp, port, [_Ports(*p) for p in ports], interval_s=interval,
                                   frame_deadline_s=1.0, time_clock=clock))
    # The controller and ToF fakes live in the child; only the colour cameras are in this process.
    tr = FakeTrolley(None, tmp, depthcam=False, cfg=cfg, colours=[FakeCaptureFactory(rig=i) for i in range(4)])

    def stop():
        parent.send("stop")
        proc.join(10)

    return tr, stop


def run(n: int, interval: float, qr: bool, switch: float, in_process: bool, qr_thread: bool = False,
        clock: str = "host") -> dict:
    sys.setswitchinterval(switch)
    with tempfile.TemporaryDirectory() as tmp:
        if in_process:
            tr = build(Path(tmp), interval_s=interval, frame_deadline_s=1.0, time_clock=clock)
            stop_fakes = tr.stop
        else:
            tr, stop_fakes = _external_trolley(Path(tmp), interval, clock)
        d = tr.daemon(socket_path=False, qr=qr, qr_in_process=qr_thread)
        d.start()
        try:
            d.scan_start(row="BENCH")
            wait_until(lambda: d.status().get("triggers", 0) >= n, n * interval * 3 + 30, f"{n} triggers")
            j = d.jitter()
            st = d.status()
            d.scan_stop()
        finally:
            d.stop()
            stop_fakes()
    missing = sum(v["frames"]["missing"] for k, v in st["devices"].items() if k.endswith(".colour"))
    # With the controller's timer the host only sees when TRIG lines arrive: report the controller's spacing.
    interval_key = "controller_interval_ms" if clock == "controller" else "trigger_interval_ms"
    return {"lateness": j["lateness_ms"], "interval": j[interval_key], "skew": j["skew_us"],
            "dropped": st.get("dropped"), "qr": st.get("qr"), "colour_missing": missing}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triggers", type=int, default=100)
    ap.add_argument("--interval", type=float, default=0.1)
    ap.add_argument("--no-qr", action="store_true", help="only the run without the QR worker")
    ap.add_argument("--switch", type=float, nargs="*", default=[0.005, 0.0005],
                    help="GIL switch intervals to compare (s); rigd daemon uses 0.0005")
    ap.add_argument("--fakes-in-process", action="store_true")
    ap.add_argument("--clock", choices=["host", "controller"], default="host",
                    help="trigger.clock: the daemon's grid, or the controller's own timer")
    ap.add_argument("--qr-thread", action="store_true",
                    help="decode QR in a thread of the daemon (the design rigd does not use) for comparison")
    a = ap.parse_args()
    print(f"{'qr':>3} {'switch_ms':>9} {'late_p50':>9} {'late_p99':>9} {'late_max':>9} "
          f"{'intv_std':>9} {'skew_p50_ms':>11} {'skew_p99_ms':>11}  (ms; {a.triggers} triggers at {a.interval} s, "
          f"fakes {'in' if a.fakes_in_process else 'out of'} process, clock {a.clock})")
    for qr in ([False] if a.no_qr else [False, True]):
        for sw in a.switch:
            t0 = time.monotonic()
            r = run(a.triggers, a.interval, qr, sw, a.fakes_in_process, a.qr_thread, a.clock)
            la, iv, sk = r["lateness"], r["interval"], r["skew"]
            print(f"{('thr' if a.qr_thread else 'on') if qr else 'off':>3} {sw * 1e3:>9.1f} {la['p50']:>9.2f} {la['p99']:>9.2f} {la['max']:>9.2f} "
                  f"{iv['std']:>9.2f} {sk['p50'] / 1e3:>11.2f} {sk['p99'] / 1e3:>11.2f}  "
                  f"[{time.monotonic() - t0:.0f} s, dropped {r['dropped']}, colour missing {r['colour_missing']}, "
                  f"qr {r['qr']}]", flush=True)


if __name__ == "__main__":
    main()
