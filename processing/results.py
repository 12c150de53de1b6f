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
    /tof_leaves  (K,) compound  per ToF-only leaf (seeds 001/002, processing.tof): rig, trigger,
                 leaf (label, 1 = nearest), pixels, area_cm2, rms_cm (surface fit), cx/cy/cz_cm
                 (3-D centroid, rig camera frame), nx/ny/nz (normal towards the camera),
                 tilt_deg, has_target, tx/ty_px (probing target pixel, -1 = none), tx/ty/tz_cm,
                 ax/ay/az (approach direction = -normal), clearance_px, q0..q5 (surface
                 coefficients, processing/tof/surface.py), x0, y0, x1, y1 (bbox, ToF px)
    /leaf_lengths (L,) compound per depth-camera leaf (seed 003, processing.length): trigger,
                 leaf, pixels, base_x/y, tip_x/y (RGB px), chord_px, rgb_mm (RGB-only, fixed
                 scale), bc_mm (at the leaf's depth), ac_mm (height difference from the levels),
                 paper_mm (sqrt(BC² + AC²)), midline_mm (3-D along the midline), depth_mm,
                 depth_share (NaN lengths = no depth there)
    attrs notes  (JSON list of text) what a stage could not do (no depth camera, no valid
                 ToF pixels, depth levels all 0, ...); tof_params, length_params (JSON)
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


TOF_DTYPE = np.dtype([("rig", "S16"), ("trigger", "<i4"), ("leaf", "<i4"), ("pixels", "<i4"),
                      ("area_cm2", "<f4"), ("rms_cm", "<f4"), ("cx_cm", "<f4"), ("cy_cm", "<f4"),
                      ("cz_cm", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"), ("tilt_deg", "<f4"),
                      ("has_target", "?"), ("tx_px", "<i4"), ("ty_px", "<i4"), ("tx_cm", "<f4"),
                      ("ty_cm", "<f4"), ("tz_cm", "<f4"), ("ax", "<f4"), ("ay", "<f4"), ("az", "<f4"),
                      ("clearance_px", "<f4"), ("q0", "<f8"), ("q1", "<f8"), ("q2", "<f8"), ("q3", "<f8"),
                      ("q4", "<f8"), ("q5", "<f8"), ("x0", "<i4"), ("y0", "<i4"), ("x1", "<i4"), ("y1", "<i4")])
LENGTH_DTYPE = np.dtype([("trigger", "<i4"), ("leaf", "<i4"), ("pixels", "<i4"), ("base_x", "<f4"),
                         ("base_y", "<f4"), ("tip_x", "<f4"), ("tip_y", "<f4"), ("chord_px", "<f4"),
                         ("rgb_mm", "<f4"), ("bc_mm", "<f4"), ("ac_mm", "<f4"), ("paper_mm", "<f4"),
                         ("midline_mm", "<f4"), ("depth_mm", "<f4"), ("depth_share", "<f4")])
EXTRA_TABLES = {"tof_leaves": TOF_DTYPE, "leaf_lengths": LENGTH_DTYPE}  # name -> dtype (also the CSV names)


def _table(rows: list[dict], dtype: np.dtype) -> np.ndarray:
    a = np.zeros(len(rows), dtype)
    for i, row in enumerate(rows):
        for k in dtype.names:
            v = row[k]
            a[i][k] = v.encode() if dtype[k].kind == "S" else v
    return a


def write_csv(path: str | Path, rows: list[dict], dtype: np.dtype) -> Path:
    """One table as CSV (header = the dtype's columns), for spreadsheets."""
    import csv

    p = Path(path)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(dtype.names)
        for row in rows:
            w.writerow([f"{row[k]:.6g}" if isinstance(row[k], float) else row[k] for k in dtype.names])
    return p


def write_results(path: str | Path, leaves: list[dict], images: list[dict], *, attrs: dict,
                  tables: dict[str, list[dict]] | None = None) -> Path:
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
        for name, rows in (tables or {}).items():
            f.create_dataset(name, data=_table(rows, EXTRA_TABLES[name]))
    tmp.replace(p)
    return p


def read_results(path: str | Path) -> dict:
    """``{"attrs": {...}, "leaves": structured array, "images": structured array}``."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not a {FORMAT} file")
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        out = {"attrs": attrs, "leaves": f["leaves"][()], "images": f["images"][()]}
        for name in EXTRA_TABLES:
            if name in f:
                out[name] = f[name][()]
        return out
