"""QR decoding in a separate, lower-priority process.

Decoding a pot label is CPU- and Python-heavy (OpenCV candidates, zbar passes,
preprocessing variants). In the daemon's process it would hold the GIL against
the trigger thread and the camera workers (measured on a loaded 2-core machine:
trigger lateness p99 23-36 ms with a decoder thread, 10-13 ms with this process,
the same as without QR; docs/control-protocol.md, bench/daemon_timing.py).
So the pot band of rig0's frame goes to one worker process running at ``nice +10``;
the daemon's QR thread only waits for its answer, which releases the GIL.

The worker is ``python -m rigd.daemon.qrproc`` speaking length-prefixed pickles on
stdin/stdout (not multiprocessing: its ``spawn`` re-runs the parent's main script,
and forking a threaded process is unsafe). Every wait has a timeout; a worker that
hangs or dies is killed and restarted on the next frame.
"""

from __future__ import annotations

import os
import pickle
import select
import struct
import subprocess
import sys
import threading
import time

import numpy as np

from rigd.daemon.labels import Reading, read_band

_LEN = struct.Struct("<I")


class QRWorkerError(Exception):
    pass


class QRDecoder:
    """``decode(image) -> Reading``: the pot band of ``image`` through the worker process
    (part of the label path, :mod:`rigd.daemon.labels`, which is what the daemon uses)."""

    def __init__(self, budget_ms: float = 250.0, nice: int = 10, timeout_s: float = 10.0, in_process: bool = False):
        self.budget_ms, self.nice, self.timeout_s, self.in_process = budget_ms, nice, timeout_s, in_process
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self.restarts = 0

    def _ensure(self) -> subprocess.Popen:
        if self._proc is None or self._proc.poll() is not None:
            if self._proc is not None:
                self.restarts += 1
            self._proc = subprocess.Popen([sys.executable, "-m", "rigd.daemon.qrproc", str(self.nice)],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, close_fds=True)
            os.set_blocking(self._proc.stdin.fileno(), False)  # writes bounded by _send_msg's deadline
        return self._proc

    def warm_up(self) -> None:
        """Start the worker now (it imports OpenCV/pyzbar, ~1 s) rather than at the first frame."""
        if not self.in_process:
            with self._lock:
                self._ensure()

    def decode(self, image: np.ndarray) -> Reading:
        from rigd.qr import pot_band

        x, y, w, h = pot_band(image.shape)
        band = np.ascontiguousarray(image[y:y + h, x:x + w])
        if self.in_process:
            return read_band(band, self.budget_ms)
        with self._lock:
            try:
                p = self._ensure()
                deadline = time.monotonic() + self.timeout_s
                _send_msg(p.stdin.fileno(), (band, self.budget_ms), deadline)
                out = _read_msg(p.stdout.fileno(), deadline)
            except (OSError, QRWorkerError, EOFError, pickle.UnpicklingError) as exc:
                self._kill()
                raise QRWorkerError(f"QR worker: {exc}") from None
        if isinstance(out, Exception):
            raise out
        return out

    def _kill(self) -> None:
        p, self._proc = self._proc, None
        if p is not None:
            p.kill()
            p.wait(5)

    def close(self, timeout_s: float = 5.0) -> None:
        with self._lock:
            p, self._proc = self._proc, None
        if p is None:
            return
        try:
            p.stdin.close()  # EOF: the worker exits
            p.wait(timeout_s)
        except (OSError, subprocess.TimeoutExpired):
            p.kill()
            p.wait(5)


def _write_msg(f, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(_LEN.pack(len(data)) + data)
    f.flush()


def _send_msg(fd: int, obj, deadline: float) -> None:
    """Like _write_msg, but never blocks past ``deadline`` (a hung worker stops reading its pipe)."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_LEN.pack(len(data)) + data)
    while view:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([], [fd], [], left)[1]:
            raise QRWorkerError("worker not reading (hung?)")
        try:
            n = os.write(fd, view[: 65536])
        except BlockingIOError:
            continue
        view = view[n:]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise QRWorkerError("no answer in time")
        chunk = os.read(fd, n - len(buf))
        if not chunk:
            raise EOFError("worker exited")
        buf += chunk
    return bytes(buf)


def _read_msg(fd: int, deadline: float | None):
    (n,) = _LEN.unpack(_read_exact(fd, _LEN.size, deadline))
    return pickle.loads(_read_exact(fd, n, deadline))


def _serve(nice: int) -> None:
    try:
        os.nice(nice)
    except OSError:
        pass
    import rigd.qr  # noqa: F401 - pay the import before the first frame

    inp, out = sys.stdin.buffer.fileno(), sys.stdout.buffer
    while True:
        try:
            band, budget = _read_msg(inp, None)
        except EOFError:
            return
        try:
            res: object = read_band(band, budget)
        except Exception as exc:  # noqa: BLE001 - report, keep serving
            res = QRWorkerError(f"{type(exc).__name__}: {exc}")
        _write_msg(out, res)


if __name__ == "__main__":
    # Serve through the importable module (not __main__), so its names pickle under their real module.
    from rigd.daemon import qrproc

    qrproc._serve(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
