"""Record the lines exchanged with a trigger controller to a JSONL fixture.

The format and its reader are in :mod:`drivers.trigger.fixture`; ``FakeController(fixture=…)``
replays one through :mod:`drivers.trigger.replay`.

Record a fixture: ``python -m drivers.trigger.record --help``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from drivers.trigger import protocol as P
from drivers.trigger.fixture import FORMAT, VERSION, Rec, Recorder, load  # noqa: F401 - re-exported
from drivers.trigger.replay import Replay  # noqa: F401 - re-exported

# --- recording a fixture --------------------------------------------------------------------------

def record_session(port: str, out: Path, *, mode: str, interval: int, duration_s: float, fire: bool = True,
                   source: str = "", note: str = "", baud: int = P.BAUD) -> int:
    """Drive one short scan against ``port`` while recording; returns the number of TRIG events seen."""
    from drivers.trigger.device import TriggerController

    rec = Recorder(out, source=source or port, note=note)
    ctl = TriggerController(port, baud, timeout_s=2.0, tap=rec)
    n = 0
    try:
        ctl.open()
        ctl.position()
        for ch in range(4):
            ctl.set_flash(ch, 500)
        if fire:
            ctl.fire()
        ctl.set_distance_mode(interval) if mode == "dist" else ctl.set_time_mode(interval)
        ctl.arm()
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            if ctl.next_event(min(left, 0.5)) is not None:
                n += 1
        ctl.disarm()
        ctl.position()
    finally:
        ctl.close()
        rec.close()
    return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.trigger.record",
                                 description="Record a short scan with a trigger controller (or the fake) to JSONL.")
    ap.add_argument("--out", type=Path, required=True, help="fixture file to write (.jsonl)")
    ap.add_argument("--port", help="serial port of a real controller; omit to record from the fake")
    ap.add_argument("--mode", choices=["dist", "time"], default="dist")
    ap.add_argument("--interval", type=int, default=200, help="ticks (dist) or µs (time) between triggers")
    ap.add_argument("--duration-s", type=float, default=5.0)
    ap.add_argument("--speed-mm-s", type=float, default=500.0, help="fake only")
    ap.add_argument("--ticks-per-mm", type=float, default=4.0, help="fake only")
    ap.add_argument("--flash-fail", type=int, action="append", default=[], help="fake only: channel that fails")
    a = ap.parse_args(argv)
    fake = None
    port = a.port
    note = f"{a.mode} interval={a.interval} duration_s={a.duration_s}"
    if port is None:
        from drivers.trigger.fake import Faults, FakeController

        fake = FakeController(a.speed_mm_s, a.ticks_per_mm, faults=Faults(flash_fail=set(a.flash_fail)))
        port = fake.start()
        note += f" fake speed_mm_s={a.speed_mm_s} ticks_per_mm={a.ticks_per_mm} flash_fail={sorted(a.flash_fail)}"
    try:
        n = record_session(port, a.out, mode=a.mode, interval=a.interval, duration_s=a.duration_s,
                           source="fake" if fake else port, note=note)
    finally:
        if fake is not None:
            fake.stop()
    print(f"{a.out}: {n} TRIG events recorded", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
