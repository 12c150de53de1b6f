"""Record a depth camera's USB traffic to a fixture file (format: ``drivers.depthcam.fixture``).

``RecordingBackend(inner)`` wraps any pyusb backend (libusb for a real camera,
or the fake) and logs the device descriptor, every control transfer and every
bulk-in transfer; ``save(path)`` writes the ``.npz`` fixture.

Command line (see ``fixtures/depthcam/README.md``)::

    python -m drivers.depthcam.record synthetic fixtures/depthcam/planes.npz --frames 2
    python -m drivers.depthcam.record device OUT.npz --vid 0x04b4 --pid 0x1003 --frames 2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import usb.backend
import usb.core

from drivers.depthcam import protocol as P
from drivers.depthcam.fixture import (DEVICE_FIELDS, FORMAT, Recording, load_recording,  # noqa: F401 - re-exported
                                      save_recording, split_messages)


class RecordingBackend(usb.backend.IBackend):
    """Pass-through pyusb backend that logs what the camera said."""

    def __init__(self, inner: usb.backend.IBackend):
        super().__init__()
        self.inner = inner
        self.device: dict | None = None
        self.control: list[dict] = []
        self.bulk: list[bytes] = []

    def __getattribute__(self, name):
        # Every IBackend method not overridden below goes straight to the wrapped backend.
        if name in _PASS_THROUGH:
            return getattr(object.__getattribute__(self, "inner"), name)
        return object.__getattribute__(self, name)

    def get_device_descriptor(self, dev):
        d = self.inner.get_device_descriptor(dev)
        if self.device is None:
            self.device = {k: (list(v) if isinstance(v, tuple) else v)
                           for k in DEVICE_FIELDS for v in [getattr(d, k, None)]}
        return d

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        entry = {"bmRequestType": bmRequestType, "bRequest": bRequest, "wValue": wValue, "wIndex": wIndex,
                 "reply": None, "error": None}
        try:
            n = self.inner.ctrl_transfer(dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout)
        except usb.core.USBError as exc:
            entry["error"] = {"errno": exc.errno, "code": exc.backend_error_code, "message": exc.strerror,
                              "timeout": isinstance(exc, usb.core.USBTimeoutError)}
            self.control.append(entry)
            raise
        if bmRequestType & 0x80:
            entry["reply"] = bytes(data[:n]).hex()
        else:
            entry["data"] = bytes(data).hex()
        self.control.append(entry)
        return n

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        n = self.inner.bulk_read(dev_handle, ep, intf, buff, timeout)
        self.bulk.append(bytes(memoryview(buff).cast("B")[:n]))
        return n

    def save(self, path: str | Path, truth: dict[str, np.ndarray] | None = None, note: str = "") -> Path:
        return save_recording(path, Recording(device=self.device or {}, control=self.control, bulk=self.bulk,
                                              truth=dict(truth or {}), note=note))


_PASS_THROUGH = {"enumerate_devices", "get_parent", "get_configuration_descriptor", "get_interface_descriptor",
                 "get_endpoint_descriptor", "open_device", "close_device", "set_configuration",
                 "get_configuration", "set_interface_altsetting", "claim_interface", "release_interface",
                 "bulk_write", "intr_write", "intr_read", "iso_write", "iso_read", "clear_halt", "reset_device",
                 "is_kernel_driver_active", "detach_kernel_driver", "attach_kernel_driver"}


def record(backend: usb.backend.IBackend, path: str | Path, frames: int, *, vid: int = P.DEFAULT_VID,
           pid: int = P.DEFAULT_PID, truth: dict[str, np.ndarray] | None = None, note: str = "",
           timeout_s: float = 5.0) -> Path:
    """Open the camera through a recording wrapper, grab ``frames`` pairs, save the traffic."""
    from drivers.depthcam.device import DepthCamera

    rec = RecordingBackend(backend)
    with DepthCamera(vid=vid, pid=pid, backend=rec, timeout_s=timeout_s) as cam:
        cam.identity()
        for _ in range(frames):
            cam.grab()
    return rec.save(path, truth=truth, note=note)


def record_synthetic(path: str | Path, frames: int = 2, near_mm: float = 650.0, far_mm: float = 750.0) -> Path:
    """The fixture in ``fixtures/depthcam/``: the fake fed with two planes of known depth."""
    from drivers.depthcam.fake import FakeDepthCamBackend, planes_source, planes_truth_mm

    be = FakeDepthCamBackend(source=planes_source(near_mm, far_mm))
    truth = {"depth_mm": np.stack([planes_truth_mm(near_mm, far_mm)] * frames).astype(np.float32),
             "index": np.arange(frames), "mapping": np.array([600.0, 0.78125])}
    return record(be, path, frames, truth=truth,
                  note=f"synthetic: planes at {near_mm} and {far_mm} mm, default mapping 600 mm + 0.78125 mm/level")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.depthcam.record", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("synthetic", help="record the fake camera looking at two planes of known depth")
    s.add_argument("out")
    s.add_argument("--frames", type=int, default=2)
    s.add_argument("--near-mm", type=float, default=650.0)
    s.add_argument("--far-mm", type=float, default=750.0)
    d = sub.add_parser("device", help="record a real camera through libusb")
    d.add_argument("out")
    d.add_argument("--vid", type=lambda x: int(x, 0), default=P.DEFAULT_VID)
    d.add_argument("--pid", type=lambda x: int(x, 0), default=P.DEFAULT_PID)
    d.add_argument("--frames", type=int, default=2)
    a = ap.parse_args(argv)
    from drivers.errors import DeviceError

    try:
        if a.what == "synthetic":
            out = record_synthetic(a.out, a.frames, a.near_mm, a.far_mm)
        else:
            import usb.backend.libusb1 as libusb1

            be = libusb1.get_backend()
            if be is None:
                print("error: libusb-1.0 not found (apt-get install libusb-1.0-0)", file=sys.stderr)
                return 1
            out = record(be, a.out, a.frames, vid=a.vid, pid=a.pid, note="recorded from a real device")
    except DeviceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out} ({out.stat().st_size} bytes)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
