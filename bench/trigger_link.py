"""Trigger controller link over a pty: command round trip and the TRIG rate the driver keeps up with.

Runs the real TriggerController against the fake (real clock) on a pseudo-terminal.

    python bench/trigger_link.py [--pings 500] [--interval-us 1000] [--seconds 2]

Prints the PING round-trip median / p99 (ms), then the time-mode TRIG rate received vs
expected and the driver's lost/garbled counters. Figures: host pty + Python threads, not USB.
"""

from __future__ import annotations

import argparse
import statistics
import time

from drivers.trigger import TriggerController
from drivers.trigger.fake import FakeController


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pings", type=int, default=500)
    ap.add_argument("--interval-us", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=2.0)
    a = ap.parse_args()
    with FakeController(500.0, 4.0) as fake, TriggerController(fake.port_path, timeout_s=2.0) as ctl:
        rtt = []
        for _ in range(a.pings):
            t0 = time.perf_counter()
            ctl.ping()
            rtt.append((time.perf_counter() - t0) * 1e3)
        rtt.sort()
        print(f"ping_rtt_ms median={statistics.median(rtt):.3f} p99={rtt[int(0.99 * (len(rtt) - 1))]:.3f} "
              f"n={len(rtt)}")
        ctl.set_time_mode(a.interval_us)
        ctl.arm()
        end, n, late = time.monotonic() + a.seconds, 0, []
        while time.monotonic() < end:
            ev = ctl.next_event(0.5)
            if ev is not None:
                n += 1
                late.append((ev.t_host_ns // 1000 - fake._t0_ns // 1000) - (ev.t_us - 1_000_000))
        ctl.disarm()
        expected = int(a.seconds * 1e6 / a.interval_us)
        late.sort()
        print(f"trig_rate received={n} expected~{expected} ({n / a.seconds:.0f}/s) "
              f"arrival_after_t_us median={late[len(late) // 2] / 1e3:.3f} ms "
              f"p99={late[int(0.99 * (len(late) - 1))] / 1e3:.3f} ms")
        print(f"counters {ctl.counters} fake_tx_dropped={fake.tx_dropped}")


if __name__ == "__main__":
    main()
