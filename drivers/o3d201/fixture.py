"""The O3D201 fixture format (what ``record.py`` writes and ``FakeO3D201(fixture=…)`` replays), and its reader.

Fixture = a directory:

- ``meta.json``      format tag, firmware/device type, frame count, what was recorded and how
- ``session.jsonl``  one line per XML-RPC exchange: ``{"seq", "t_s", "method", "params", "reply"}``
                     (or ``"error"`` instead of ``"reply"``)
- ``images.bin``     every byte the camera sent on the image channel, in order (blocks of 13176 bytes)
- ``requests.bin``   every byte the client sent on the image channel (request letters, ``q``)
- ``truth.json``     optional: the scene the frames were rendered from (synthetic fixtures)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.o3d201 import protocol as p

FORMAT = "o3d201-fixture/1"


@dataclass
class Fixture:
    path: Path
    firmware: str = ""
    device_type: str = ""
    frames: list[tuple[np.ndarray, np.ndarray, p.Header, p.Header]] = field(default_factory=list)
    calls: list[dict] = field(default_factory=list)
    truth: dict | None = None
    meta: dict = field(default_factory=dict)

    def source(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Frames replayed in a loop: trigger ``index`` gets recorded frame ``index % n``."""
        dist, amp, _, _ = self.frames[index % len(self.frames)]
        return dist, amp


def load_fixture(path: str | Path) -> Fixture:
    """Read a fixture directory; ProtocolError (with the byte offset in images.bin) if its bytes are bad."""
    d = Path(path)
    if not (d / "images.bin").is_file():
        raise FileNotFoundError(f"{d}: not an O3D201 fixture (no images.bin)")
    meta = json.loads((d / "meta.json").read_text()) if (d / "meta.json").is_file() else {}
    calls = []
    if (d / "session.jsonl").is_file():
        calls = [json.loads(line) for line in (d / "session.jsonl").read_text().splitlines() if line.strip()]
    fx = Fixture(path=d, meta=meta, calls=calls)
    for c in calls:
        if c.get("method") == "MDAXMLConnectCP" and isinstance(c.get("reply"), list) and len(c["reply"]) >= 3:
            fx.firmware, fx.device_type = str(c["reply"][1]), str(c["reply"][2])
    parser = p.ImageStreamParser()
    images = parser.feed((d / "images.bin").read_bytes())
    parser.close()
    pending: p.Image | None = None
    for img in images:
        if img.image_type == p.DISTANCE:
            pending = img
        elif img.image_type == p.AMPLITUDE and pending is not None:
            fx.frames.append((pending.data, img.data, pending.header, img.header))
            pending = None
    if not fx.frames:
        raise p.ProtocolError(f"{d}/images.bin holds no distance+amplitude pair", offset=0)
    if (d / "truth.json").is_file():
        fx.truth = json.loads((d / "truth.json").read_text())
    return fx
