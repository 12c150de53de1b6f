"""The fake trolley for the daemon's end-to-end tests: :class:`rigd.demo.trolley.FakeTrolley`
(real drivers over real transports to the fakes) with the fakes' own synthetic scenes and
short timeouts, so fault tests finish quickly.

Not a pytest module (no tests here).
"""

from __future__ import annotations

import time
from pathlib import Path

from rigd.demo.trolley import TICKS_PER_MM, FakeTrolley
from rigd.demo.trolley import config_dict as _trolley_config

__all__ = ["TICKS_PER_MM", "build", "config_dict", "wait_until"]


def _settings(mode: str, interval_s: float, interval_mm: float, frame_deadline_s: float, time_clock: str,
              depthcam: bool) -> dict:
    trigger = ({"mode": "time", "interval_s": interval_s, "clock": time_clock} if mode == "time"
               else {"mode": "distance", "interval_mm": interval_mm, "ticks_per_mm": TICKS_PER_MM})
    overrides = {"controller": {"timeout_s": 0.3}, "storage": {"min_free_mb": 1},
                 "capture": {"frame_deadline_s": frame_deadline_s, "reconnect_max_s": 0.5}}
    if depthcam:
        overrides["depthcam"] = {"timeout_s": 1.0}
    return {"trigger": trigger, "overrides": overrides, "depthcam": depthcam, "tof_timeout_s": 1.0}


def config_dict(tmp: Path, controller_port: str, tofs: list, *, mode: str = "time", interval_s: float = 0.1,
                interval_mm: float = 25.0, depthcam: bool = False, frame_deadline_s: float = 0.5,
                queue_size: int = 64, time_clock: str = "host") -> dict:
    return _trolley_config(tmp, controller_port, tofs, queue_size=queue_size,
                           **_settings(mode, interval_s, interval_mm, frame_deadline_s, time_clock, depthcam))


def build(tmp: Path, *, speed_mm_s: float = 500.0, depthcam: bool = False, mode: str = "time",
          interval_s: float = 0.1, interval_mm: float = 25.0, frame_deadline_s: float = 0.5,
          queue_size: int = 64, time_clock: str = "host") -> FakeTrolley:
    return FakeTrolley(None, tmp, speed_mm_s=speed_mm_s, queue_size=queue_size,
                       **_settings(mode, interval_s, interval_mm, frame_deadline_s, time_clock, depthcam)).start()


def wait_until(pred, timeout_s: float, what: str, poll_s: float = 0.02):
    """Poll a condition (status over the socket, file contents) until true; fail with ``what`` on timeout."""
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        last = pred()
        if last:
            return last
        time.sleep(poll_s)  # polling interval of a condition wait, not a synchronisation sleep
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} (last: {last!r})")
