"""Driver for the USB RGB-D depth camera (Percipio FM810-HD-like) over pyusb.

Speaks the framing documented in ``PROTOCOL.md`` (``protocol.py``): identity
from string descriptors + vendor ``GET_INFO``, stream start/stop/trigger as
vendor control-out requests, frames from bulk-in ``0x81``. ``backend=`` is any
``usb.backend.IBackend`` (``None``: libusb); the fake in ``fake.py`` is one.
"""

from __future__ import annotations

import errno
import threading
import time

import numpy as np
import usb.core
import usb.util

from collections.abc import Callable

from drivers.depthcam import protocol as P
from drivers.errors import (DeviceDisconnected, DeviceError, DeviceNotFound, DeviceRefused, DeviceTimeout,
                            ProtocolError)
from drivers.base import DeviceContext
from drivers.frames import DepthFrame, Identity

RGB_SHAPE = (960, 1280, 3)
DEPTH_SHAPE = (235, 237)
_NO_DEVICE = {errno.ENODEV, errno.EIO}
_NO_DEVICE_CODES = {-4, -1}  # LIBUSB_ERROR_NO_DEVICE, LIBUSB_ERROR_IO


def levels_to_mm(levels: np.ndarray, offset_mm: float, mm_per_level: float) -> np.ndarray:
    """Calibrated grey level -> mm mapping; level 0 means "no depth" and becomes NaN."""
    lv = np.asarray(levels)
    mm = (offset_mm + lv.astype(np.float32) * np.float32(mm_per_level)).astype(np.float32)
    mm[lv == 0] = np.nan
    return mm


