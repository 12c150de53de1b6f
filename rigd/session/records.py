"""What the daemon hands to the writer for one trigger (plain data, no I/O)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TriggerRecord:
    """One trigger: host clocks, the controller's own timestamp, encoder position.

    ``skew_us`` is the spread of the rigs' frame times for this trigger and
    ``late_ms`` how late the trigger fired against its deadline (time mode).
    """

    index: int
    t_monotonic_ns: int
    t_utc_ns: int
    controller_t_us: int = 0
    position_mm: float = 0.0
    ticks: int = 0
    skew_us: float = 0.0
    late_ms: float = 0.0


@dataclass
class RigFrame:
    """One rig's frames for one trigger.

    ``status`` is ``ok``, ``late``, ``missing`` or ``corrupt``. Arrays left as
    ``None`` are not written; they read back as the fill value (0 for colour,
    NaN for ToF). The writer does not copy arrays: do not modify them after
    ``submit()``.
    """

    status: str = "ok"
    colour: np.ndarray | None = None  # (H, W, 3) uint8 RGB
    tof_distance: np.ndarray | None = None  # (50, 64) float32, m
    tof_amplitude: np.ndarray | None = None  # (50, 64) float32
    tof_header: np.ndarray | None = None  # (94,) float32, raw
    t_ns: int = 0  # host monotonic time the rig's last frame arrived
    flash_fired: bool = False


@dataclass
class DepthRecord:
    """The optional RGB-D depth camera's frame for one trigger."""

    status: str = "ok"
    rgb: np.ndarray | None = None  # (960, 1280, 3) uint8
    depth_mm: np.ndarray | None = None  # (235, 237) float32 mm, NaN where invalid
    levels: np.ndarray | None = None  # (235, 237) uint8 raw grey levels
    frame_id: int = -1
    t_device_us: int = 0
    t_ns: int = 0


def rig_frame(colour_frame=None, tof_frame=None, *, status: str | None = None, flash_fired: bool = False,
              t_ns: int | None = None) -> RigFrame:
    """A RigFrame from a driver's ``ColourFrame`` / ``ToFFrame`` (either may be None = missing);
    the capture pipeline builds every rig's record with it.

    ``status`` defaults to ``ok`` when both frames are there, else ``missing``;
    ``t_ns`` defaults to the later of the two frames' arrival times.
    """
    if status is None:
        status = "ok" if colour_frame is not None and tof_frame is not None else "missing"
    times = [f.t_host_ns for f in (colour_frame, tof_frame) if f is not None] if t_ns is None else [t_ns]
    return RigFrame(status=status,
                    colour=None if colour_frame is None else colour_frame.image,
                    tof_distance=None if tof_frame is None else tof_frame.distance,
                    tof_amplitude=None if tof_frame is None else tof_frame.amplitude,
                    tof_header=None if tof_frame is None else tof_frame.header,
                    t_ns=max(times) if times else 0, flash_fired=flash_fired)

