"""The results file: one HDF5 per processing run, never written into the raw session.

Layout (format ``rigd-process-results`` version 2)::

    /            attrs format, format_version, session (path), session_id, row_id,
                 created_utc, software_version, params (JSON: every parameter used,
                 processing.params), plan (JSON: the pairs, baselines, skip reasons)
    /leaves      (N,) compound  rig (S16), trigger (int32, session row), leaf (int32, label
                 in that image, 1 = nearest), area_cm2 (float32), pixels (int32),
                 mean_z_cm (float32), median_disparity (float32), x0, y0, x1, y1 (int32 bbox,
                 colour px, exclusive end), baseline_cm (float32, of the pair used)
    /images      (M,) compound  rig, trigger, partner (int32), baseline_cm, n_leaves,
                 depth_s, area_s (float32 seconds), tof_share (share of colour pixels with a
                 ToF range; the rest used the full range), occluded_share (failed the
                 left-right check, NaN in the depth), status (S16: ok / skipped-<why>)
    /leaves      (version 3 adds) area_raw_cm2 (no smoothing), span (LOESS beta of eq. 20,
                 NaN for other surfaces), cx_cm cy_cm cz_cm (centroid, camera-local), facing
                 (|n_z| of the leaf plane), whole (not cut by the frame), x_cm (along the row,
                 trolley frame), physical (row of /physical_leaves)
    /physical_leaves (K,) leaf_id, rig, plant_id (S64, "" = no plant row), area_cm2 (fused),
                 area_raw_cm2, n_views, n_used (views the fused area is the median of), spread
                 (relative std over those), whole, x_cm y_cm z_cm, first_trigger last_trigger,
                 best_trigger best_leaf (the view closest to the fused area)
    /plants      (P,) plant_id, known (False: unknown-N or no plant row), x_cm (label position
                 along the row), n_leaves, total_area_cm2, mean_area_cm2, mean_height_cm
"""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

FORMAT = "rigd-process-results"
FORMAT_VERSION = 3

LEAF_DTYPE = np.dtype([("rig", "S16"), ("trigger", "<i4"), ("leaf", "<i4"), ("area_cm2", "<f4"),
                       ("pixels", "<i4"), ("mean_z_cm", "<f4"), ("median_disparity", "<f4"),
                       ("x0", "<i4"), ("y0", "<i4"), ("x1", "<i4"), ("y1", "<i4"),
                       ("baseline_cm", "<f4"), ("area_raw_cm2", "<f4"), ("span", "<f4"),
                       ("cx_cm", "<f4"), ("cy_cm", "<f4"), ("cz_cm", "<f4"), ("facing", "<f4"),
                       ("whole", "?"), ("x_cm", "<f4"), ("physical", "<i4")])
PHYSICAL_DTYPE = np.dtype([("leaf_id", "<i4"), ("rig", "S16"), ("plant_id", "S64"), ("area_cm2", "<f4"),
                           ("area_raw_cm2", "<f4"), ("n_views", "<i4"), ("n_used", "<i4"), ("spread", "<f4"),
                           ("whole", "?"), ("x_cm", "<f4"), ("y_cm", "<f4"), ("z_cm", "<f4"),
                           ("first_trigger", "<i4"), ("last_trigger", "<i4"), ("best_trigger", "<i4"),
                           ("best_leaf", "<i4")])
PLANT_DTYPE = np.dtype([("plant_id", "S64"), ("known", "?"), ("x_cm", "<f4"), ("n_leaves", "<i4"),
                        ("total_area_cm2", "<f4"), ("mean_area_cm2", "<f4"), ("mean_height_cm", "<f4")])
TEXT = ("rig", "status", "plant_id")
IMAGE_DTYPE = np.dtype([("rig", "S16"), ("trigger", "<i4"), ("partner", "<i4"), ("baseline_cm", "<f4"),
                        ("n_leaves", "<i4"), ("depth_s", "<f4"), ("area_s", "<f4"), ("tof_share", "<f4"),
                        ("occluded_share", "<f4"), ("status", "S16")])


def _table(rows: list[dict], dtype: np.dtype) -> np.ndarray:
    a = np.zeros(len(rows), dtype)
    for i, row in enumerate(rows):
        for k in dtype.names:
            a[i][k] = row[k].encode() if k in TEXT else row.get(k, np.nan if dtype[k].kind == "f" else -1)
    return a


def write_results(path: str | Path, leaves: list[dict], images: list[dict], *, attrs: dict,
                  physical: list[dict] | None = None, plants: list[dict] | None = None) -> Path:
    """Write atomically (``.tmp`` then rename) so a reader never sees half a file."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["created_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")
        for k, v in attrs.items():
            f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list)) else v
        f.create_dataset("leaves", data=_table(leaves, LEAF_DTYPE))
        f.create_dataset("images", data=_table(images, IMAGE_DTYPE))
        f.create_dataset("physical_leaves", data=_table(physical or [], PHYSICAL_DTYPE))
        f.create_dataset("plants", data=_table(plants or [], PLANT_DTYPE))
    tmp.replace(p)
    return p


def read_results(path: str | Path) -> dict:
    """``{"attrs", "leaves", "images", "physical_leaves", "plants"}`` (structured arrays)."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not a {FORMAT} file")
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        out = {"attrs": attrs, "leaves": f["leaves"][()], "images": f["images"][()]}
        for k in ("physical_leaves", "plants"):  # version 3
            if k in f:
                out[k] = f[k][()]
        return out
