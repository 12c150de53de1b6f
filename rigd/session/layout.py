"""The session file layout: names, record types, version, and the code that creates it.

Everything a SWMR writer will ever touch is created here, before SWMR is
switched on: under SWMR no dataset, attribute or variable-length string can be
added. Values that change at the end (stopped_utc, counts) are fixed-size
attributes overwritten in place, and the live state sits in the one-row
``/status`` dataset. See docs/session-format.md.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from drivers.frames import TOF_COLS, TOF_HEADER_FLOATS, TOF_ROWS, TOF_VALID_ROWS

TOF_SHAPE = (TOF_ROWS, TOF_COLS)  # the O3D201's image as it sends it (drivers.frames owns the numbers)

FORMAT = "rigd-session"
# Integer major version. Readers open files whose major <= their own; additive
# changes (new datasets, fields, attributes) keep the major. See the doc.
FORMAT_VERSION = 1

# HDF5 object versions: SWMR needs >= v110; capping at v110 keeps the files
# readable by HDF5 1.10 tools (Debian 12's h5dump cannot read the compound
# datatype messages HDF5 2.0 writes with libver='latest').
LIBVER = ("v110", "v110")

STATUS_CODES = {"ok": 0, "late": 1, "missing": 2, "corrupt": 3, "dropped": 4}
STATUS_NAMES = {v: k for k, v in STATUS_CODES.items()}
LEVEL_CODES = {"info": 0, "warning": 1, "error": 2}
LEVEL_NAMES = {v: k for k, v in LEVEL_CODES.items()}
PARTIAL_SUFFIX = ".partial"  # a session's name while it is written (<id>.h5.partial -> <id>.h5 on close)
STATE_CODES = {"writing": 0, "closed": 1, "recovered": 2}
STATE_NAMES = {v: k for k, v in STATE_CODES.items()}

# A row id names the session file (<UTC>_<row>.h5): letters, digits, '.', '_', '-', 1-ROW_ID_LEN long.
ROW_ID_LEN = 32
ROW_ID_PATTERN = rf"^[A-Za-z0-9][A-Za-z0-9._-]{{0,{ROW_ID_LEN - 1}}}$"
ROW_ID_RULE = f"1-{ROW_ID_LEN} letters, digits, '.', '_' or '-' (starting with a letter or digit)"

SOURCE_LEN = 32
MESSAGE_LEN = 240
PLANT_ID_LEN = 64
RIG_NAME_LEN = 16
REASON_LEN = 32
UTC_LEN = 32  # "2026-12-13T13:05:01.123456Z", space for more


def _enum(codes: dict[str, int]):
    import h5py

    return h5py.enum_dtype(dict(codes), basetype="u1")


def status_dtype():
    return _enum(STATUS_CODES)


TRIGGER_FIELDS = [
    ("index", "<i8"),
    ("t_monotonic_ns", "<i8"),
    ("t_utc_ns", "<i8"),
    ("controller_t_us", "<i8"),
    ("position_mm", "<f8"),
    ("ticks", "<i8"),
    ("skew_us", "<f8"),
    ("late_ms", "<f8"),
    ("submitted_ns", "<i8"),  # host monotonic, when submit() accepted it
    ("written_ns", "<i8"),  # host monotonic, when the writer finished its data
    ("write_latency_ms", "<f4"),  # written_ns - submitted_ns
    ("dropped", "u1"),  # 1 = queue was full, only this record was kept
]
TRIGGER_DTYPE = np.dtype(TRIGGER_FIELDS)

TELEMETRY_DTYPE = np.dtype([
    ("index", "<i8"),
    ("queue_wait_ms", "<f4"),  # submit -> writer picked it up
    ("write_ms", "<f4"),  # resize + data writes of this trigger
    ("prev_flush_ms", "<f4"),  # flush (+fsync) time of the previous trigger
    ("queue_depth", "<i4"),  # items still queued when this one was written
    ("dropped_total", "<i8"),
    ("events_lost_total", "<i8"),
    ("free_mb", "<f8"),  # last free-space reading
])


def event_dtype():
    return np.dtype([
        ("t_utc_ns", "<i8"),
        ("t_monotonic_ns", "<i8"),
        ("level", _enum(LEVEL_CODES)),
        ("source", f"S{SOURCE_LEN}"),
        ("message", f"S{MESSAGE_LEN}"),
    ])


PLANT_DTYPE = np.dtype([
    ("plant_id", f"S{PLANT_ID_LEN}"),  # QR text, UTF-8; empty = unused slot
    ("rig", f"S{RIG_NAME_LEN}"),
    ("first_trigger", "<i8"),
    ("last_trigger", "<i8"),
    ("decode_count", "<i4"),
    ("quality", "<f4"),
    ("updated_utc_ns", "<i8"),
])


def state_dtype():
    return np.dtype([
        ("n_triggers", "<i8"),  # committed: every row below this is flushed
        ("n_events", "<i8"),
        ("n_plants", "<i8"),
        ("dropped", "<i8"),
        ("events_lost", "<i8"),
        ("state", _enum(STATE_CODES)),
        ("stopped_reason", f"S{REASON_LEN}"),
        ("updated_utc_ns", "<i8"),
    ])


@dataclass(frozen=True)
class RigSpec:
    name: str
    height_cm: float = 0.0
    colour_shape: tuple[int, int, int] = (480, 1280, 3)
    tof_shape: tuple[int, int] = TOF_SHAPE
    identities_json: str = "{}"
    modulation_frequency: int = 0
    tof_header_len: int = TOF_HEADER_FLOATS


@dataclass
class SessionSpec:
    row_id: str
    operator: str = ""
    note: str = ""
    config_json: str = "{}"
    calibration_json: str | None = None
    trigger_mode: str = "distance"
    interval: float = 50.0
    rigs: list[RigSpec] = field(default_factory=list)
    depthcam: bool = False
    max_plants: int = 512
    max_events: int = 100_000
    depth_rgb_shape: tuple[int, int, int] = (960, 1280, 3)
    depth_shape: tuple[int, int] = (235, 237)
    calibration_id: str | None = None  # calibration.calib.Calibration.id of calibration_json
    calibration_date: str | None = None  # when it was solved (Calibration.date)
    compression: str = "none"  # rigd.session.codecs name for the image datasets (config storage.compression)


# Rows per chunk of the small per-trigger datasets. The writer rewrites the
# current chunk every trigger, so small chunks keep that cheap.
ROW_CHUNK = 64


def fixed_bytes(text: str, size: int) -> bytes:
    """UTF-8 ``text`` cut to ``size`` bytes without splitting a character."""
    raw = text.encode("utf-8")
    if len(raw) <= size:
        return raw
    return raw[:size].decode("utf-8", "ignore").encode("utf-8")


def _per_trigger(group, name, shape, dtype, fill=None, chunk_rows=None, codec: str = "none"):
    """An (0, *shape) dataset growing along axis 0; ``codec``: the filter of an image dataset."""
    from rigd.session.codecs import codec as _codec

    rows = chunk_rows or (1 if int(np.prod(shape or (1,))) * np.dtype(dtype).itemsize > 4096 else ROW_CHUNK)
    kw = dict(_codec(codec).filter_kwargs(np.dtype(dtype).itemsize))
    if fill is not None:
        kw["fillvalue"] = fill
    return group.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                                chunks=(rows, *shape), **kw)


def _calibration_meta(spec: SessionSpec) -> tuple[str, str]:
    # given by whoever parsed the calibration (the daemon, with the calibration package's model)
    return spec.calibration_id or "", spec.calibration_date or ""


def create_layout(f, spec: SessionSpec, *, session_id: str, started_utc: str, started_utc_ns: int,
                  software_version: str, host: str) -> None:
    """Create every group, dataset and attribute of a session in the open (non-SWMR) file."""
    a = f.attrs
    a["format"] = FORMAT
    a["format_version"] = np.int64(FORMAT_VERSION)
    a["session_id"] = session_id
    a["row_id"] = spec.row_id
    a["operator"] = spec.operator
    a["note"] = spec.note
    a["started_utc"] = started_utc
    a["started_utc_ns"] = np.int64(started_utc_ns)
    a["software_version"] = software_version
    a["host"] = host
    a["config"] = spec.config_json
    a["trigger_mode"] = spec.trigger_mode
    a["interval"] = np.float64(spec.interval)
    a["rigs"] = json.dumps([r.name for r in spec.rigs])
    a["depthcam"] = np.int8(bool(spec.depthcam))
    a["compression"] = spec.compression  # additive (format 1): absent in older files = "none"
    # Overwritten in place at close / recovery: fixed-size on purpose.
    a["stopped_utc"] = np.bytes_(b"".ljust(UTC_LEN, b"\0"))
    a["stopped_reason"] = np.bytes_(b"".ljust(REASON_LEN, b"\0"))
    a["n_triggers"] = np.int64(0)
    a["recovered"] = np.int8(0)
    a["recovered_utc"] = np.bytes_(b"".ljust(UTC_LEN, b"\0"))

    st = f.create_dataset("status", shape=(1,), dtype=state_dtype())
    row = np.zeros(1, dtype=st.dtype)
    row["state"] = STATE_CODES["writing"]
    st[...] = row

    cal = f.create_group("calibration")
    cid, cdate = _calibration_meta(spec)
    cal.attrs["id"] = cid
    cal.attrs["date"] = cdate
    cal.attrs["present"] = np.int8(spec.calibration_json is not None)
    text = (spec.calibration_json or "").encode("utf-8")
    # Fixed-length string scalar: plain h5py gives bytes, h5dump prints it.
    cal.create_dataset("json", data=np.bytes_(text) if text else np.bytes_(b"\0"),
                       dtype=f"S{max(1, len(text))}")

    _per_trigger(f, "triggers", (), TRIGGER_DTYPE)
    _per_trigger(f, "telemetry", (), TELEMETRY_DTYPE)

    rigs = f.create_group("rigs")
    sdt = status_dtype()
    z = spec.compression
    for r in spec.rigs:
        g = rigs.create_group(r.name)
        g.attrs["height_cm"] = np.float64(r.height_cm)
        g.attrs["identities"] = r.identities_json
        g.attrs["modulation_frequency"] = np.int64(r.modulation_frequency)
        g.attrs["valid_tof_rows"] = np.int64(min(TOF_VALID_ROWS, r.tof_shape[0]))
        _per_trigger(g, "colour", tuple(r.colour_shape), "u1", fill=0, chunk_rows=1, codec=z)
        tof = g.create_group("tof")
        _per_trigger(tof, "distance", tuple(r.tof_shape), "<f4", fill=np.nan, chunk_rows=1, codec=z)
        _per_trigger(tof, "amplitude", tuple(r.tof_shape), "<f4", fill=np.nan, chunk_rows=1, codec=z)
        _per_trigger(tof, "header", (r.tof_header_len,), "<f4", fill=np.nan, chunk_rows=1)
        _per_trigger(g, "status", (), sdt, fill=STATUS_CODES["missing"])
        _per_trigger(g, "t_ns", (), "<i8")
        _per_trigger(g, "flash_fired", (), "u1")

    if spec.depthcam:
        d = f.create_group("depthcam")
        _per_trigger(d, "rgb", tuple(spec.depth_rgb_shape), "u1", fill=0, chunk_rows=1, codec=z)
        _per_trigger(d, "depth_mm", tuple(spec.depth_shape), "<f4", fill=np.nan, chunk_rows=1, codec=z)
        _per_trigger(d, "levels", tuple(spec.depth_shape), "u1", fill=0, chunk_rows=1, codec=z)
        _per_trigger(d, "status", (), sdt, fill=STATUS_CODES["missing"])
        _per_trigger(d, "t_ns", (), "<i8")
        _per_trigger(d, "frame_id", (), "<i8")
        _per_trigger(d, "t_device_us", (), "<i8")

    f.create_dataset("plants", shape=(0,), maxshape=(spec.max_plants,), dtype=PLANT_DTYPE,
                     chunks=(min(64, spec.max_plants),))
    f.create_dataset("events", shape=(0,), maxshape=(spec.max_events,), dtype=event_dtype(),
                     chunks=(min(ROW_CHUNK, spec.max_events),))


def per_trigger_paths(spec_rigs: list[str], depthcam: bool) -> list[str]:
    """Every dataset that has one row per trigger (all grow together)."""
    paths = ["triggers", "telemetry"]
    for name in spec_rigs:
        base = f"rigs/{name}"
        paths += [f"{base}/colour", f"{base}/tof/distance", f"{base}/tof/amplitude",
                  f"{base}/tof/header", f"{base}/status", f"{base}/t_ns", f"{base}/flash_fired"]
    if depthcam:
        paths += ["depthcam/rgb", "depthcam/depth_mm", "depthcam/levels", "depthcam/status",
                  "depthcam/t_ns", "depthcam/frame_id", "depthcam/t_device_us"]
    return paths
