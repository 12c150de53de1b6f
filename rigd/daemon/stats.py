"""Rate and jitter statistics over a bounded window (no unbounded growth in a long scan)."""

from __future__ import annotations

import threading
from collections import deque

import numpy as np


class Series:
    """The last ``window`` samples of one quantity, with percentiles. Thread-safe."""

    def __init__(self, window: int = 4096):
        self._d: deque[float] = deque(maxlen=window)
        self._lock = threading.Lock()
        self.count = 0
        self.max_all = float("-inf")

    def add(self, v: float) -> None:
        with self._lock:
            self._d.append(float(v))
            self.count += 1
            self.max_all = max(self.max_all, float(v))

    def summary(self) -> dict[str, float | int | None]:
        with self._lock:
            a = np.fromiter(self._d, dtype=float, count=len(self._d))
            n, mx = self.count, self.max_all
        if a.size == 0:
            return {"n": 0, "p50": None, "p99": None, "max": None, "mean": None, "std": None}
        return {"n": n, "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                "max": mx, "mean": float(a.mean()), "std": float(a.std())}


class RateMeter:
    """Achieved event rate in Hz over the last ``window`` event times (ns)."""

    def __init__(self, window: int = 64):
        self._t: deque[int] = deque(maxlen=window)
        self._lock = threading.Lock()
        self.count = 0

    def mark(self, t_ns: int) -> None:
        with self._lock:
            self._t.append(int(t_ns))
            self.count += 1

    def hz(self) -> float | None:
        with self._lock:
            if len(self._t) < 2 or self._t[-1] == self._t[0]:
                return None
            return (len(self._t) - 1) * 1e9 / (self._t[-1] - self._t[0])


class IntervalStats:
    """Intervals between successive timestamps (ms) plus their rate."""

    def __init__(self, window: int = 4096):
        self.series = Series(window)
        self.rate = RateMeter()
        self._last: int | None = None
        self._lock = threading.Lock()

    def mark(self, t_ns: int) -> None:
        with self._lock:
            last, self._last = self._last, int(t_ns)
        if last is not None:
            self.series.add((t_ns - last) / 1e6)
        self.rate.mark(t_ns)

    def reset(self) -> None:
        with self._lock:
            self._last = None
