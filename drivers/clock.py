"""Clocks: the real monotonic clock and a virtual one for deterministic fakes/tests.

Fakes and schedulers take a ``Clock`` so timing tests need no real sleeping:
a :class:`VirtualClock` only moves when ``advance()`` is called, and
``sleep_until`` on it blocks until another thread advances past the deadline.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def monotonic_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int, stop: threading.Event | None = None) -> bool:
        """Sleep until ``deadline_ns``; return False if ``stop`` was set first."""
        ...


class RealClock:
    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int, stop: threading.Event | None = None) -> bool:
        while True:
            remaining = (deadline_ns - time.monotonic_ns()) / 1e9
            if remaining <= 0:
                return True
            if stop is not None:
                if stop.wait(remaining):
                    return False
            else:
                time.sleep(remaining)


class VirtualClock:
    """A clock that moves only when told to. Thread-safe."""

    def __init__(self, start_ns: int = 0):
        self._now = start_ns
        self._cond = threading.Condition()

    def monotonic_ns(self) -> int:
        with self._cond:
            return self._now

    def advance(self, delta_ns: int) -> None:
        with self._cond:
            self._now += int(delta_ns)
            self._cond.notify_all()

    def set(self, now_ns: int) -> None:
        with self._cond:
            self._now = max(self._now, int(now_ns))
            self._cond.notify_all()

    def sleep_until(self, deadline_ns: int, stop: threading.Event | None = None, *, real_timeout_s: float = 30.0) -> bool:
        # Bounded in real time too, so a test that forgets to advance fails instead of hanging.
        end = time.monotonic() + real_timeout_s
        with self._cond:
            while self._now < deadline_ns:
                if stop is not None and stop.is_set():
                    return False
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError("VirtualClock.sleep_until: nobody advanced the clock")
                self._cond.wait(min(left, 0.05))
            return True


REAL_CLOCK = RealClock()
