"""A whole fake trolley for the daemon's end-to-end tests: real drivers over real transports to the fakes.

- controller: ``FakeController`` on a pty, driven by ``TriggerController`` (pyserial);
- four ``FakeO3D201`` on loopback TCP (XML-RPC + image server), driven by ``O3D201Camera``;
- four colour cameras: ``ColourCamera`` over ``FakeCaptureFactory`` (the cv2.VideoCapture interface);
- optionally the depth camera: ``DepthCamera`` over a ``FakeDepthCamBackend`` pyusb backend.

Not a pytest module (no tests here); the demo builds its own trolley on the same pieces.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.colour.fake import FakeCaptureFactory
from drivers.depthcam.fake import FakeDepthCamBackend
from drivers.o3d201.fake import FakeO3D201
from drivers.trigger.fake import FakeController
from rigd.config import parse_config
from rigd.daemon.rigs import DeviceSpec, default_factory

TICKS_PER_MM = 4.0


@dataclass
class Trolley:
    controller: FakeController
    tofs: list[FakeO3D201]
    colours: list[FakeCaptureFactory]
    depth: FakeDepthCamBackend | None
    cfg: Any
    tmp: Path
    extra: dict[str, Any] = field(default_factory=dict)

    def factory(self, spec: DeviceSpec):
        if spec.kind == "colour":
            return default_factory(spec, capture_factory=self.colours[spec.rig_index])
        if spec.kind == "depthcam":
            return default_factory(spec, backend=self.depth)
        return default_factory(spec)

    def stop(self) -> None:
        for f in self.tofs:
            f.stop()
        self.controller.stop()


def config_dict(tmp: Path, controller_port: str, tofs: list[FakeO3D201], *, mode: str = "time",
                interval_s: float = 0.1, interval_mm: float = 25.0, depthcam: bool = False,
                frame_deadline_s: float = 0.5, queue_size: int = 64, time_clock: str = "host") -> dict:
    freqs = [(0, 0), (1, 0), (2, 0), (0, 1)]  # rig3 shares 23 MHz with rig0, staggered into slot 1
    rigs = []
    for i, f in enumerate(tofs):
        rigs.append({"name": f"rig{i}", "height_cm": 35 + 75 * i,
                     "colour": {"device": f"/dev/video{2 * i}"},
                     "tof": {"host": "127.0.0.1", "xmlrpc_port": f.xmlrpc_port, "data_port": f.data_port,
                             "modulation_frequency": freqs[i][0], "exposure_slot": freqs[i][1], "timeout_s": 1.0},
                     "flash": {"channel": i, "pulse_us": 500}})
    trig = ({"mode": "time", "interval_s": interval_s, "clock": time_clock} if mode == "time"
            else {"mode": "distance", "interval_mm": interval_mm, "ticks_per_mm": TICKS_PER_MM})
    d = {"rigs": rigs, "trigger": trig,
         "controller": {"port": controller_port, "timeout_s": 0.3},
         "storage": {"directory": str(tmp / "sessions"), "min_free_mb": 1, "queue_size": queue_size},
         "control": {"socket": str(tmp / "rigd.sock"), "group": None},
         "capture": {"frame_deadline_s": frame_deadline_s, "reconnect_max_s": 0.5}}
    if depthcam:
        d["depthcam"] = {"timeout_s": 1.0}
    return d


def build(tmp: Path, *, speed_mm_s: float = 500.0, depthcam: bool = False, **cfg_kw) -> Trolley:
    ctl = FakeController(speed_mm_s=speed_mm_s, ticks_per_mm=TICKS_PER_MM)
    port = ctl.start()
    tofs = [FakeO3D201(rig=i).start() for i in range(4)]
    colours = [FakeCaptureFactory(rig=i) for i in range(4)]
    depth = FakeDepthCamBackend() if depthcam else None
    cfg = parse_config(config_dict(tmp, port, tofs, depthcam=depthcam, **cfg_kw))
    return Trolley(ctl, tofs, colours, depth, cfg, tmp)


def wait_until(pred, timeout_s: float, what: str, poll_s: float = 0.02):
    """Poll a condition (status over the socket, file contents) until true; fail with ``what`` on timeout."""
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        last = pred()
        if last:
            return last
        time.sleep(poll_s)  # polling interval of a condition wait, not a synchronisation sleep
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} (last: {last!r})")
