"""Bounded exponential backoff for reconnects."""

from __future__ import annotations

import random
import threading
from collections.abc import Callable
from typing import TypeVar

from drivers.errors import DeviceError

T = TypeVar("T")


class Backoff:
    """Delays 0.1, 0.2, 0.4 … capped at ``max_s``, with ±``jitter`` fraction; ``reset()`` after success."""

    def __init__(self, initial_s: float = 0.1, max_s: float = 5.0, factor: float = 2.0, jitter: float = 0.1,
                 rng: random.Random | None = None):
        self.initial_s, self.max_s, self.factor, self.jitter = initial_s, max_s, factor, jitter
        self._next = initial_s
        self._rng = rng or random.Random(0)

    def next_delay(self) -> float:
        d = self._next
        self._next = min(self._next * self.factor, self.max_s)
        return d * (1 + self.jitter * (2 * self._rng.random() - 1))

    def reset(self) -> None:
        self._next = self.initial_s


def retry(op: Callable[[], T], *, attempts: int | None, backoff: Backoff | None = None,
          stop: threading.Event | None = None, retry_on: tuple[type[BaseException], ...] = (DeviceError,),
          on_error: Callable[[BaseException], None] | None = None) -> T:
    """Call ``op`` up to ``attempts`` times (None: until it succeeds or ``stop`` is set), sleeping a
    backoff delay between failures; ``on_error(exc)`` sees each failure.

    Re-raises the last error when attempts run out or ``stop`` is set.
    """
    backoff = backoff or Backoff()
    waiter = stop or threading.Event()
    last: BaseException | None = None
    i = 0
    while attempts is None or i < attempts:
        i += 1
        try:
            return op()
        except retry_on as exc:  # noqa: PERF203 - clarity over micro-speed
            last = exc
            if on_error is not None:
                on_error(exc)
            if i == attempts:
                break
            if waiter.wait(backoff.next_delay()):
                break
    assert last is not None
    raise last
