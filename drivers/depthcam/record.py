"""Record a depth camera's USB traffic to a fixture file, and load it back for the fake to replay.

``RecordingBackend(inner)`` wraps any pyusb backend (libusb for a real camera,
or the fake) and logs the device descriptor, every control transfer and every
bulk-in transfer. ``save(path)`` writes one ``.npz`` (``np.savez_compressed``):

- ``meta``: UTF-8 JSON as uint8 — ``{"format": "rigd-depthcam-recording",
  "version": 1, "device": {descriptor fields}, "control": [{"bmRequestType",
  "bRequest", "wValue", "wIndex", "reply": hex | null, "error": {...} | null}],
  "note": str}``
- ``bulk``: all bulk-in bytes, concatenated (uint8); ``bulk_lengths``: one
  length per transfer (int64), so the original chunking is kept;
- ``truth_*``: optional ground truth (e.g. ``truth_depth_mm`` (n,235,237),
  ``truth_index`` (n,)) travelling with the fixture.

Command line (see ``fixtures/depthcam/README.md``)::

    python -m drivers.depthcam.record synthetic fixtures/depthcam/planes.npz --frames 2
    python -m drivers.depthcam.record device OUT.npz --vid 0x04b4 --pid 0x1003 --frames 2
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import usb.backend
import usb.core

from drivers.depthcam import protocol as P

FORMAT = "rigd-depthcam-recording"
_DEVICE_FIELDS = ("bLength", "bDescriptorType", "bcdUSB", "bDeviceClass", "bDeviceSubClass", "bDeviceProtocol",
                  "bMaxPacketSize0", "idVendor", "idProduct", "bcdDevice", "iManufacturer", "iProduct",
                  "iSerialNumber", "bNumConfigurations", "address", "bus", "port_number", "port_numbers", "speed")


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
                           for k in _DEVICE_FIELDS for v in [getattr(d, k, None)]}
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
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": 1, "device": self.device, "control": self.control, "note": note}
        arrays = {f"truth_{k}": np.asarray(v) for k, v in (truth or {}).items()}
        bulk = np.frombuffer(b"".join(self.bulk), dtype=np.uint8)
        np.savez_compressed(path, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), bulk=bulk,
                            bulk_lengths=np.array([len(b) for b in self.bulk], dtype=np.int64), **arrays)
        return path


_PASS_THROUGH = {"enumerate_devices", "get_parent", "get_configuration_descriptor", "get_interface_descriptor",
                 "get_endpoint_descriptor", "open_device", "close_device", "set_configuration",
                 "get_configuration", "set_interface_altsetting", "claim_interface", "release_interface",
                 "bulk_write", "intr_write", "intr_read", "iso_write", "iso_read", "clear_halt", "reset_device",
                 "is_kernel_driver_active", "detach_kernel_driver", "attach_kernel_driver"}


def split_messages(stream: bytes) -> list[bytes]:
    """Cut a bulk-in byte stream at its frame headers; bytes that do not parse stay with the message
    before them, so a replay serves them verbatim."""
    out: list[bytes] = []
    pos = 0
    while pos < len(stream):
        try:
            h = P.parse_header(stream[pos:pos + P.HEADER_SIZE], pos)
            end = min(len(stream), pos + P.HEADER_SIZE + h.payload_size)
        except Exception:  # noqa: BLE001 - ProtocolError: junk, glue it to the previous message
            nxt = stream.find(P.FRAME_MAGIC, pos + 1)
            end = len(stream) if nxt < 0 else nxt
            if out:
                out[-1] += stream[pos:end]
                pos = end
                continue
        out.append(stream[pos:end])
        pos = end
    return out


@dataclass
class Recording:
    device: dict
    control: list[dict]
    bulk: list[bytes]
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    note: str = ""

    def __post_init__(self) -> None:
        msgs = split_messages(b"".join(self.bulk))
        self.messages = msgs
        self.n_pairs = len(msgs) // 2
        self._replies: dict[tuple[int, int, int, int], dict] = {}
        for c in self.control:
            if c["bmRequestType"] & 0x80:
                self._replies[(c["bmRequestType"], c["bRequest"], c["wValue"], c["wIndex"])] = c

    def control_reply(self, bmRequestType: int, bRequest: int, wValue: int, wIndex: int) -> bytes:
        from drivers.depthcam.fake import pipe_error

        c = self._replies.get((bmRequestType, bRequest, wValue, wIndex))
        if c is None:
            raise pipe_error()  # the camera was never asked this: answer as a device would, with a STALL
        if c["error"]:
            e = c["error"]
            cls = usb.core.USBTimeoutError if e.get("timeout") else usb.core.USBError
            raise cls(e["message"], e["code"], e["errno"])
        return bytes.fromhex(c["reply"])

    def pair(self, index: int) -> list[bytes]:
        """The two messages (rgb, depth) of recorded pair ``index`` (looping over the recording)."""
        if self.n_pairs == 0:
            raise ValueError("the recording holds no complete frame pair")
        k = index % self.n_pairs
        return [self.messages[2 * k], self.messages[2 * k + 1]]


def load_recording(path: str | Path) -> Recording:
    path = Path(path)
    with np.load(path) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path}: not a depthcam recording (format {meta.get('format')!r})")
        data = z["bulk"].tobytes()
        lengths = z["bulk_lengths"]
        truth = {k[len("truth_"):]: z[k] for k in z.files if k.startswith("truth_")}
    bulk, pos = [], 0
    for n in lengths:
        bulk.append(data[pos:pos + int(n)])
        pos += int(n)
    dev = dict(meta["device"])
    dev["port_numbers"] = tuple(dev.get("port_numbers") or ())
    return Recording(device=dev, control=meta["control"], bulk=bulk, truth=truth, note=meta.get("note", ""))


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
