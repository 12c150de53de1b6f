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
"""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

FORMAT = "rigd-process-results"
FORMAT_VERSION = 2

LEAF_DTYPE = np.dtype([("rig", "S16"), ("trigger", "<i4"), ("leaf", "<i4"), ("area_cm2", "<f4"),
                       ("pixels", "<i4"), ("mean_z_cm", "<f4"), ("median_disparity", "<f4"),
                       ("x0", "<i4"), ("y0", "<i4"), ("x1", "<i4"), ("y1", "<i4"),
                       ("baseline_cm", "<f4")])
IMAGE_DTYPE = np.dtype([("rig", "S16"), ("trigger", "<i4"), ("partner", "<i4"), ("baseline_cm", "<f4"),
                        ("n_leaves", "<i4"), ("depth_s", "<f4"), ("area_s", "<f4"), ("tof_share", "<f4"),
                        ("occluded_share", "<f4"), ("status", "S16")])


def write_results(path: str | Path, leaves: list[dict], images: list[dict], *, attrs: dict) -> Path:
    """Write atomically (``.tmp`` then rename) so a reader never sees half a file."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    la = np.zeros(len(leaves), LEAF_DTYPE)
    for i, row in enumerate(leaves):
        for k in LEAF_DTYPE.names:
            la[i][k] = row[k].encode() if k == "rig" else row[k]
    ia = np.zeros(len(images), IMAGE_DTYPE)
    for i, row in enumerate(images):
        for k in IMAGE_DTYPE.names:
            ia[i][k] = row[k].encode() if k in ("rig", "status") else row[k]
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["created_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")
        for k, v in attrs.items():
            f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list)) else v
        f.create_dataset("leaves", data=la)
        f.create_dataset("images", data=ia)
    tmp.replace(p)
    return p


def read_results(path: str | Path) -> dict:
    """``{"attrs": {...}, "leaves": structured array, "images": structured array}``."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not a {FORMAT} file")
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        return {"attrs": attrs, "leaves": f["leaves"][()], "images": f["images"][()]}
