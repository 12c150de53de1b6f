"""ToF-only leaves (processing.tof) and RGB-D leaf lengths (processing.length) over a session.

Each frame is one pure task (``segment_frame`` / ``length_frame_rows``; a rig's ToF targets are
then confirmed across its neighbouring triggers, ``tof_rig_rows``); this module only
reads the frames, loops and collects rows, notes and plots, so a task-based runner can
call the same per-frame functions. A stage that cannot run says why in ``notes`` (no
depth camera, every ToF pixel invalid, depth levels all 0) and the other stages go on.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from processing.length.params import LengthParams
from processing.length.stage import depth_mapping, length_frame_rows
from processing.tof.params import TofParams
from processing.tof.stage import tof_rig_rows


def run_leaf_stages(reader, cal, rigs: list[str], rows: range, *, plots_dir: Path | None = None,
                    shown: Callable[[np.ndarray], np.ndarray] | None = None,
                    tof_params: TofParams | None = None, length_params: LengthParams | None = None) -> dict:
    """``{"tables": {"tof_leaves": [...], "leaf_lengths": [...]}, "notes": [...], "plots": [...]}``."""
    from processing.leaf_plots import write_length_overlay, write_tof_overlay

    tp, lp = tof_params or TofParams(), length_params or LengthParams()
    tof_rows, len_rows, notes, plots = [], [], [], []
    position_cm = np.asarray(reader.triggers["position_mm"], float) / 10.0  # encoder travel (target confirmation)
    for name in rigs:
        rd, tm = reader.rig(name), cal.rig(name).tof_model()
        ok = [i for i in rows if rd.status[i] == 0]
        segs, r = tof_rig_rows(name, ((i, rd.tof_distance(i), rd.tof_amplitude(i)) for i in ok), position_cm, tm,
                               rd.height_cm or None, tp)
        tof_rows += r
        empty = sum(1 for seg in segs.values() if seg.note)
        if plots_dir is not None:
            for i, seg in segs.items():
                plots.append(str(write_tof_overlay(Path(plots_dir) / f"tof_{name}_t{i:04d}.png",
                                                   rd.tof_amplitude(i), seg)))
        if empty:
            notes.append(f"tof {name}: {empty} frame(s) with (almost) no valid ToF pixels: no leaves there")
    dc = reader.depthcam
    if dc is None:
        notes.append("the session has no depth-camera frames: leaf length (seed 003) skipped")
    else:
        offset, per = depth_mapping(reader.info.config)
        st = dc.status
        no_depth = 0
        for i in rows:
            if st[i] != 0:
                continue
            fr, r = length_frame_rows(i, dc.rgb(i), dc.levels(i), offset, per, lp)
            len_rows += r
            no_depth += bool(fr.notes)
            if plots_dir is not None:
                plots.append(str(write_length_overlay(Path(plots_dir) / f"length_t{i:04d}.png", dc.rgb(i), fr, shown)))
        if no_depth:
            notes.append(f"length: {no_depth} depth-camera frame(s) without depth in range (levels all 0): "
                         "RGB-only lengths there, AC and 3-D lengths NaN")
    return dict(tables={"tof_leaves": tof_rows, "leaf_lengths": len_rows}, notes=notes, plots=plots,
                params=dict(tof_params=tp.model_dump(), length_params=lp.model_dump()))


def session_leaf_stages(session: str, rigs: list[str], rows: range, *, calibration: Path | None = None,
                        plots_dir: Path | None = None, shown=None) -> dict:
    """:func:`run_leaf_stages` on one session, opened read-only here (the run calls it once per
    session, after merging the per-image parts); the rows also come back as arrays for the results."""
    from processing.results import rows_to_array
    from processing.runner import open_reader, session_calibration

    with open_reader(Path(session)) as reader:
        st = run_leaf_stages(reader, session_calibration(reader, calibration), rigs, rows,
                             plots_dir=plots_dir, shown=shown)
    st["arrays"] = {name: rows_to_array(name, r) for name, r in st["tables"].items()}
    return st
