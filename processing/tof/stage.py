"""The ToF stage over a session: one task per (rig, trigger) frame -> rows of the ``tof_leaves`` table.

Segmenting is per frame (pure, parallel-friendly); confirming the probing targets
(processing.tof.confirm) looks at the neighbouring triggers of the same rig, so a rig's
rows come from :func:`tof_rig_rows` over its frames in trigger order.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from processing.tof.confirm import confirm_targets
from processing.tof.params import TofParams
from processing.tof.segment import TofSegmentation, segment_frame


def confirm_rig(segs: dict[int, TofSegmentation], position_cm, tof_model, params: TofParams | None = None) -> None:
    """Confirm every frame's targets against the frames of the ``params.confirm_triggers`` nearest
    triggers on each side (``segs``: trigger -> segmentation of one rig; ``position_cm``: the
    encoder position of every trigger, the session's /triggers position_mm / 10)."""
    p = params or TofParams()
    pos = np.asarray(position_cm, float)
    for t, seg in segs.items():
        nbrs = [(segs[j], float(pos[j] - pos[t])) for d in range(1, p.confirm_triggers + 1)
                for j in (t - d, t + d) if j in segs and segs[j].note is None]
        confirm_targets(seg, nbrs, tof_model, p)


def tof_rig_rows(rig: str, frames: Iterable[tuple[int, np.ndarray, np.ndarray]], position_cm, tof_model,
                 height_cm: float | None, params: TofParams | None = None
                 ) -> tuple[dict[int, TofSegmentation], list[dict]]:
    """One rig's frames ``(trigger, distance_m, amplitude)`` -> ({trigger: segmentation}, rows)
    with the targets confirmed across neighbouring triggers."""
    segs = {t: segment_frame(d, a, tof_model, params, height_cm=height_cm) for t, d, a in frames}
    confirm_rig(segs, position_cm, tof_model, params)
    return segs, [dict(lf.row(), rig=rig, trigger=t) for t, seg in segs.items() for lf in seg.leaves]
