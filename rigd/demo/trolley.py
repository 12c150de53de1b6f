"""The fake trolley: one controller on a pty, four O3D201s on loopback TCP, four colour
cameras behind the OpenCV capture interface and a pyusb depth-camera backend — all fed
from a :class:`~rigd.demo.bank.FrameBank` — plus the `TrolleyConfig` that points the
real drivers at them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.colour.fake import FakeCaptureFactory
from drivers.depthcam.fake import FakeDepthCamBackend
from drivers.o3d201.fake import FakeO3D201
from drivers.trigger.fake import FakeController
from rigd.config import TrolleyConfig, parse_config
from rigd.daemon.rigs import DeviceSpec, default_factory
from rigd.demo.bank import FrameBank

TICKS_PER_MM = 4.0
# (modulation frequency, exposure slot) per rig: three frequencies, the fourth rig staggered.
TOF_CHANNELS = [(0, 0), (1, 0), (2, 0), (0, 1)]


@dataclass
class FakeTrolley:
    bank: FrameBank
    workdir: Path
    speed_mm_s: float = 250.0
    interval_mm: float = 50.0
    depthcam: bool = True
    queue_size: int = 64
    # None = distance mode every interval_mm; or e.g. {"mode": "time", "interval_s": 0.1}
    trigger: dict[str, Any] | None = None
    controller: FakeController | None = None
    tofs: list[FakeO3D201] = field(default_factory=list)
    colours: list[FakeCaptureFactory] = field(default_factory=list)
    depth: FakeDepthCamBackend | None = None
    cfg: TrolleyConfig | None = None

    def start(self) -> "FakeTrolley":
        n = len(self.bank.rig_names)
        self.controller = FakeController(speed_mm_s=self.speed_mm_s, ticks_per_mm=TICKS_PER_MM)
        port = self.controller.start()
        self.tofs = [FakeO3D201(source=self.bank.tof_source(i), rig=i).start() for i in range(n)]
        self.colours = [FakeCaptureFactory(source=self.bank.colour_source(i), rig=i) for i in range(n)]
        self.depth = FakeDepthCamBackend(source=self.bank.depth_source()) if self.depthcam else None
        self.cfg = parse_config(self.config_dict(port), source="demo trolley")
        return self

    def config_dict(self, controller_port: str) -> dict[str, Any]:
        rigs = []
        for i, (rp, tof) in enumerate(zip(self.bank.trolley.rigs, self.tofs)):
            freq, slot = TOF_CHANNELS[i % len(TOF_CHANNELS)]
            rigs.append({
                "name": rp.name, "height_cm": rp.height_cm,
                "colour": {"device": f"/dev/video{2 * i}"},
                "tof": {"host": "127.0.0.1", "xmlrpc_port": tof.xmlrpc_port, "data_port": tof.data_port,
                        "modulation_frequency": freq, "exposure_slot": slot, "timeout_s": 2.0},
                "flash": {"channel": i, "pulse_us": 500},
            })
        d: dict[str, Any] = {
            "trolley": "spy-see (simulated)",
            "rigs": rigs,
            "controller": {"port": controller_port, "timeout_s": 1.0},
            "trigger": self.trigger or {"mode": "distance", "interval_mm": self.interval_mm,
                                        "ticks_per_mm": TICKS_PER_MM},
            "storage": {"directory": str(self.workdir / "sessions"), "min_free_mb": 64,
                        "queue_size": self.queue_size},
            "control": {"socket": str(self.workdir / "rigd.sock"), "group": None},
            "capture": {"frame_deadline_s": 2.0, "reconnect_max_s": 2.0},
        }
        if self.depthcam:
            d["depthcam"] = {"timeout_s": 2.0}
        return d

    def factory(self, spec: DeviceSpec) -> Any:
        """Real drivers; the colour cameras and the depth camera get the fakes' endpoints."""
        if spec.kind == "colour":
            return default_factory(spec, capture_factory=self.colours[spec.rig_index])
        if spec.kind == "depthcam":
            return default_factory(spec, backend=self.depth)
        return default_factory(spec)

    def stop(self) -> None:
        for f in self.tofs:
            f.stop()
        if self.controller is not None:
            self.controller.stop()
