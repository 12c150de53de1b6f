"""Which devices a trolley configuration means, and how to build them.

Every device has a *role*: ``controller``, ``rig0.colour``, ``rig0.tof`` …,
``depthcam``. :func:`device_specs` lists them from a :class:`TrolleyConfig`;
:func:`default_factory` builds the real driver for a spec. The daemon takes any
``factory(spec) -> device`` (and/or a ``{role: device}`` dict), so the demo and
tests plug in real drivers pointed at fakes, or objects of their own.

ToF crosstalk: four O3D201s light the same plants. Cameras on distinct
modulation frequencies do not interfere; cameras that share a frequency are
staggered in time — the camera in exposure slot ``s`` is software-triggered
``s × (integration_time_us + integration_time2_us)`` after the trigger, so
its (double) exposure starts when the previous slot's has ended.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from drivers.contract import Device
from rigd.config import TrolleyConfig


@dataclass(frozen=True)
class DeviceSpec:
    role: str                      # "controller" | "rigN.colour" | "rigN.tof" | "depthcam"
    kind: str                      # "controller" | "colour" | "tof" | "depthcam"
    rig: str | None = None         # rig name for cameras
    rig_index: int | None = None
    config: Any = None             # the pydantic sub-config (ToFConfig, ColourCameraConfig, …)
    settings: Mapping[str, Any] = field(default_factory=dict)  # passed to configure()
    offset_us: int = 0             # trigger offset (ToF exposure stagger)


def camera_role(rig: str, kind: str) -> str:
    """The role of rig ``rig``'s camera of ``kind`` ("colour" | "tof"): the one place the name is made."""
    return f"{rig}.{kind}"


def tof_offset_us(tof_cfg) -> int:
    return tof_cfg.exposure_slot * (tof_cfg.integration_time_us + tof_cfg.integration_time2_us)


def device_specs(cfg: TrolleyConfig) -> list[DeviceSpec]:
    specs = [DeviceSpec("controller", "controller", config=cfg.controller)]
    for i, rig in enumerate(cfg.rigs):
        specs.append(DeviceSpec(camera_role(rig.name, "colour"), "colour", rig.name, i, rig.colour))
        t = rig.tof
        specs.append(DeviceSpec(
            camera_role(rig.name, "tof"), "tof", rig.name, i, t,
            settings=dict(modulation_frequency=t.modulation_frequency, integration_time_us=t.integration_time_us,
                          integration_time2_us=t.integration_time2_us, trigger_mode="software",
                          median_filter=t.median_filter, mean_filter=t.mean_filter),
            offset_us=tof_offset_us(t)))
    if cfg.depthcam is not None:
        specs.append(DeviceSpec("depthcam", "depthcam", config=cfg.depthcam, settings={"trigger_mode": "software"}))
    return specs


def default_factory(spec: DeviceSpec, timeout_s: float | None = None, **extra: Any) -> Device:
    """The real driver for ``spec`` (imports the driver package only when needed).

    ``extra`` goes to the driver's constructor and wins over what the config says: pass a fake's
    ``endpoint()`` (``drivers.contract.FakeEndpoint``) to point the real driver at that fake.
    """
    c = spec.config
    if spec.kind == "controller":
        from drivers.trigger import TriggerController

        return TriggerController(**{"port": c.port, "baud": c.baud, "timeout_s": timeout_s or c.timeout_s,
                                    "name": spec.role, **extra})
    if spec.kind == "tof":
        from drivers.o3d201 import O3D201Camera

        return O3D201Camera(**{"host": c.host, "xmlrpc_port": c.xmlrpc_port, "data_port": c.data_port,
                               "timeout_s": timeout_s or c.timeout_s, "name": spec.role, **extra})
    if spec.kind == "colour":
        from drivers.colour import ColourCamera

        return ColourCamera(**{"device": c.device, "width": c.width, "height": c.height,
                               "pixel_format": c.pixel_format, "exposure_us": c.exposure_us,
                               "timeout_s": timeout_s or 1.0, "name": spec.role, **extra})
    if spec.kind == "depthcam":
        from drivers.depthcam import DepthCamera

        return DepthCamera(**{"vid": c.vid, "pid": c.pid, "serial": c.serial, "url": c.url,
                              "depth_offset_mm": c.depth_offset_mm, "depth_mm_per_level": c.depth_mm_per_level,
                              "timeout_s": timeout_s or c.timeout_s, "name": spec.role, **extra})
    raise ValueError(f"unknown device kind {spec.kind!r}")


DeviceFactory = Callable[[DeviceSpec], Device]


def build_devices(cfg: TrolleyConfig, factory: DeviceFactory | None = None,
                  devices: Mapping[str, Any] | None = None) -> dict[str, tuple[DeviceSpec, Any]]:
    """``{role: (spec, device)}``: injected objects first, then ``factory``, then the real drivers."""
    factory = factory or default_factory
    devices = devices or {}
    return {s.role: (s, devices[s.role] if s.role in devices else factory(s)) for s in device_specs(cfg)}


def bring_up(spec: DeviceSpec, dev: Device) -> None:
    """open → configure → arm, the sequence used at scan start and after a reconnect."""
    dev.open()
    if spec.settings:
        dev.configure(**spec.settings)
    if spec.kind != "controller":
        dev.arm()


def safe_close(dev: Any) -> None:
    try:
        dev.close()
    except Exception:  # noqa: BLE001 - closing a broken device must not raise
        pass
