"""The leaf-length stage over a session: one task per depth-camera frame -> rows of ``leaf_lengths``."""

from __future__ import annotations

from processing.length.measure import LengthFrame, measure_frame
from processing.length.params import LengthParams


def depth_mapping(config: dict) -> tuple[float, float]:
    """The calibrated level -> mm mapping the session was recorded with (its ``depthcam`` config)."""
    dc = (config or {}).get("depthcam") or {}
    return float(dc.get("depth_offset_mm", 600.0)), float(dc.get("depth_mm_per_level", 0.78125))


def length_frame_rows(trigger: int, rgb, levels, offset_mm: float, mm_per_level: float,
                      params: LengthParams | None = None) -> tuple[LengthFrame, list[dict]]:
    """Pure: one frame's RGB + levels -> (frame result, rows tagged with the trigger)."""
    fr = measure_frame(rgb, levels, offset_mm, mm_per_level, params)
    return fr, [dict(r, trigger=trigger) for r in fr.rows]
