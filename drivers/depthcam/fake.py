"""A fake depth camera that *is* a pyusb backend (``usb.backend.IBackend``), no libusb needed.

Pass it as ``usb.core.find(backend=FakeDepthCamBackend(...))`` (or
``DepthCamera(backend=...)``): pyusb enumerates the device, reads its string
descriptors, and the driver's control and bulk transfers are answered here in
the wire format of ``protocol.py``. Frames come from ``source(index) ->
(rgb (960,1280,3) uint8, levels (235,237) uint8)`` or from a recorded fixture
(``record.py``). Every frame carries its trigger index: ``frame_id = index`` and
``drivers.tagging.encode_u8`` in the top-left corner of the RGB image.

The bulk endpoint is pull-driven: a frame pair is produced when the host
reads and the previous one is used up (free-run), or only after a
``SOFT_TRIGGER`` request / :meth:`fire` (software / hardware trigger). A read
with nothing to send waits up to the host's timeout, then raises
``USBTimeoutError`` exactly like libusb.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import usb.backend
import usb.core

from drivers import tagging
from drivers.contract import InProcessFake
from drivers.depthcam import protocol as P
from drivers.depthcam.fixture import load_recording
from drivers.depthcam.usb_errors import no_device_error, pipe_error, timeout_error

RGB_SHAPE = (960, 1280, 3)
DEPTH_SHAPE = (235, 237)
Source = Callable[[int], tuple[np.ndarray, np.ndarray]]

ZERO_TIMEOUT_CAP_S = 30.0  # libusb treats timeout 0 as "forever"; the fake caps it so nothing hangs


@dataclass
class Faults:
    bad_crc_at_frame: int | None = None  # frame pair whose RGB payload gets one flipped byte
    drop_after_frames: int | None = None  # after N pairs the device vanishes (no-device errors)
    stall_after_frames: int | None = None  # after N pairs bulk reads time out ...
    stall_s: float | None = None  # ... for this long (None: until the stream restarts)
    corrupt_byte_at: int | None = None  # XOR 0xFF at this offset of the first message after START_STREAM
    slow_s: float = 0.0  # extra latency before each frame message
    refuse: set[str] = field(default_factory=set)  # request names answered with a STALL (pipe error)


def level_of(mm: float | np.ndarray, offset_mm: float = 600.0, mm_per_level: float = 0.78125) -> np.ndarray:
    """Grey level that a camera with this mapping sends for ``mm`` (0 = invalid stays reserved)."""
    return np.clip(np.rint((np.asarray(mm, dtype=np.float64) - offset_mm) / mm_per_level), 1, 255).astype(np.uint8)


def planes_truth_mm(near_mm: float = 650.0, far_mm: float = 750.0, invalid_rows: int = 15) -> np.ndarray:
    """Ground-truth depth of the synthetic scene: left half ``near_mm``, right half ``far_mm``,
    bottom ``invalid_rows`` rows without depth (NaN)."""
    mm = np.full(DEPTH_SHAPE, far_mm, dtype=np.float64)
    mm[:, : DEPTH_SHAPE[1] // 2] = near_mm
    mm[DEPTH_SHAPE[0] - invalid_rows:, :] = np.nan
    return mm


def planes_source(near_mm: float = 650.0, far_mm: float = 750.0, offset_mm: float = 600.0,
                  mm_per_level: float = 0.78125, invalid_rows: int = 15) -> Source:
    """A scene of known depth: two planes, seen by a camera whose level mapping is given."""
    truth = planes_truth_mm(near_mm, far_mm, invalid_rows)
    levels = np.where(np.isnan(truth), 0, level_of(np.nan_to_num(truth, nan=offset_mm + 1), offset_mm,
                                                    mm_per_level)).astype(np.uint8)
    rgb = np.empty(RGB_SHAPE, dtype=np.uint8)
    rgb[:, : RGB_SHAPE[1] // 2] = (60, 150, 50)  # near plane: leaf green
    rgb[:, RGB_SHAPE[1] // 2:] = (140, 100, 70)  # far plane: soil brown

    def source(index: int) -> tuple[np.ndarray, np.ndarray]:
        return rgb.copy(), levels.copy()

    return source


# --- descriptors (every field pyusb copies) ---------------------------------------------------

def _device_descriptor(vid: int, pid: int, address: int) -> SimpleNamespace:
    return SimpleNamespace(bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0,
                           bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=vid, idProduct=pid, bcdDevice=0x0100,
                           iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1,
                           address=address, bus=1, port_number=1, port_numbers=(1,), speed=3)


_CONFIG = dict(bLength=9, bDescriptorType=2, wTotalLength=9 + 9 + 7, bNumInterfaces=1, bConfigurationValue=1,
               iConfiguration=0, bmAttributes=0x80, bMaxPower=250)
_INTERFACE = dict(bLength=9, bDescriptorType=4, bInterfaceNumber=P.INTERFACE, bAlternateSetting=0,
                  bNumEndpoints=1, bInterfaceClass=0xFF, bInterfaceSubClass=0, bInterfaceProtocol=0, iInterface=0)
_ENDPOINT = dict(bLength=7, bDescriptorType=5, bEndpointAddress=P.EP_BULK_IN, bmAttributes=2,
                 wMaxPacketSize=P.MAX_PACKET, bInterval=0, bRefresh=0, bSynchAddress=0)


def _raw_device_descriptor(d: SimpleNamespace) -> bytes:
    return struct.pack("<BBHBBBBHHHBBBB", 18, 1, d.bcdUSB, d.bDeviceClass, d.bDeviceSubClass, d.bDeviceProtocol,
                       d.bMaxPacketSize0, d.idVendor, d.idProduct, d.bcdDevice, 1, 2, 3, 1)


def _raw_config_descriptor() -> bytes:
    c, e = _CONFIG, _ENDPOINT
    return (struct.pack("<BBHBBBBB", 9, 2, c["wTotalLength"], 1, 1, 0, c["bmAttributes"], c["bMaxPower"])
            + struct.pack("<BBBBBBBBB", 9, 4, 0, 0, 1, 0xFF, 0, 0, 0)
            + struct.pack("<BBBBHB", 7, 5, e["bEndpointAddress"], 2, e["wMaxPacketSize"], 0))


class _Handle:
    def __init__(self, generation: int):
        self.generation = generation


@dataclass
class _DevRef:
    generation: int


class FakeDepthCamBackend(InProcessFake, usb.backend.IBackend):
    """See the module docstring. Knobs: ``faults``; :meth:`unplug`, :meth:`replug`, :meth:`fire`."""

    def __init__(self, source: Source | None = None, fixture: str | None = None, faults: Faults | None = None, *,
                 vid: int = P.DEFAULT_VID, pid: int = P.DEFAULT_PID, serial: str = "FM810-SIM-0001",
                 manufacturer: str = "Percipio (simulated)", product: str = "FM810-HD (simulated)",
                 firmware: tuple[int, int, int] = (1, 4, 2), max_transfer: int = 256 * 1024, rig: int = 0):
        super().__init__()
        self.faults = faults or Faults()
        self.vid, self.pid = vid, pid
        self.strings = {1: manufacturer, 2: product, 3: serial}
        self.max_transfer = max_transfer
        self.rig = rig
        self.info = P.Info(firmware[0], firmware[1], firmware[2], P.DEPTH_FORMAT_U8_LINEAR, RGB_SHAPE[1],
                           RGB_SHAPE[0], DEPTH_SHAPE[1], DEPTH_SHAPE[0], 600, 800, max_transfer)
        self._replay = None
        if fixture is not None:
            self._replay = load_recording(fixture)
            d = self._replay.device
            self.vid, self.pid = d["idVendor"], d["idProduct"]
        self.source = source if (source is not None or fixture is not None) else planes_source()
        self._cond = threading.Condition()
        self._present = True
        self._generation = 1
        self._configuration = 0
        self._streaming = False
        self._mode = P.MODE_FREE
        self._pending_triggers = 0
        self._queue: deque[bytes] = deque()  # transfers of the message being sent
        self._message_starts: deque[bool] = deque()  # parallel: does this transfer start a message
        self._corrupt_next = False
        self._stall_until: float | None = None
        self._slow_ready_at: float | None = None
        self._t0 = time.monotonic()
        self.index = 0  # next trigger/frame index
        self.pairs_served = 0
        self.control_log: list[tuple[str, int]] = []  # (request name, wValue), for tests and `rigd fake`

    # --- knobs ---------------------------------------------------------------------------------
    # In process (``InProcessFake``); ``drivers.depthcam.remote.BackendServer`` serves it on a socket.
    def endpoint(self) -> dict[str, object]:
        """``DepthCamera`` keyword arguments that put this fake behind it (in process)."""
        return {"backend": self}

    def unplug(self) -> None:
        with self._cond:
            self._present = False
            self._streaming = False
            self._queue.clear()
            self._message_starts.clear()
            self._cond.notify_all()

    def replug(self) -> None:
        """The device comes back (new address, old handles stay dead); drop/stall faults are cleared."""
        with self._cond:
            self._present = True
            self._generation += 1
            self._configuration = 0
            self.faults.drop_after_frames = None
            self.faults.stall_after_frames = None
            self._stall_until = None
            self._cond.notify_all()

    def fire(self) -> None:
        """An edge on the external trigger input (hardware trigger mode)."""
        with self._cond:
            if self._streaming and self._mode == P.MODE_HARDWARE:
                self._pending_triggers += 1
                self._cond.notify_all()

    # --- enumeration and descriptors -------------------------------------------------------------
    def enumerate_devices(self):
        with self._cond:
            if self._present:
                yield _DevRef(self._generation)

    def get_parent(self, dev):
        return None

    def get_device_descriptor(self, dev):
        if self._replay is not None:
            return SimpleNamespace(**{**self._replay.device, "address": dev.generation + 1})
        return _device_descriptor(self.vid, self.pid, dev.generation + 1)

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError("configuration index out of range")
        return SimpleNamespace(**_CONFIG, extra_descriptors=[])

    def get_interface_descriptor(self, dev, intf, alt, config):
        if config != 0 or intf != 0 or alt != 0:
            raise IndexError("interface/alternate setting index out of range")
        return SimpleNamespace(**_INTERFACE, extra_descriptors=[])

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if config != 0 or intf != 0 or alt != 0 or ep != 0:
            raise IndexError("endpoint index out of range")
        return SimpleNamespace(**_ENDPOINT, extra_descriptors=[])

    # --- handle-level ----------------------------------------------------------------------------
    def _check(self, handle: _Handle) -> None:
        if not self._present or handle.generation != self._generation:
            raise no_device_error()

    def open_device(self, dev):
        with self._cond:
            if not self._present or dev.generation != self._generation:
                raise no_device_error()
            return _Handle(dev.generation)

    def close_device(self, dev_handle):
        pass

    def set_configuration(self, dev_handle, config_value):
        with self._cond:
            self._check(dev_handle)
            if config_value not in (0, 1):
                raise pipe_error()
            self._configuration = config_value

    def get_configuration(self, dev_handle):
        with self._cond:
            self._check(dev_handle)
            return self._configuration

    def set_interface_altsetting(self, dev_handle, intf, altsetting):
        with self._cond:
            self._check(dev_handle)
            if intf != 0 or altsetting != 0:
                raise pipe_error()

    def claim_interface(self, dev_handle, intf):
        with self._cond:
            self._check(dev_handle)

    def release_interface(self, dev_handle, intf):
        with self._cond:
            self._check(dev_handle)

    def clear_halt(self, dev_handle, ep):
        with self._cond:
            self._check(dev_handle)

    def reset_device(self, dev_handle):
        with self._cond:
            self._check(dev_handle)

    def is_kernel_driver_active(self, dev_handle, intf):
        return False

    def detach_kernel_driver(self, dev_handle, intf):
        pass

    def attach_kernel_driver(self, dev_handle, intf):
        pass

    # --- control transfers -----------------------------------------------------------------------
    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        with self._cond:
            self._check(dev_handle)
            is_in = bool(bmRequestType & 0x80)
            if (bmRequestType & 0x60) == 0x00:
                name = "GET_DESCRIPTOR" if bRequest == 6 else f"STANDARD_{bRequest}"
            else:
                name = P.REQUEST_NAMES.get(bRequest, f"VENDOR_{bRequest:#04x}")
            self.control_log.append((name, wValue))
            if name in self.faults.refuse:
                raise pipe_error()
            if self._replay is not None and is_in:
                reply = self._replay.control_reply(bmRequestType, bRequest, wValue, wIndex)
            elif is_in:
                reply = self._control_in(bmRequestType, bRequest, wValue, wIndex)
            else:
                self._control_out(bmRequestType, bRequest, wValue)
                return len(data)
            n = min(len(reply), len(data))
            data[:n] = type(data)("B", reply[:n])
            return n

    def _control_in(self, rt: int, req: int, wValue: int, wIndex: int) -> bytes:
        if rt == 0x80 and req == 6:  # GET_DESCRIPTOR
            dtype, idx = wValue >> 8, wValue & 0xFF
            if dtype == 1:
                return _raw_device_descriptor(_device_descriptor(self.vid, self.pid, 0))
            if dtype == 2 and idx == 0:
                return _raw_config_descriptor()
            if dtype == 3 and idx == 0:
                return P.langid_descriptor()
            if dtype == 3 and idx in self.strings:
                return P.string_descriptor(self.strings[idx])
            raise pipe_error()
        if rt == P.REQTYPE_VENDOR_IN and req == P.REQ_GET_INFO:
            return self.info.pack()
        raise pipe_error()

    def _control_out(self, rt: int, req: int, wValue: int) -> None:
        if rt != P.REQTYPE_VENDOR_OUT:
            raise pipe_error()
        if req == P.REQ_START_STREAM:
            if wValue not in P.MODES.values():
                raise pipe_error()
            self._streaming, self._mode = True, wValue
            self._pending_triggers = 0
            self._queue.clear()
            self._message_starts.clear()
            self._corrupt_next = self.faults.corrupt_byte_at is not None
            self._stall_until = None
        elif req == P.REQ_STOP_STREAM:
            self._streaming = False
            self._queue.clear()
            self._message_starts.clear()
        elif req == P.REQ_SOFT_TRIGGER:
            if not self._streaming or self._mode != P.MODE_SOFTWARE:
                raise pipe_error()
            self._pending_triggers += 1
        else:
            raise pipe_error()
        self._cond.notify_all()

    # --- bulk ------------------------------------------------------------------------------------
    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        raise pipe_error()  # the camera has no bulk-out endpoint

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        deadline = time.monotonic() + (timeout / 1000.0 if timeout else ZERO_TIMEOUT_CAP_S)
        with self._cond:
            self._check(dev_handle)
            if ep != P.EP_BULK_IN:
                raise pipe_error()
            while not self._queue:
                self._wait_for_pair(deadline)
            if self._message_starts[0] and self.faults.slow_s:
                if self._slow_ready_at is None:
                    self._slow_ready_at = time.monotonic() + self.faults.slow_s
                self._wait_until(min(self._slow_ready_at, deadline), dev_handle)
                if time.monotonic() < self._slow_ready_at:
                    raise timeout_error()  # the message stays queued for the next read
                self._slow_ready_at = None
            chunk = self._queue.popleft()
            self._message_starts.popleft()
            if len(chunk) > len(buff):
                self._queue.appendleft(chunk[len(buff):])
                self._message_starts.appendleft(False)
                chunk = chunk[:len(buff)]
            memoryview(buff).cast("B")[:len(chunk)] = chunk
            return len(chunk)

    def _wait_until(self, t: float, handle: _Handle) -> None:
        while (left := t - time.monotonic()) > 0:
            self._cond.wait(left)
            self._check(handle)

    def _wait_for_pair(self, deadline: float) -> None:
        """Produce the next frame pair into the queue, or raise (timeout / no device)."""
        f = self.faults
        while True:
            if not self._present:
                raise no_device_error()
            if self._streaming:
                if f.drop_after_frames is not None and self.pairs_served >= f.drop_after_frames:
                    self._present = False
                    self._streaming = False
                    raise no_device_error()
                stalled = f.stall_after_frames is not None and self.pairs_served >= f.stall_after_frames
                if stalled and f.stall_s is not None:
                    if self._stall_until is None:
                        self._stall_until = time.monotonic() + f.stall_s
                    if time.monotonic() >= self._stall_until:
                        f.stall_after_frames, self._stall_until, stalled = None, None, False
                if not stalled and (self._mode == P.MODE_FREE or self._pending_triggers > 0):
                    if self._mode != P.MODE_FREE:
                        self._pending_triggers -= 1
                    self._enqueue_pair()
                    return
            left = deadline - time.monotonic()
            if left <= 0:
                raise timeout_error()
            wake = left if self._stall_until is None else min(left, max(self._stall_until - time.monotonic(), 0))
            self._cond.wait(wake)

    def _messages_for(self, index: int) -> list[bytes]:
        if self._replay is not None:
            return self._replay.pair(index)
        rgb, levels = self.source(index)
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        levels = np.ascontiguousarray(levels, dtype=np.uint8)
        if rgb.shape != RGB_SHAPE or levels.shape != DEPTH_SHAPE:
            raise ValueError(f"source gave rgb {rgb.shape} and levels {levels.shape}, "
                             f"expected {RGB_SHAPE} and {DEPTH_SHAPE}")
        rgb = tagging.encode_u8(rgb.copy(), index, self.rig)
        t_us = int((time.monotonic() - self._t0) * 1e6)
        return [P.encode_frame(P.FMT_RGB888, index, t_us, RGB_SHAPE[1], RGB_SHAPE[0], rgb.tobytes()),
                P.encode_frame(P.FMT_DEPTH_U8, index, t_us, DEPTH_SHAPE[1], DEPTH_SHAPE[0], levels.tobytes())]

    def _enqueue_pair(self) -> None:
        msgs = [bytearray(m) for m in self._messages_for(self.index)]
        if self.faults.bad_crc_at_frame == self.pairs_served:
            msgs[0][P.HEADER_SIZE + (len(msgs[0]) - P.HEADER_SIZE) // 2] ^= 0xFF  # a payload byte
        if self._corrupt_next:
            off = self.faults.corrupt_byte_at
            if off is not None and off < len(msgs[0]):
                msgs[0][off] ^= 0xFF
            self._corrupt_next = False
        for m in msgs:
            for k, t in enumerate(P.split_transfers(bytes(m), self.max_transfer)):
                self._queue.append(t)
                self._message_starts.append(k == 0)
        self.index += 1
        self.pairs_served += 1

    def __repr__(self) -> str:
        return f"FakeDepthCamBackend({self.vid:04x}:{self.pid:04x}, serial={self.strings[3]!r})"
