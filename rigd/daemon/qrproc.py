"""QR decoding in a separate, lower-priority process.

Decoding a pot label is CPU- and Python-heavy (OpenCV candidates, zbar passes,
preprocessing variants). In the daemon's process it would hold the GIL against
the trigger thread and the camera workers (measured: trigger lateness p99 up to
~50 ms and colour frames missed on a 2-core machine, see docs/control-protocol.md).
So the pot band of rig0's frame is sent to one worker process (``spawn``: forking a
threaded process is unsafe) that runs at ``nice +10``; the daemon's QR thread only
waits for the answer, which releases the GIL.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Decoded:
    codes: tuple[tuple[str, float], ...]  # (text, quality)
    detected_but_unread: bool
    ms: float


def _init_worker(nice: int) -> None:
    try:
        os.nice(nice)
    except OSError:
        pass


def _decode_band(band: np.ndarray, budget_ms: float) -> Decoded:
    from rigd.qr import decode_report

    rep = decode_report(band, budget_ms=budget_ms)
    return Decoded(tuple((c.text, float(c.quality)) for c in rep.codes), bool(rep.detected_but_unread), rep.ms)


def _warm() -> bool:
    import rigd.qr  # noqa: F401 - import cv2/pyzbar once, before the first real frame

    return True


class QRDecoder:
    """``decode(image) -> Decoded`` through a one-process pool; restarts the pool if it breaks or hangs."""

    def __init__(self, budget_ms: float = 250.0, nice: int = 10, timeout_s: float = 10.0, in_process: bool = False):
        self.budget_ms, self.nice, self.timeout_s, self.in_process = budget_ms, nice, timeout_s, in_process
        self._pool: cf.ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def _get_pool(self) -> cf.ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = cf.ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"),
                                                    initializer=_init_worker, initargs=(self.nice,))
            return self._pool

    def warm_up(self) -> None:
        """Start the worker in the background (spawning + importing cv2 takes ~1 s)."""
        if not self.in_process:
            self._get_pool().submit(_warm)

    def decode(self, image: np.ndarray) -> Decoded:
        from rigd.qr import pot_band

        x, y, w, h = pot_band(image.shape)
        band = np.ascontiguousarray(image[y:y + h, x:x + w])
        if self.in_process:
            return _decode_band(band, self.budget_ms)
        fut = self._get_pool().submit(_decode_band, band, self.budget_ms)
        try:
            return fut.result(timeout=self.timeout_s)
        except (cf.TimeoutError, cf.process.BrokenProcessPool):
            self._reset()
            raise

    def _reset(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            _kill_workers(pool)
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _kill_workers(pool: Any) -> None:
    for p in list(getattr(pool, "_processes", {}).values()):
        try:
            p.kill()
        except Exception:  # noqa: BLE001
            pass
