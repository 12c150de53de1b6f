"""Typed frames and identities every driver hands to its caller.

Times: ``t_host_ns`` is the host's ``time.monotonic_ns()`` when the frame's last
byte arrived; ``t_device_us`` is the device's own timestamp where it has one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# The ToF image as the O3D201 sends it (drivers/o3d201/protocol.py speaks it; the session
# layout stores it): rows 0..47 are the 64x48 optical image, rows 48..49 are kept raw.
TOF_ROWS, TOF_COLS = 50, 64
TOF_VALID_ROWS = 48
TOF_HEADER_FLOATS = 94


@dataclass(frozen=True)
class Identity:
    kind: str  # "o3d201" | "trigger" | "colour" | "depthcam"
    model: str
    serial: str = ""
    firmware: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "model": self.model, "serial": self.serial,
                "firmware": self.firmware, **self.extra}


@dataclass
class ColourFrame:
    image: np.ndarray  # (H, W, 3) uint8, RGB
    t_host_ns: int
    seq: int = -1
    t_device_us: int | None = None


@dataclass
class ToFFrame:
    distance: np.ndarray  # (50, 64) float32, metres, row-major as sent; rows 48-49 not valid optics
    amplitude: np.ndarray  # (50, 64) float32
    header: np.ndarray  # (94,) float32, raw header of the distance image
    t_host_ns: int
    t_device_us: int | None = None


@dataclass
class DepthFrame:
    rgb: np.ndarray  # (960, 1280, 3) uint8 RGB
    levels: np.ndarray  # (235, 237) uint8 raw grey levels
    depth_mm: np.ndarray  # (235, 237) float32 mm through the calibrated mapping; NaN where level 0
    frame_id: int
    t_device_us: int
    t_host_ns: int


@dataclass(frozen=True)
class TriggerEvent:
    """One trigger as the controller reported it (``TRIG`` line)."""

    seq: int
    t_us: int  # controller clock, microseconds
    ticks: int  # encoder position
    t_host_ns: int  # host monotonic time the line arrived
    flashes: tuple[bool, ...] = ()  # per flash channel: did it fire (controller's confirmation)
