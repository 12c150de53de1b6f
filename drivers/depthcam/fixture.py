"""The depth-camera fixture format (a recording of its USB traffic), its reader and its writer.

One ``.npz`` (``np.savez_compressed``):

- ``meta``: UTF-8 JSON as uint8 — ``{"format": "rigd-depthcam-recording",
  "version": 1, "device": {descriptor fields}, "control": [{"bmRequestType",
  "bRequest", "wValue", "wIndex", "reply": hex | null, "error": {...} | null}],
  "note": str}``
- ``bulk``: all bulk-in bytes, concatenated (uint8); ``bulk_lengths``: one
  length per transfer (int64), so the original chunking is kept;
- ``truth_*``: optional ground truth (e.g. ``truth_depth_mm`` (n,235,237),
  ``truth_index`` (n,)) travelling with the fixture.

``drivers.depthcam.record`` writes one; ``FakeDepthCamBackend(fixture=…)`` replays it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import usb.core

from drivers.depthcam import protocol as P
from drivers.depthcam.usb_errors import pipe_error

FORMAT = "rigd-depthcam-recording"
DEVICE_FIELDS = ("bLength", "bDescriptorType", "bcdUSB", "bDeviceClass", "bDeviceSubClass", "bDeviceProtocol",
                  "bMaxPacketSize0", "idVendor", "idProduct", "bcdDevice", "iManufacturer", "iProduct",
                  "iSerialNumber", "bNumConfigurations", "address", "bus", "port_number", "port_numbers", "speed")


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


def save_recording(path: str | Path, rec: Recording) -> Path:
    """Write ``rec`` in the format above (parent directories created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "version": 1, "device": rec.device, "control": rec.control, "note": rec.note}
    arrays = {f"truth_{k}": np.asarray(v) for k, v in rec.truth.items()}
    bulk = np.frombuffer(b"".join(rec.bulk), dtype=np.uint8)
    np.savez_compressed(path, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), bulk=bulk,
                        bulk_lengths=np.array([len(b) for b in rec.bulk], dtype=np.int64), **arrays)
    return path
