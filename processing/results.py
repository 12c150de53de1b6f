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
                 trolley frame), physical (row of /physical_leaves), occluded (share of the
                 outline bordering a nearer leaf: a partly hidden view); (version 5 adds)
                 depth_share (share of the leaf's pixels whose depth its fitted surface kept); (version 6
                 adds) top_x_cm top_y_cm bottom_x_cm bottom_y_cm (the higher and the lower end of the
                 leaf's long axis, camera-local cm at its centroid depth: which plant it grows from)
    /physical_leaves (K,) leaf_id, rig, plant_id (S64, "" = no plant row), area_cm2 (fused),
                 area_raw_cm2, n_views, n_used (views the fused area is the median of), spread
                 (relative std over those), whole, x_cm y_cm z_cm, first_trigger last_trigger,
                 best_trigger best_leaf (the view closest to the fused area); (version 6 adds)
                 top_x_cm bottom_x_cm (its long axis' higher and lower end along the row, trolley frame)
    /plants      (P,) plant_id, known (False: unknown-N or no plant row), x_cm (label position
                 along the row), n_leaves, total_area_cm2, mean_area_cm2, mean_height_cm
    /tof_leaves  (K,) compound  per ToF-only leaf (seeds 001/002, processing.tof): rig, trigger,
                 leaf (label, 1 = nearest), pixels, area_cm2, rms_cm (surface fit), cx/cy/cz_cm
                 (3-D centroid, rig camera frame), nx/ny/nz (normal towards the camera),
                 tilt_deg, has_target, tx/ty_px (probing target pixel, -1 = none), tx/ty/tz_cm,
                 ax/ay/az (approach direction = -normal), clearance_px, target ("ok" = to
                 probe = has_target; "refused" / "unconfirmed" by the neighbouring triggers,
                 "none"), confirm_deg / confirm_dz_cm (largest normal / depth difference to
                 the neighbours' surfaces there), confirm_views, q0..q5 (surface
                 coefficients, processing/tof/surface.py), x0, y0, x1, y1 (bbox, ToF px)
    /leaf_lengths (L,) compound per depth-camera leaf (seed 003, processing.length): trigger,
                 leaf, pixels, base_x/y, tip_x/y (RGB px), chord_px, rgb_mm (RGB-only, fixed
                 scale), bc_mm (base -> tip across the view), ac_mm (depth of tip - base),
                 paper_mm (sqrt(BC² + AC²)), midline_mm (3-D along the midline), depth_mm,
                 depth_share (NaN lengths = no depth there), complete ("ok", or why the
                 leaf may be more than the image shows: border / range / occluded,
                 processing/length/visible.py)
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
# 4: /leaves.occluded, /tof_leaves target + confirm_* columns; 5: /leaves.depth_share, /leaf_lengths.complete;
# 6: /leaves and /physical_leaves top_x_cm, bottom_x_cm (+ /leaves top_y_cm, bottom_y_cm: the leaf's long-axis ends)
FORMAT_VERSION = 6

LEAF_DTYPE = np.dtype([("rig", "S16"), ("trigger", "<i4"), ("leaf", "<i4"), ("area_cm2", "<f4"),
                       ("pixels", "<i4"), ("mean_z_cm", "<f4"), ("median_disparity", "<f4"),
                       ("x0", "<i4"), ("y0", "<i4"), ("x1", "<i4"), ("y1", "<i4"),
                       ("baseline_cm", "<f4"), ("area_raw_cm2", "<f4"), ("span", "<f4"),
                       ("cx_cm", "<f4"), ("cy_cm", "<f4"), ("cz_cm", "<f4"), ("facing", "<f4"),
                       ("whole", "?"), ("x_cm", "<f4"), ("physical", "<i4"), ("occluded", "<f4"),
                       ("depth_share", "<f4"), ("top_x_cm", "<f4"), ("top_y_cm", "<f4"),
                       ("bottom_x_cm", "<f4"), ("bottom_y_cm", "<f4")])
PHYSICAL_DTYPE = np.dtype([("leaf_id", "<i4"), ("rig", "S16"), ("plant_id", "S64"), ("area_cm2", "<f4"),
                           ("area_raw_cm2", "<f4"), ("n_views", "<i4"), ("n_used", "<i4"), ("spread", "<f4"),
                           ("whole", "?"), ("x_cm", "<f4"), ("y_cm", "<f4"), ("z_cm", "<f4"),
                           ("first_trigger", "<i4"), ("last_trigger", "<i4"), ("best_trigger", "<i4"),
                           ("best_leaf", "<i4"), ("top_x_cm", "<f4"), ("bottom_x_cm", "<f4")])
PLANT_DTYPE = np.dtype([("plant_id", "S64"), ("known", "?"), ("x_cm", "<f4"), ("n_leaves", "<i4"),
                        ("total_area_cm2", "<f4"), ("mean_area_cm2", "<f4"), ("mean_height_cm", "<f4")])
TEXT = ("rig", "status", "plant_id")
IMAGE_DTYPE = np.dtype([("rig", "S16"), ("trigger", "<i4"), ("partner", "<i4"), ("baseline_cm", "<f4"),
                        ("n_leaves", "<i4"), ("depth_s", "<f4"), ("area_s", "<f4"), ("tof_share", "<f4"),
                        ("occluded_share", "<f4"), ("status", "S16")])


TOF_DTYPE = np.dtype([("rig", "S16"), ("trigger", "<i4"), ("leaf", "<i4"), ("pixels", "<i4"),
                      ("area_cm2", "<f4"), ("rms_cm", "<f4"), ("cx_cm", "<f4"), ("cy_cm", "<f4"),
                      ("cz_cm", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"), ("tilt_deg", "<f4"),
                      ("has_target", "?"), ("tx_px", "<i4"), ("ty_px", "<i4"), ("tx_cm", "<f4"),
                      ("ty_cm", "<f4"), ("tz_cm", "<f4"), ("ax", "<f4"), ("ay", "<f4"), ("az", "<f4"),
                      ("clearance_px", "<f4"), ("target", "S12"), ("confirm_deg", "<f4"),
                      ("confirm_dz_cm", "<f4"), ("confirm_views", "<i4"), ("q0", "<f8"), ("q1", "<f8"), ("q2", "<f8"), ("q3", "<f8"),
                      ("q4", "<f8"), ("q5", "<f8"), ("x0", "<i4"), ("y0", "<i4"), ("x1", "<i4"), ("y1", "<i4")])
LENGTH_DTYPE = np.dtype([("trigger", "<i4"), ("leaf", "<i4"), ("pixels", "<i4"), ("base_x", "<f4"),
                         ("base_y", "<f4"), ("tip_x", "<f4"), ("tip_y", "<f4"), ("chord_px", "<f4"),
                         ("rgb_mm", "<f4"), ("bc_mm", "<f4"), ("ac_mm", "<f4"), ("paper_mm", "<f4"),
                         ("midline_mm", "<f4"), ("depth_mm", "<f4"), ("depth_share", "<f4"),
                         ("complete", "S10")])
EXTRA_TABLES = {"tof_leaves": TOF_DTYPE, "leaf_lengths": LENGTH_DTYPE}  # name -> dtype (also the CSV names)


# Every table a results or part file may hold: name -> row dtype. Stages that add a table
# (per-frame ToF leaves, fused plants) register its dtype here; merging copies any table.
TABLES: dict[str, np.dtype] = {"leaves": LEAF_DTYPE, "images": IMAGE_DTYPE, "physical_leaves": PHYSICAL_DTYPE,
                                "plants": PLANT_DTYPE, **EXTRA_TABLES}
# Columns that measure time, not results: an interrupted and resumed run (or one on another
# executor) has the same rows and values everywhere else. ``comparable`` drops them.
TIMING_COLUMNS = ("depth_s", "area_s")
VOLATILE_ATTRS = ("created_utc",)


def register_table(name: str, dtype: np.dtype) -> None:
    TABLES[name] = np.dtype(dtype)


def rows_to_array(name: str, rows: list[dict]) -> np.ndarray:
    """Rows (dicts) -> the table's structured array; text fields are encoded, unknown keys ignored."""
    dt = TABLES[name]
    a = np.zeros(len(rows), dt)
    for i, row in enumerate(rows):
        for k in dt.names:  # a column a row does not have yet (a later stage fills it): NaN / -1
            v = row.get(k, np.nan if dt[k].kind == "f" else -1)
            a[i][k] = v.encode() if isinstance(v, str) else v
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


def write_tables(path: str | Path, tables: dict[str, np.ndarray], *, attrs: dict) -> Path:
    """Write root datasets + attrs atomically (``.tmp`` then rename): a reader never sees half a file."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["created_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")
        for k, v in attrs.items():
            f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list)) else v
        for name, arr in tables.items():
            f.create_dataset(name, data=arr)
    tmp.replace(p)
    return p


def write_results(path: str | Path, leaves: list[dict], images: list[dict], *, attrs: dict,
                  tables: dict[str, list[dict]] | None = None, physical: list[dict] | None = None,
                  plants: list[dict] | None = None) -> Path:
    """Rows (dicts) of the per-image tables and of any other registered ``tables`` -> a results file."""
    arrays = {"leaves": rows_to_array("leaves", leaves), "images": rows_to_array("images", images),
              "physical_leaves": rows_to_array("physical_leaves", physical or []),
              "plants": rows_to_array("plants", plants or [])}
    arrays.update({name: rows_to_array(name, rows) for name, rows in (tables or {}).items()})
    return write_tables(path, arrays, attrs=attrs)


def read_tables(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not a {FORMAT} file")
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        return attrs, {k: f[k][()] for k in f.keys() if isinstance(f[k], h5py.Dataset)}


def read_results(path: str | Path) -> dict:
    """``{"attrs": {...}, "leaves": structured array, "images": structured array, <other tables>}``."""
    attrs, tables = read_tables(path)
    return {"attrs": attrs, **tables}


def merge_tables(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate each table over the parts, in the order given (the plan's: deterministic)."""
    names: list[str] = []
    for t in parts:
        names += [n for n in t if n not in names]
    out = {}
    for n in names:
        arrs = [t[n] for t in parts if n in t]
        out[n] = np.concatenate(arrs) if arrs else np.zeros(0, TABLES[n])
    for n, dt in TABLES.items():  # every known table is present, even when empty
        if n in ("leaves", "images") and n not in out:
            out[n] = np.zeros(0, dt)
    return out


def comparable(res: dict) -> dict:
    """A results document without its timing columns and creation time (see TIMING_COLUMNS)."""
    out = {}
    for k, v in res.items():
        if k == "attrs":
            out[k] = {a: x for a, x in v.items() if a not in VOLATILE_ATTRS}
        elif isinstance(v, np.ndarray) and v.dtype.names:
            keep = [c for c in v.dtype.names if c not in TIMING_COLUMNS]
            # NaN (a value the stage could not measure) equals NaN here: same results, same document
            out[k] = [tuple("nan" if isinstance(x, float) and x != x else x for x in row)
                      for row in v[keep].tolist()]
        else:
            out[k] = v
    return out
