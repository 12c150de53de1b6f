"""The fake trolley: one controller on a pty, four O3D201s on loopback TCP, four colour
cameras behind the OpenCV capture interface and a pyusb depth-camera backend — fed from a
:class:`~rigd.demo.bank.FrameBank` (or, without one, the fakes' own synthetic scenes) —
plus the `TrolleyConfig` that points the real drivers at them.

Used by `rigd demo`, `bench/acquisition.py` and the daemon's end-to-end tests; with
``serve=True`` the colour and depth cameras are served on loopback sockets too, so the config
alone reaches every fake from another process (`rigd fake trolley`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibration.board import BoardGeometry
from calibration.calib import Calibration, Provenance, RigCalibration
from drivers.colour.fake import FakeCaptureFactory
from drivers.depthcam.fake import FakeDepthCamBackend
from drivers.o3d201.fake import FakeO3D201
from drivers.trigger.fake import FakeController
from rigd.config import TrolleyConfig, parse_config
from rigd.daemon.rigs import DeviceSpec, default_factory
from rigd.daemon.service import Daemon
from rigd.demo.bank import FrameBank
from rigd.sim.params import TrolleyParams

TICKS_PER_MM = 4.0
# (modulation frequency, exposure slot) per rig: three frequencies, the fourth rig staggered.
TOF_CHANNELS = [(0, 0), (1, 0), (2, 0), (0, 1)]


def config_dict(workdir: Path, controller_port: str, tofs: list[Any], *, heights: list[float] | None = None,
                trigger: dict[str, Any] | None = None, depthcam: bool = True, queue_size: int = 64,
                calibration: Path | None = None, tof_timeout_s: float = 2.0,
                overrides: dict[str, Any] | None = None, colour_devices: list[str] | None = None,
                depthcam_url: str | None = None) -> dict[str, Any]:
    """A trolley config pointing at fakes: ``tofs`` need ``xmlrpc_port``/``data_port``; ``colour_devices``
    and ``depthcam_url`` are the served colour cameras' and depth camera's ``tcp://`` URLs, if served.

    ``overrides`` is merged section by section (e.g. ``{"capture": {"frame_deadline_s": 0.5}}``).
    """
    heights = heights or [35.0 + 75.0 * i for i in range(len(tofs))]
    rigs = []
    for i, (h, tof) in enumerate(zip(heights, tofs)):
        freq, slot = TOF_CHANNELS[i % len(TOF_CHANNELS)]
        rigs.append({
            "name": f"rig{i}", "height_cm": h,
            "colour": {"device": colour_devices[i] if colour_devices else f"/dev/video{2 * i}"},
            "tof": {"host": "127.0.0.1", "xmlrpc_port": tof.xmlrpc_port, "data_port": tof.data_port,
                    "modulation_frequency": freq, "exposure_slot": slot, "timeout_s": tof_timeout_s},
            "flash": {"channel": i, "pulse_us": 500},
        })
    d: dict[str, Any] = {
        "trolley": "spy-see (simulated)",
        "rigs": rigs,
        "controller": {"port": controller_port, "timeout_s": 1.0},
        "trigger": trigger or {"mode": "distance", "interval_mm": 50.0, "ticks_per_mm": TICKS_PER_MM},
        "storage": {"directory": str(workdir / "sessions"), "min_free_mb": 64, "queue_size": queue_size},
        "control": {"socket": str(workdir / "rigd.sock"), "group": None},
        "capture": {"frame_deadline_s": 2.0, "reconnect_max_s": 2.0},
    }
    if calibration is not None:
        d["calibration"] = str(calibration)
    if depthcam:
        d["depthcam"] = {"timeout_s": 2.0, **({"url": depthcam_url} if depthcam_url else {})}
    for section, values in (overrides or {}).items():
        if isinstance(values, dict) and isinstance(d.get(section), dict):
            d[section] = {**d[section], **values}
        else:
            d[section] = values
    return d


@dataclass
class FakeTrolley:
    bank: FrameBank | None  # None: every fake serves its own built-in synthetic scene
    workdir: Path
    speed_mm_s: float = 250.0
    depthcam: bool = True
    queue_size: int = 64
    # None = distance mode every 50 mm; or e.g. {"mode": "time", "interval_s": 0.1}
    trigger: dict[str, Any] | None = None
    # The calibration in force; None = the simulator's truth (with a bank), written to workdir.
    calibration: Path | None = None
    overrides: dict[str, Any] = field(default_factory=dict)  # merged into the config, section by section
    tof_timeout_s: float = 2.0
    n_rigs: int = 4
    controller: FakeController | None = None
    tofs: list[FakeO3D201] = field(default_factory=list)
    colours: list[FakeCaptureFactory] = field(default_factory=list)
    depth: FakeDepthCamBackend | None = None
    cfg: TrolleyConfig | None = None
    # True: the colour and depth cameras are served on loopback sockets too (drivers.colour.stream,
    # drivers.depthcam.remote), so the config alone reaches every fake, from any process
    # (`rigd fake trolley`). False: they are plugged into the drivers in process.
    serve: bool = False
    servers: list[Any] = field(default_factory=list)
    config_data: dict[str, Any] = field(default_factory=dict)  # what cfg was parsed from (TOML-able)

    def start(self) -> "FakeTrolley":
        bank = self.bank
        n = len(bank.rig_names) if bank else self.n_rigs
        self.controller = FakeController(speed_mm_s=self.speed_mm_s, ticks_per_mm=TICKS_PER_MM)
        port = self.controller.start()
        self.tofs = [FakeO3D201(source=bank.tof_source(i) if bank else None, rig=i).start() for i in range(n)]
        self.colours = [FakeCaptureFactory(source=bank.colour_source(i) if bank else None, rig=i)
                        for i in range(n)]
        if self.depthcam:
            self.depth = FakeDepthCamBackend(source=bank.depth_source()) if bank else FakeDepthCamBackend()
        colour_urls, depth_url = None, None
        if self.serve:
            from drivers.colour.stream import CaptureServer
            from drivers.depthcam.remote import BackendServer

            self.servers = [CaptureServer(c, name=f"fake-colour{i}").start() for i, c in enumerate(self.colours)]
            colour_urls = [s.url for s in self.servers]
            if self.depth is not None:
                self.servers.append(BackendServer(self.depth, name="fake-depthcam").start())
                depth_url = self.servers[-1].url
        if self.calibration is None and bank is not None:
            self.workdir.mkdir(parents=True, exist_ok=True)
            self.calibration = truth_calibration(bank.trolley).save(self.workdir / "calibration.json")
        heights = [r.height_cm for r in bank.trolley.rigs] if bank else None
        self.config_data = config_dict(self.workdir, port, self.tofs, heights=heights, trigger=self.trigger,
                                        depthcam=self.depthcam, queue_size=self.queue_size,
                                        calibration=self.calibration, tof_timeout_s=self.tof_timeout_s,
                                        overrides=self.overrides, colour_devices=colour_urls,
                                        depthcam_url=depth_url)
        self.cfg = parse_config(self.config_data, source="fake trolley")
        return self

    def daemon(self, **kw: Any) -> Daemon:
        """The real daemon wired to this trolley (sessions and socket as the config says, in workdir)."""
        return Daemon(self.cfg, device_factory=self.factory, **kw)

    def factory(self, spec: DeviceSpec) -> Any:
        """Real drivers, as the config says; in process, the colour and depth cameras get the fakes
        plugged in (``fake.endpoint()``, the one plug-in point every fake has)."""
        if not self.serve and spec.kind == "colour":
            return default_factory(spec, **self.colours[spec.rig_index].endpoint())
        if not self.serve and spec.kind == "depthcam":
            return default_factory(spec, **self.depth.endpoint())
        return default_factory(spec)

    def stop(self) -> None:
        for s in self.servers:
            s.stop()
        for f in self.tofs:
            f.stop()
        if self.controller is not None:
            self.controller.stop()


def truth_calibration(trolley: TrolleyParams) -> Calibration:
    """A calibration holding the simulator's true camera parameters (zero residuals)."""
    rigs = {}
    for rp in trolley.rigs:
        c = rp.camera
        rigs[rp.name] = RigCalibration(name=rp.name, f=c.f, f_tof=c.tof_f, x0_cm=c.x0, y0_cm=c.y0,
                                       tof_gain=c.tof_gain, tof_offset_cm=c.tof_offset_cm, rms_px=0.0,
                                       rms_tof_px=0.0, rms_xy_cm=0.0, rms_depth_cm=0.0, n_positions=0)
    prov = Provenance(captures=["simulator truth"], software="rigd demo", labels="none",
                      baseline_cm=trolley.baseline_cm, board=BoardGeometry())
    return Calibration(provenance=prov, rigs=rigs)
