"""The ToF stage over a session: one task per (rig, trigger) frame -> rows of the ``tof_leaves`` table."""

from __future__ import annotations

from processing.tof.params import TofParams
from processing.tof.segment import TofSegmentation, segment_frame


def tof_frame_rows(rig: str, trigger: int, distance_m, amplitude, tof_model, height_cm: float | None,
                   params: TofParams | None = None) -> tuple[TofSegmentation, list[dict]]:
    """Pure: one frame's arrays -> (segmentation, rows tagged with rig and trigger)."""
    seg = segment_frame(distance_m, amplitude, tof_model, params, height_cm=height_cm)
    return seg, [dict(lf.row(), rig=rig, trigger=trigger) for lf in seg.leaves]
