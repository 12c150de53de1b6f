"""When to trigger.

Time mode (:class:`TimeScheduler`): deadlines sit on an absolute grid of the
monotonic clock, ``deadline_k = t0 + k * interval``. Sleeping "interval after the
last trigger" would drift by every overrun; the grid does not. When one cycle
runs long, the next trigger fires immediately (recorded as late) and the ones
after it go back on the grid; grid slots that passed entirely while the cycle
overran are skipped and counted (``skipped``), never fired in a burst.

Distance mode (:class:`DistanceSource`): the controller fires every N encoder
ticks by itself; the daemon only consumes its ``TRIG`` events.

Both produce :class:`Fired`: one trigger with host monotonic + UTC time, the
controller's event (µs timestamp, ticks, flash confirmations) and its lateness.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from drivers.clock import REAL_CLOCK, Clock
from drivers.frames import TriggerEvent


@dataclass(frozen=True)
class Tick:
    """One time-mode slot: grid index ``k``, its deadline and how late it was served."""

    k: int
    deadline_ns: int
    woke_ns: int
    skipped_before: int  # grid slots skipped just before this one

    @property
    def late_ns(self) -> int:
        return max(0, self.woke_ns - self.deadline_ns)


class TimeScheduler:
    """Absolute-deadline scheduler on a :class:`drivers.clock.Clock`."""

    def __init__(self, interval_ns: int, clock: Clock = REAL_CLOCK):
        if interval_ns <= 0:
            raise ValueError("interval must be positive")
        self.interval_ns = int(interval_ns)
        self.clock = clock
        self.t0_ns: int | None = None
        self._k = 0
        self.fired = 0
        self.late = 0       # ticks served after their deadline (by more than late_tolerance_ns)
        self.skipped = 0    # grid slots never served because a cycle overran past them
        self.late_tolerance_ns = 1_000_000  # 1 ms: scheduler noise, not an overrun

    def start(self, t0_ns: int | None = None) -> None:
        """Anchor the grid; the first trigger is due at ``t0`` (default: now)."""
        self.t0_ns = self.clock.monotonic_ns() if t0_ns is None else int(t0_ns)
        self._k = 0

    def deadline(self, k: int) -> int:
        assert self.t0_ns is not None, "start() first"
        return self.t0_ns + k * self.interval_ns

    def resync(self) -> None:
        """After a pause: continue on the same grid at the first slot not yet passed (not counted as skipped)."""
        now = self.clock.monotonic_ns()
        if self.deadline(self._k) < now:
            self._k = -(-(now - self.t0_ns) // self.interval_ns)  # ceil

    def wait_next(self, stop: threading.Event | None = None) -> Tick | None:
        """Block until the next slot is due; None if ``stop`` was set first."""
        now = self.clock.monotonic_ns()
        skipped = 0
        due = self.deadline(self._k)
        if now > due + self.interval_ns:
            # Overran past whole slots: serve the most recent passed slot now, skip the older ones.
            newest = (now - self.t0_ns) // self.interval_ns
            skipped = newest - self._k
            self._k = newest
            due = self.deadline(self._k)
        if now < due:
            if not self.clock.sleep_until(due, stop):
                return None
        elif stop is not None and stop.is_set():
            return None
        woke = self.clock.monotonic_ns()
        tick = Tick(self._k, due, woke, skipped)
        self._k += 1
        self.fired += 1
        self.skipped += skipped
        if tick.late_ns > self.late_tolerance_ns:
            self.late += 1
        return tick


@dataclass(frozen=True)
class Fired:
    """One trigger as the daemon records it."""

    t_monotonic_ns: int
    t_utc_ns: int
    event: TriggerEvent
    late_ns: int = 0
    deadline_ns: int | None = None
    skipped_before: int = 0


class TimeSource:
    """Time mode: the daemon decides when; the controller fires (flashes + trigger lines) and timestamps."""

    mode = "time"

    def __init__(self, controller, scheduler: TimeScheduler, utc_ns: Callable[[], int] = time.time_ns):
        self.controller, self.scheduler, self.utc_ns = controller, scheduler, utc_ns

    def begin(self) -> None:
        self.scheduler.start()

    def pause(self) -> None:
        pass

    def resume(self) -> None:
        self.scheduler.resync()

    def end(self) -> None:
        pass

    def next(self, stop: threading.Event) -> Fired | None:
        tick = self.scheduler.wait_next(stop)
        if tick is None:
            return None
        # Host times are always the real monotonic clock (drivers stamp frames with it); the
        # scheduler's clock (virtual in a deterministic demo) only decides when to fire.
        t_host, t_utc = time.monotonic_ns(), self.utc_ns()
        ev = self.controller.fire()  # DeviceError propagates: the loop records it
        return Fired(t_host, t_utc, ev, tick.late_ns, tick.deadline_ns, tick.skipped_before)


class ControllerSource:
    """The controller fires on its own (encoder distance, or its µs timer); we consume its TRIG events."""

    mode = "controller"

    def __init__(self, controller, clock: Clock = REAL_CLOCK, utc_ns: Callable[[], int] = time.time_ns,
                 poll_s: float = 0.2, idle_check_s: float = 2.0):
        self.controller, self.clock, self.utc_ns = controller, clock, utc_ns
        self.poll_s, self.idle_check_s = poll_s, idle_check_s
        self._last_ns = 0

    def _set_mode(self) -> None:
        raise NotImplementedError

    def begin(self) -> None:
        self.controller.disarm()  # MODE is refused while armed (e.g. left armed by a crashed daemon)
        self._set_mode()
        self.controller.arm()
        self._last_ns = self.clock.monotonic_ns()

    def pause(self) -> None:
        self.controller.disarm()

    def resume(self) -> None:
        self.controller.arm()
        self._last_ns = self.clock.monotonic_ns()

    def end(self) -> None:
        self.controller.disarm()

    def _late_ns(self, ev: TriggerEvent) -> int:
        return 0

    def next(self, stop: threading.Event) -> Fired | None:
        """The next TRIG, or None after ``poll_s`` without one (so the caller's loop stays responsive).

        Raises DeviceError when the controller stops answering. A trolley standing
        still sends no TRIG, which looks like a stall: after ``idle_check_s`` without
        events we ask the controller for its position; a timeout there is a real stall.
        """
        if stop.is_set():
            return None
        ev = self.controller.next_event(timeout_s=self.poll_s)
        now = self.clock.monotonic_ns()
        if ev is not None:
            self._last_ns = now
            # The host stamp of the TRIG line's arrival is the best host time we have.
            t_mono = ev.t_host_ns or now
            return Fired(t_mono, self.utc_ns() - (now - t_mono), ev, self._late_ns(ev))
        if now - self._last_ns > self.idle_check_s * 1e9:
            self.controller.position()  # raises on a stalled/absent controller
            self._last_ns = self.clock.monotonic_ns()
        return None


class DistanceSource(ControllerSource):
    """Distance mode: the controller fires every ``interval_ticks`` encoder ticks."""

    mode = "distance"

    def __init__(self, controller, interval_ticks: int, clock: Clock = REAL_CLOCK,
                 utc_ns: Callable[[], int] = time.time_ns, poll_s: float = 0.2, idle_check_s: float = 2.0):
        super().__init__(controller, clock, utc_ns, poll_s, idle_check_s)
        self.interval_ticks = interval_ticks

    def _set_mode(self) -> None:
        self.controller.set_distance_mode(self.interval_ticks)


class ControllerTimeSource(ControllerSource):
    """Time mode on the controller's own timer (``trigger.clock = "controller"``): µs-exact spacing.

    Lateness is measured on the controller's clock against its own grid (first TRIG + k·interval).
    """

    mode = "time"

    def __init__(self, controller, interval_us: int, clock: Clock = REAL_CLOCK,
                 utc_ns: Callable[[], int] = time.time_ns, poll_s: float = 0.2, idle_check_s: float = 2.0):
        super().__init__(controller, clock, utc_ns, poll_s, max(idle_check_s, 3 * interval_us / 1e6))
        self.interval_us = interval_us
        self._t0_us: int | None = None

    def _set_mode(self) -> None:
        self.controller.set_time_mode(self.interval_us)
        self._t0_us = None

    def resume(self) -> None:
        super().resume()
        self._t0_us = None  # the controller's grid restarts at ARM

    def _late_ns(self, ev: TriggerEvent) -> int:
        if self._t0_us is None:
            self._t0_us = ev.t_us
            return 0
        k = round((ev.t_us - self._t0_us) / self.interval_us)
        return max(0, (ev.t_us - (self._t0_us + k * self.interval_us)) * 1000)
