"""Colour camera driver: OpenCV ``VideoCapture`` on V4L2, or an image sequence (``CAP_IMAGES``).

``device`` is ``/dev/videoN`` or an index (V4L2), or a printf pattern such as
``frames/%04d.png`` (OpenCV's image-sequence backend: a recorded fixture read
by real OpenCV). ``capture_factory(device, api)`` replaces
``cv2.VideoCapture`` — the fake in ``fake.py`` stands in there, behind the
narrow interface ``isOpened, set, get, grab, retrieve, read, release``.

OpenCV's ``grab()`` blocks without a timeout on a dead V4L2 device, so every
blocking capture call runs on one worker thread owned by the driver and the
caller waits on it with a timeout (:class:`DeviceTimeout`).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.errors import DeviceDisconnected, DeviceError, DeviceNotFound, DeviceRefused, DeviceTimeout, ProtocolError
from drivers import wire
from drivers.base import DeviceContext
from drivers.frames import ColourFrame, Identity

# OpenCV constants (same values as cv2.*; kept here so the fake path needs no cv2 import)
CAP_V4L2 = 200
CAP_IMAGES = 2000
CAP_STREAM = -2  # not OpenCV's: a ``tcp://`` frame server (drivers.colour.stream)
PROP_FRAME_WIDTH = 3
PROP_FRAME_HEIGHT = 4
PROP_FOURCC = 6
PROP_GAIN = 14
PROP_EXPOSURE = 15
PROP_AUTO_EXPOSURE = 21
PROP_BUFFERSIZE = 38
V4L2_EXPOSURE_MANUAL = 1  # V4L2_CID_EXPOSURE_AUTO menu: 1 = manual, 3 = aperture priority
V4L2_EXPOSURE_UNIT_US = 100  # V4L2_CID_EXPOSURE_ABSOLUTE counts 100 µs


def fourcc_code(s: str) -> int:
    if len(s) != 4:
        raise ValueError(f"pixel_format must be 4 characters (a FourCC such as 'YUYV', 'MJPG'), got {s!r}")
    return sum(ord(c) << (8 * i) for i, c in enumerate(s))


def fourcc_text(code: float) -> str:
    c = int(code)
    if c <= 0:
        return "?"
    return "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4))


def classify_device(device: int | str) -> tuple[int | str, int]:
    """(what to open, OpenCV API) for a device argument."""
    if isinstance(device, int):
        return device, CAP_V4L2
    s = str(device)
    if wire.is_url(s):
        return s, CAP_STREAM
    if "%" in s:
        return s, CAP_IMAGES
    if s.isdigit():
        return int(s), CAP_V4L2
    return s, CAP_V4L2


def _quiet_opencv(cv2) -> None:
    """OpenCV prints its own warnings for a device it cannot open ("[ WARN:0@0.06] … VIDEOIO(V4L2):
    backend … can't be used"), straight to stderr; this driver raises a typed error that says what to
    check, so only OpenCV's errors stay on — unless the user chose a level with OPENCV_LOG_LEVEL."""
    import os

    if "OPENCV_LOG_LEVEL" not in os.environ:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


class _Job:
    def __init__(self, fn: Callable[[], Any]):
        self.fn = fn
        self.done = threading.Event()
        self.result: Any = None
        self.error: BaseException | None = None


class _Worker:
    """A daemon thread running the capture's blocking calls one after another.

    Daemon, not a ThreadPoolExecutor: a read stuck forever in the driver must
    not keep the interpreter from exiting.
    """

    def __init__(self, name: str):
        self._q: queue.Queue[_Job | None] = queue.Queue()
        self._t = threading.Thread(target=self._run, name=f"colour-io-{name}", daemon=True)
        self._t.start()

    def _run(self) -> None:
        while (job := self._q.get()) is not None:
            try:
                job.result = job.fn()
            except BaseException as exc:  # noqa: BLE001 - handed to the waiting caller
                job.error = exc
            job.done.set()

    def submit(self, fn: Callable[[], Any]) -> _Job:
        job = _Job(fn)
        self._q.put(job)
        return job

    def stop(self) -> None:
        self._q.put(None)


class ColourCamera(DeviceContext):
    """See ``docs/ARCHITECTURE.md`` ("Device API") and ``drivers/colour/README.md``."""

    kind = "colour"

    def __init__(self, device: int | str, width: int = 1280, height: int = 480, pixel_format: str = "YUYV",
                 exposure_us: int = 2000, timeout_s: float = 1.0, name: str = "",
                 capture_factory: Callable[[int | str, int], Any] | None = None):
        self.device = device
        self.width, self.height = int(width), int(height)
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"width and height must be positive, got {width}x{height}")
        fourcc_code(pixel_format)
        self.pixel_format = pixel_format
        self.exposure_us = int(exposure_us)
        self.gain: float | None = None
        self.timeout_s = float(timeout_s)
        self.name = name or str(device)
        self.capture_factory = capture_factory
        self._target, self._api = classify_device(device)
        self._cap = None
        self._worker: _Worker | None = None
        self._latched: _Job | None = None  # a trigger()'s grab in flight
        self._stuck: _Job | None = None  # a call that timed out and may still be blocked
        self._lock = threading.RLock()
        self._armed = False
        self.seq = 0
        self.backend_name = ""
        self.exposure_readback_us: float | None = None  # None for image sequences
        self.stale_frames = 0  # frames that arrived after their grab() had timed out (discarded)

    # --- open / configure ------------------------------------------------------------------------
    @property
    def is_image_sequence(self) -> bool:
        return self._api == CAP_IMAGES

    def _new_capture(self):
        if self.capture_factory is not None:
            return self.capture_factory(self._target, self._api)
        if self._api == CAP_STREAM:
            from drivers.colour.stream import socket_capture_factory

            return socket_capture_factory(self._target, self._api)
        import cv2

        _quiet_opencv(cv2)
        return cv2.VideoCapture(self._target, self._api)

    def open(self) -> ColourCamera:
        with self._lock:
            if self._cap is not None:
                return self
            try:
                cap = self._new_capture()
            except Exception as exc:  # noqa: BLE001 - cv2.error for an unusable device argument
                raise DeviceNotFound(f"cannot open {self._target!r}: {exc}", device=self.name) from exc
            if not cap.isOpened():
                try:
                    cap.release()
                except Exception:  # noqa: BLE001 - nothing more to release
                    pass
                what = "image sequence (must start at index 0 or 1)" if self.is_image_sequence else \
                    "frame server (is `rigd fake trolley` running at that address?)" if self._api == CAP_STREAM else \
                    "V4L2 device (is it plugged in, is /dev/videoN right, is the user in group 'video'?)"
                raise DeviceNotFound(f"cannot open {self._target!r} as {what}", device=self.name)
            self._cap = cap
            self._worker = _Worker(self.name)
            try:
                self._setup()
            except BaseException:
                self._release()
                raise
            return self

    def _setup(self) -> None:
        cap = self._cap
        getter = getattr(cap, "getBackendName", None)
        try:
            self.backend_name = getter() if getter else type(cap).__name__
        except Exception:  # noqa: BLE001 - informative only
            self.backend_name = "?"
        if not self.is_image_sequence:
            # FourCC before size: V4L2 negotiates the size per pixel format.
            cap.set(PROP_FOURCC, fourcc_code(self.pixel_format))
            cap.set(PROP_FRAME_WIDTH, self.width)
            cap.set(PROP_FRAME_HEIGHT, self.height)
            cap.set(PROP_BUFFERSIZE, 1)  # freshest frame: the one the trigger produced
            self._apply_exposure()
        got_w, got_h = int(cap.get(PROP_FRAME_WIDTH)), int(cap.get(PROP_FRAME_HEIGHT))
        if (got_w, got_h) != (self.width, self.height):
            raise DeviceRefused(f"resolution: asked {self.width}x{self.height}, camera gives {got_w}x{got_h}",
                                code="resolution", device=self.name)
        if not self.is_image_sequence:
            got = fourcc_text(cap.get(PROP_FOURCC))
            if got != self.pixel_format:
                raise DeviceRefused(f"pixel format: asked {self.pixel_format}, camera gives {got}",
                                    code="pixel_format", device=self.name)

    def _apply_exposure(self) -> None:
        self._cap.set(PROP_AUTO_EXPOSURE, V4L2_EXPOSURE_MANUAL)
        self._cap.set(PROP_EXPOSURE, max(1, round(self.exposure_us / V4L2_EXPOSURE_UNIT_US)))
        if self.gain is not None:
            self._cap.set(PROP_GAIN, self.gain)
        # Read back now, not in identity(): get() while the worker is blocked in grab() is not safe on V4L2.
        self.exposure_readback_us = float(self._cap.get(PROP_EXPOSURE)) * V4L2_EXPOSURE_UNIT_US

    def identity(self) -> Identity:
        self._require()
        return Identity(kind=self.kind, model=f"OpenCV {self.backend_name}", serial=str(self.device),
                        extra={"width": self.width, "height": self.height, "pixel_format": self.pixel_format,
                               "exposure_us": self.exposure_us,
                               "exposure_readback": self.exposure_readback_us,
                               "image_sequence": self.is_image_sequence})

    def configure(self, *, exposure_us: int | None = None, gain: float | None = None,
                  timeout_s: float | None = None) -> None:
        """Manual exposure in µs (V4L2 rounds to 100 µs units) and analogue gain."""
        with self._lock:
            if exposure_us is not None and not (0 < int(exposure_us) <= 10_000_000):
                raise ValueError(f"exposure_us must be in 1..10000000, got {exposure_us!r}")
            if timeout_s is not None and not timeout_s > 0:
                raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
            if exposure_us is not None:
                self.exposure_us = int(exposure_us)
            if gain is not None:
                self.gain = float(gain)
            if timeout_s is not None:
                self.timeout_s = float(timeout_s)
            if self._cap is not None and not self.is_image_sequence:
                self._apply_exposure()

    def arm(self) -> None:
        """Ready for capture; drops a latched-but-unread frame so the next grab is a fresh one."""
        with self._lock:
            self._require()
            self._latched = None
            self._armed = True

    # --- capture ---------------------------------------------------------------------------------
    def _require(self):
        if self._cap is None:
            raise DeviceDisconnected("not open (call open() or reconnect())", device=self.name)
        return self._cap

    def _wait(self, job: _Job, timeout: float, what: str, budget_s: float | None = None) -> Any:
        """Wait ``timeout`` for ``job``; the error names ``budget_s``, the whole grab's timeout."""
        if not job.done.wait(timeout):
            self._stuck = job
            budget = timeout if budget_s is None else budget_s
            raise DeviceTimeout(f"{what}: no frame within {budget:.3g} s", device=self.name)
        if isinstance(job.error, DeviceError):
            raise job.error
        if job.error is not None:  # cv2.error and the like from inside the capture backend
            raise DeviceDisconnected(f"{what}: capture failed ({job.error})", device=self.name) from job.error
        return job.result

    def _latch(self) -> tuple[bool, int]:
        ok = self._cap.grab()
        return bool(ok), time.monotonic_ns()

    def trigger(self) -> None:
        """Software trigger: latch the next frame now (``VideoCapture.grab()`` on the worker).

        One latch at a time: a second ``trigger()`` before ``grab()`` is ignored.

        With the camera's external trigger line wired to the flash controller
        there is nothing to call: the camera exposes on the edge and
        :meth:`grab` blocks until that frame arrives.
        """
        with self._lock:
            self._require()
            if self._latched is None:
                self._latched = self._worker.submit(self._latch)

    def grab(self, timeout_s: float | None = None) -> ColourFrame:
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        deadline = time.monotonic() + timeout
        with self._lock:
            cap = self._require()
            if self._stuck is not None:
                # A previous call timed out; if it has come back meanwhile its frame is stale.
                if not self._stuck.done.wait(max(0.0, deadline - time.monotonic())):
                    raise DeviceTimeout(f"capture still blocked in a previous call after {timeout:.3g} s",
                                        device=self.name)
                self.stale_frames += 1
                self._stuck = None
            job, self._latched = (self._latched or self._worker.submit(self._latch)), None
            ok, t_ns = self._wait(job, max(0.0, deadline - time.monotonic()), "grab", timeout)
            if not ok:
                raise DeviceDisconnected(f"{self._target!r} delivered no frame (unplugged, stream stopped"
                                         f"{' or end of the image sequence' if self.is_image_sequence else ''})",
                                         device=self.name)
            ok, img = self._wait(self._worker.submit(cap.retrieve), max(0.0, deadline - time.monotonic()),
                                 "retrieve", timeout)
            if not ok or img is None:
                raise DeviceDisconnected(f"{self._target!r}: retrieve failed after a successful grab",
                                         device=self.name)
            rgb = self._check_frame(img)
            frame = ColourFrame(image=rgb, t_host_ns=t_ns, seq=self.seq)
            self.seq += 1
            return frame

    def _check_frame(self, img: Any) -> np.ndarray:
        if not isinstance(img, np.ndarray):
            raise ProtocolError(f"frame is {type(img).__name__}, expected a numpy array", device=self.name)
        want = (self.height, self.width, 3)
        if img.dtype != np.uint8:
            raise ProtocolError(f"frame dtype {img.dtype}, expected uint8 (8-bit colour)", device=self.name)
        if img.shape != want:
            raise ProtocolError(f"frame shape {img.shape}, expected {want}", device=self.name)
        return np.ascontiguousarray(img[..., ::-1])  # OpenCV hands BGR

    # --- reconnect / close -----------------------------------------------------------------------
    def _reopen(self) -> Callable[[], None]:
        was_armed = self._armed

        def attempt() -> None:
            self.open()
            if was_armed:
                self.arm()

        return attempt

    def _release(self) -> None:
        cap, self._cap = self._cap, None
        worker, self._worker = self._worker, None
        stuck = self._stuck or self._latched
        self._stuck = self._latched = None
        if cap is None:
            return
        if worker is not None and (stuck is None or stuck.done.is_set()):
            job = worker.submit(cap.release)
            job.done.wait(self.timeout_s)
        else:
            # The worker is blocked inside the capture: release from here so the call can return
            # (V4L2 then fails the pending read); the daemon worker thread is abandoned.
            try:
                cap.release()
            except Exception:  # noqa: BLE001 - best effort on a dead device
                pass
        if worker is not None:
            worker.stop()

    def close(self) -> None:
        """Release the capture; idempotent."""
        with self._lock:
            self._armed = False
            self._release()

    @property
    def is_open(self) -> bool:
        return self._cap is not None

    def __repr__(self) -> str:
        return f"ColourCamera({self.device!r}, {self.width}x{self.height} {self.pixel_format}, name={self.name!r})"