class DepthCamera(DeviceContext):
    """See ``docs/ARCHITECTURE.md`` ("Device API"). Thread-safe for one grabbing thread plus
    ``trigger()``/``close()`` from others."""

    kind = "depthcam"

    def __init__(self, vid: int = P.DEFAULT_VID, pid: int = P.DEFAULT_PID, serial: str | None = None,
                 backend=None, depth_offset_mm: float = 600.0, depth_mm_per_level: float = 0.78125,
                 timeout_s: float = 2.0, name: str = "depthcam", *, trigger_mode: str = "free",
                 transfer_size: int = P.DEFAULT_TRANSFER, url: str | None = None):
        self.vid, self.pid, self.serial = vid, pid, serial
        if url is not None and backend is None:
            # The camera's USB forwarded from another process (``rigd fake trolley``): the pyusb
            # code below runs unchanged on a backend that forwards each transfer.
            from drivers.depthcam.remote import RemoteBackend

            backend = RemoteBackend(url)
        self.url = url
        self.backend = backend
        self.timeout_s = float(timeout_s)
        self.name = name
        self.transfer_size = int(transfer_size)
        self.depth_offset_mm = float(depth_offset_mm)
        self.depth_mm_per_level = float(depth_mm_per_level)
        self._check_mapping(self.depth_offset_mm, self.depth_mm_per_level)
        self.trigger_mode = self._check_mode(trigger_mode)
        self._dev = None
        self._info: P.Info | None = None
        self._strings: dict[str, str] = {}
        self._assembler = P.FrameAssembler()
        self._armed = False
        self._lock = threading.RLock()
        self._half: dict[str, P.Frame] = {}
        self.unpaired = 0  # frames dropped because their partner never arrived
        self.protocol_errors = 0

    # --- helpers ---------------------------------------------------------------------------------
    def _check_mode(self, mode: str) -> str:
        if mode not in P.MODES:
            raise ValueError(f"trigger_mode must be one of {sorted(P.MODES)}, got {mode!r}")
        return mode

    @staticmethod
    def _check_mapping(offset_mm: float, mm_per_level: float) -> None:
        if not np.isfinite(offset_mm) or not np.isfinite(mm_per_level) or mm_per_level <= 0:
            raise ValueError(f"depth mapping needs a finite offset and mm_per_level > 0, got "
                             f"{offset_mm!r}, {mm_per_level!r}")

    def _where(self) -> str:
        s = f"{self.vid:04x}:{self.pid:04x}"
        return s + (f" serial {self.serial}" if self.serial else "")

    def _translate(self, exc: usb.core.USBError, what: str) -> DeviceError:
        if isinstance(exc, usb.core.USBTimeoutError):
            return DeviceTimeout(f"{what}: timed out", device=self.name)
        if exc.errno in _NO_DEVICE or exc.backend_error_code in _NO_DEVICE_CODES:
            return DeviceDisconnected(f"{what}: device {self._where()} is gone ({exc.strerror})", device=self.name)
        if exc.errno == errno.EPIPE or exc.backend_error_code == -9:
            return DeviceRefused(f"{what}: the camera stalled the request", code="STALL", device=self.name)
        if exc.errno in (errno.EACCES, errno.EPERM) or exc.backend_error_code == -3:
            return DeviceRefused(f"{what}: access denied to {self._where()} (udev rule / permissions?)",
                                 code="ACCESS", device=self.name)
        return DeviceError(f"{what}: USB error {exc}", device=self.name)

    def _require(self):
        if self._dev is None:
            raise DeviceDisconnected("not open (call open() or reconnect())", device=self.name)
        return self._dev

    def _ctrl_out(self, req: int, value: int = 0) -> None:
        dev = self._require()
        try:
            dev.ctrl_transfer(P.REQTYPE_VENDOR_OUT, req, value, P.INTERFACE, None,
                              timeout=max(1, int(self.timeout_s * 1000)))
        except usb.core.USBError as exc:
            raise self._translate(exc, P.REQUEST_NAMES.get(req, hex(req))) from None

    # --- Device API ------------------------------------------------------------------------------
    def open(self) -> DepthCamera:
        with self._lock:
            if self._dev is not None:
                return self
            self._dev = self._find()
            try:
                self._setup()
            except BaseException:
                self._dispose()
                raise
            return self

    def _find(self):
        want = self.serial
        problems: list[str] = []

        def match(d) -> bool:
            if want is None:
                return True
            try:
                return d.serial_number == want
            except (usb.core.USBError, ValueError) as exc:
                problems.append(f"could not read a serial number ({exc})")
                return False

        try:
            dev = usb.core.find(idVendor=self.vid, idProduct=self.pid, backend=self.backend, custom_match=match)
        except usb.core.NoBackendError:
            raise DeviceNotFound("no USB backend: install libusb-1.0 (apt-get install libusb-1.0-0)",
                                 device=self.name) from None
        except usb.core.USBError as exc:
            raise self._translate(exc, "find") from None
        if dev is None:
            extra = f"; {problems[0]}" if problems else ""
            raise DeviceNotFound(
                f"no USB device {self._where()}{extra}. Check the cable and power, that `lsusb` lists "
                f"{self.vid:04x}:{self.pid:04x}, and that a udev rule gives this user access "
                f"(see drivers/depthcam/PROTOCOL.md)", device=self.name)
        return dev

    def _setup(self) -> None:
        dev = self._dev
        try:
            try:
                if dev.is_kernel_driver_active(P.INTERFACE):
                    dev.detach_kernel_driver(P.INTERFACE)
            except (NotImplementedError, usb.core.USBError):
                pass
            dev.set_configuration()
            usb.util.claim_interface(dev, P.INTERFACE)
            self._strings = {"manufacturer": dev.manufacturer or "", "product": dev.product or "",
                             "serial": dev.serial_number or ""}
            raw = dev.ctrl_transfer(P.REQTYPE_VENDOR_IN, P.REQ_GET_INFO, 0, P.INTERFACE, P.INFO_SIZE,
                                    timeout=max(1, int(self.timeout_s * 1000)))
        except usb.core.USBError as exc:
            raise self._translate(exc, "open") from None
        except ValueError as exc:  # pyusb: no langid / bad descriptor
            raise DeviceRefused(f"open: bad descriptors ({exc})", device=self.name) from None
        self._info = P.Info.unpack(bytes(raw))
        i = self._info
        if (i.rgb_height, i.rgb_width) != RGB_SHAPE[:2] or (i.depth_height, i.depth_width) != DEPTH_SHAPE:
            raise DeviceRefused(f"camera reports rgb {i.rgb_width}x{i.rgb_height}, depth {i.depth_width}x"
                                f"{i.depth_height}; expected rgb {RGB_SHAPE[1]}x{RGB_SHAPE[0]}, depth "
                                f"{DEPTH_SHAPE[1]}x{DEPTH_SHAPE[0]}", device=self.name)
        if i.depth_format != P.DEPTH_FORMAT_U8_LINEAR:
            raise DeviceRefused(f"unsupported depth format {i.depth_format} (expected "
                                f"{P.DEPTH_FORMAT_U8_LINEAR}: 8-bit linear levels)", device=self.name)

    def identity(self) -> Identity:
        self._require()
        i = self._info
        assert i is not None
        return Identity(kind=self.kind, model=self._strings["product"], serial=self._strings["serial"],
                        firmware=i.firmware,
                        extra={"manufacturer": self._strings["manufacturer"], "vid": f"{self.vid:04x}",
                               "pid": f"{self.pid:04x}", "rgb_shape": list(RGB_SHAPE),
                               "depth_shape": list(DEPTH_SHAPE), "nominal_range_mm": [i.near_mm, i.far_mm],
                               "depth_offset_mm": self.depth_offset_mm,
                               "depth_mm_per_level": self.depth_mm_per_level,
                               "trigger_mode": self.trigger_mode})

    def configure(self, *, trigger_mode: str | None = None, depth_offset_mm: float | None = None,
                  depth_mm_per_level: float | None = None, timeout_s: float | None = None) -> None:
        """Trigger mode ("free" | "software" | "hardware") and the calibrated level -> mm mapping."""
        with self._lock:
            off = self.depth_offset_mm if depth_offset_mm is None else float(depth_offset_mm)
            per = self.depth_mm_per_level if depth_mm_per_level is None else float(depth_mm_per_level)
            self._check_mapping(off, per)
            if timeout_s is not None and not timeout_s > 0:
                raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
            mode = self.trigger_mode if trigger_mode is None else self._check_mode(trigger_mode)
            self.depth_offset_mm, self.depth_mm_per_level = off, per
            if timeout_s is not None:
                self.timeout_s = float(timeout_s)
            if mode != self.trigger_mode:
                self.trigger_mode = mode
                if self._armed:
                    self.disarm()
                    self.arm()

    def arm(self) -> None:
        """Start the stream in the configured trigger mode."""
        with self._lock:
            self._ctrl_out(P.REQ_START_STREAM, P.MODES[self.trigger_mode])
            self._assembler.reset()
            self._half.clear()
            self._armed = True

    def disarm(self) -> None:
        with self._lock:
            self._armed = False
            self._ctrl_out(P.REQ_STOP_STREAM)

    def trigger(self) -> None:
        """Software trigger (trigger_mode="software"): the camera captures one RGB + depth pair."""
        if self.trigger_mode != "software":
            raise DeviceRefused(f"trigger() needs trigger_mode='software' (is {self.trigger_mode!r})",
                                device=self.name)
        self._ctrl_out(P.REQ_SOFT_TRIGGER)

    def grab(self, timeout_s: float | None = None) -> DepthFrame:
        """Read bulk-in until an RGB and a depth frame with the same frame id are complete."""
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        deadline = time.monotonic() + timeout
        with self._lock:
            dev = self._require()
            if not self._armed:
                self.arm()
            while True:
                frame = self._next_frame()
                while frame is None:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise DeviceTimeout(f"no complete frame pair within {timeout:.3g} s", device=self.name)
                    try:
                        data = dev.read(P.EP_BULK_IN, self.transfer_size, timeout=max(1, int(left * 1000)))
                    except usb.core.USBTimeoutError:
                        raise DeviceTimeout(f"no complete frame pair within {timeout:.3g} s (bulk-in "
                                            f"{P.EP_BULK_IN:#04x} timed out)", device=self.name) from None
                    except usb.core.USBError as exc:
                        raise self._translate(exc, "bulk read") from None
                    self._assembler.feed(data)
                    frame = self._next_frame()
                pair = self._pair(frame)
                if pair is not None:
                    return self._to_depth_frame(*pair)

    def _next_frame(self) -> P.Frame | None:
        try:
            return self._assembler.next_frame()
        except ProtocolError as exc:
            self.protocol_errors += 1
            self._half.clear()
            raise ProtocolError(str(exc), offset=None, device=self.name) from None

    def _pair(self, f: P.Frame) -> tuple[P.Frame, P.Frame] | None:
        other_kind = "depth" if f.kind == "rgb" else "rgb"
        other = self._half.get(other_kind)
        if other is not None and other.header.frame_id == f.header.frame_id:
            self._half.clear()
            return (f, other) if f.kind == "rgb" else (other, f)
        if other is not None and other.header.frame_id != f.header.frame_id:
            # Frames are sent rgb then depth; a partner with another id never completes.
            self.unpaired += 1
            del self._half[other_kind]
        if f.kind in self._half:
            self.unpaired += 1
        self._half[f.kind] = f
        return None

    def _to_depth_frame(self, rgb: P.Frame, depth: P.Frame) -> DepthFrame:
        t_host = time.monotonic_ns()
        for fr, shape in ((rgb, RGB_SHAPE), (depth, DEPTH_SHAPE)):
            h = fr.header
            if (h.height, h.width) != shape[:2]:
                raise ProtocolError(f"{fr.kind} frame {h.frame_id} is {h.width}x{h.height}, expected "
                                    f"{shape[1]}x{shape[0]}", device=self.name)
        image = np.frombuffer(rgb.payload, dtype=np.uint8).reshape(RGB_SHAPE).copy()
        levels = np.frombuffer(depth.payload, dtype=np.uint8).reshape(DEPTH_SHAPE).copy()
        return DepthFrame(rgb=image, levels=levels,
                          depth_mm=levels_to_mm(levels, self.depth_offset_mm, self.depth_mm_per_level),
                          frame_id=rgb.header.frame_id, t_device_us=depth.header.t_device_us, t_host_ns=t_host)

    def _reopen(self) -> Callable[[], None]:
        """A reconnect re-arms the camera if it was armed."""
        was_armed = self._armed

        def attempt() -> None:
            self.open()
            if was_armed:
                self.arm()

        return attempt

    def _dispose(self) -> None:
        dev, self._dev = self._dev, None
        if dev is not None:
            try:
                usb.util.release_interface(dev, P.INTERFACE)
            except (usb.core.USBError, ValueError):
                pass
            try:
                usb.util.dispose_resources(dev)
            except usb.core.USBError:
                pass

    def close(self) -> None:
        """Stop the stream and release the device; idempotent, never raises for a vanished device."""
        with self._lock:
            if self._dev is None:
                return
            if self._armed:
                try:
                    self._ctrl_out(P.REQ_STOP_STREAM)
                except DeviceError:
                    pass
            self._armed = False
            self._dispose()

    @property
    def is_open(self) -> bool:
        return self._dev is not None

    def __repr__(self) -> str:
        return f"DepthCamera({self._where()}, name={self.name!r})"
