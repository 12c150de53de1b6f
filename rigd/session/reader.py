"""Typed, read-only access to a session file — finished, still being written, or crashed.

Files are opened with ``swmr=True`` so a live file (and one left by a killed
writer) opens without ``h5clear``; :meth:`SessionReader.refresh` picks up rows
the writer committed since. Row counts are the *committed* count from
``/status`` (never more than any dataset's extent), so a reader never sees a
half-written trigger.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rigd.session import layout as L
from rigd.session.errors import SessionDamaged, SessionError

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
PARTIAL_SUFFIX = L.PARTIAL_SUFFIX  # a live session's name ends so (for readers that follow one)


def _text(v) -> str:
    if isinstance(v, (bytes, np.bytes_)):
        return bytes(v).rstrip(b"\0").decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.shape == ():
        return _text(v[()])
    return "" if v is None else str(v)


def _superblock_offset(p: Path) -> int | None:
    # The superblock sits at 0, 512, 1024, 2048, ... (after an optional user block).
    size = p.stat().st_size
    with p.open("rb") as fh:
        off = 0
        while off + 8 <= size:
            fh.seek(off)
            if fh.read(8) == HDF5_SIGNATURE:
                return off
            off = 512 if off == 0 else off * 2
    return None


def stored_eof(p: Path, sb_off: int, *, even_if_open: bool = False) -> int | None:
    """End-of-file address a version 2/3 superblock of a *closed* file records, else None.

    A SWMR read open skips HDF5's own "truncated file" check, so we do it here.
    Files still flagged open-for-write (live, or crashed) are skipped: their
    stored EOF may run ahead of what is on disk until the writer closes.
    Layout: signature(8) version(1) sizeof_offsets(1) sizeof_lengths(1) flags(1)
    base_address, superblock_extension, end_of_file, root_header (each sizeof_offsets).
    """
    with p.open("rb") as fh:
        fh.seek(sb_off + 8)
        head = fh.read(4)
        if len(head) < 4 or head[0] not in (2, 3) or head[1] not in (4, 8) or (head[3] != 0 and not even_if_open):
            return None
        so = head[1]
        addrs = fh.read(3 * so)
        if len(addrs) < 3 * so:
            return None
        base = int.from_bytes(addrs[0:so], "little")
        eof = int.from_bytes(addrs[2 * so:3 * so], "little")
        return base + eof


# HDF5's SWMR readers retry a metadata block whose checksum fails (it may be
# mid-write) with exponential backoff; the default of 100 attempts makes a
# corrupt file hang for hours (measured: 16 attempts 2 ms, 32 attempts 4 s,
# 64 never returned). 20 keeps the retry window for live files but bounds it.
SWMR_READ_ATTEMPTS = 20


def _hdf5_lib():
    """The HDF5 shared library h5py itself loaded (for the one call h5py does not wrap)."""
    import ctypes
    import os

    # Called after h5py is imported, so its libhdf5 is mapped into this process.
    with open("/proc/self/maps") as fh:
        libs = sorted({ln.split()[-1] for ln in fh if "libhdf5" in ln and "libhdf5_hl" not in ln
                       and ln.split()[-1].startswith("/")})
    for lib in libs:
        if os.path.basename(lib).startswith("libhdf5"):
            return ctypes.CDLL(lib)
    return None


def _open_swmr_bounded(p: Path):
    """``h5py.File(p, 'r', swmr=True)`` with bounded metadata retries and no chunk cache."""
    import ctypes

    import h5py

    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_LATEST, h5py.h5f.LIBVER_LATEST)
    mdc, nslots, _nbytes, w0 = fapl.get_cache()
    fapl.set_cache(mdc, nslots, 0, w0)
    try:
        lib = _hdf5_lib()
        if lib is not None:
            lib.H5Pset_metadata_read_attempts(ctypes.c_int64(fapl.id), ctypes.c_uint(SWMR_READ_ATTEMPTS))
    except (OSError, AttributeError):
        pass  # unbounded retries, as plain h5py would do
    fid = h5py.h5f.open(str(p).encode(), h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ, fapl=fapl)
    return h5py.File(fid)


def open_h5(path, mode: str = "r"):
    """Open an HDF5 file the way the session tools need, mapping failures to SessionError."""
    import h5py

    from rigd.session.codecs import load_plugins

    load_plugins()  # compressed image datasets (storage.compression) read without the caller's import

    p = Path(path)
    if not p.exists():
        raise SessionError(f"{p}: no such file")
    if not p.is_file():
        raise SessionError(f"{p}: not a file")
    sb = _superblock_offset(p) if p.stat().st_size else None
    if sb is None:
        raise SessionError(f"{p}: not an HDF5 file (no HDF5 signature)")
    eof, size = stored_eof(p, sb), p.stat().st_size
    if eof is not None and size < eof:
        raise SessionDamaged(f"{p}: truncated file: {size} bytes, its HDF5 superblock says {eof}; the copy or "
                           f"the write was cut short")
    errors = []
    if mode == "r":
        try:
            return _open_swmr_bounded(p)
        except OSError as exc:
            errors.append(str(exc))
    try:
        return h5py.File(p, mode, rdcc_nbytes=0)
    except OSError as exc:
        errors.append(str(exc))
    text = " / ".join(errors)
    if "truncated" in text:
        raise SessionDamaged(f"{p}: truncated file (shorter than its HDF5 superblock says): the copy or "
                           f"the write was cut short")
    if "already open for write" in text:
        raise SessionDamaged(f"{p}: left open by a writer that did not close it (crashed?)",
                           hint=f"run `rigd session recover {p}`")
    raise SessionError(f"{p}: cannot open as HDF5: {errors[-1]}")


def check_format(f, p) -> int:
    """Raise SessionError unless ``f`` is a rigd session this code can read; returns its version."""
    fmt = _text(f.attrs.get("format")) if "format" in f.attrs else None
    if fmt != L.FORMAT:
        what = "no 'format' attribute" if fmt is None else f"format is {fmt!r}"
        raise SessionError(f"{p}: not a rigd session ({what}, expected {L.FORMAT!r})")
    try:
        ver = int(f.attrs["format_version"])
    except (KeyError, TypeError, ValueError):
        raise SessionError(f"{p}: rigd session without a valid integer 'format_version'") from None
    if ver > L.FORMAT_VERSION:
        raise SessionError(f"{p}: session format_version {ver} is newer than this rigd reads "
                           f"(format_version {L.FORMAT_VERSION})", hint="update rigd to read it")
    if ver < 1:
        raise SessionError(f"{p}: invalid format_version {ver}")
    return ver


@dataclass
class SessionInfo:
    format_version: int
    session_id: str
    row_id: str
    operator: str
    note: str
    started_utc: str
    stopped_utc: str | None
    stopped_reason: str | None
    software_version: str
    host: str
    config: dict
    trigger_mode: str
    interval: float
    recovered: bool
    recovered_utc: str | None
    rigs: list[str] = field(default_factory=list)
    depthcam: bool = False
    compression: str = "none"  # storage.compression of the image datasets (rigd.session.codecs)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class RigReader:
    """One rig's datasets; frame accessors take the trigger row index."""

    def __init__(self, session: SessionReader, name: str):
        g = session.file["rigs"][name]
        self._s = session
        base = f"rigs/{name}/"
        self.name = name
        self.height_cm = float(g.attrs.get("height_cm", 0.0))
        self.identities = json.loads(_text(g.attrs.get("identities", "{}")) or "{}")
        self.modulation_frequency = int(g.attrs.get("modulation_frequency", 0))
        self.valid_tof_rows = int(g.attrs.get("valid_tof_rows", 48))
        self._ds = {k: session._ds[base + k] for k in ("colour", "tof/distance", "tof/amplitude",
                                                        "tof/header", "status", "t_ns", "flash_fired")}

    def _frame(self, key: str, i: int) -> np.ndarray:
        n = self._s.n_triggers
        if not -n <= i < n:
            raise IndexError(f"trigger row {i} out of range (session has {n} committed triggers)")
        return self._ds[key][i % n]

    def colour(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB; zeros where the frame was missing."""
        return self._frame("colour", i)

    def tof_distance(self, i: int) -> np.ndarray:
        """(50, 64) float32 m; NaN where missing. Rows >= valid_tof_rows are raw, not optics."""
        return self._frame("tof/distance", i)

    def tof_amplitude(self, i: int) -> np.ndarray:
        return self._frame("tof/amplitude", i)

    def tof_header(self, i: int) -> np.ndarray:
        return self._frame("tof/header", i)

    def _col(self, key):
        return self._ds[key][: self._s.n_triggers]

    @property
    def status(self) -> np.ndarray:
        """(N,) uint8 codes; names in :data:`rigd.session.layout.STATUS_NAMES`."""
        return np.asarray(self._col("status"), dtype=np.uint8)

    @property
    def status_names(self) -> list[str]:
        return [L.STATUS_NAMES.get(int(c), f"code{int(c)}") for c in self.status]

    @property
    def t_ns(self) -> np.ndarray:
        return self._col("t_ns")

    @property
    def flash_fired(self) -> np.ndarray:
        return self._col("flash_fired").astype(bool)

    def counts(self) -> dict[str, int]:
        return status_counts(self.status)


def status_counts(st: np.ndarray) -> dict[str, int]:
    """``{"frames": N, "ok": …, "late": …, "missing": …, "corrupt": …, "dropped": …}`` of a status column."""
    out = {"frames": int(st.size)}
    for name, code in L.STATUS_CODES.items():
        out[name] = int(np.count_nonzero(st == code))
    return out


class DepthReader:
    def __init__(self, session: SessionReader):
        self._s = session
        self._ds = {k.split("/", 1)[1]: ds for k, ds in session._ds.items() if k.startswith("depthcam/")}

    def _frame(self, key, i):
        n = self._s.n_triggers
        if not -n <= i < n:
            raise IndexError(f"trigger row {i} out of range (session has {n} committed triggers)")
        return self._ds[key][i % n]

    def rgb(self, i):
        return self._frame("rgb", i)

    def depth_mm(self, i):
        return self._frame("depth_mm", i)

    def levels(self, i):
        return self._frame("levels", i)

    @property
    def status(self):
        return np.asarray(self._ds["status"][: self._s.n_triggers], dtype=np.uint8)

    @property
    def frame_id(self):
        return self._ds["frame_id"][: self._s.n_triggers]

    def counts(self) -> dict[str, int]:
        return status_counts(self.status)


class SessionReader:
    def __init__(self, path):
        self.path = Path(path)
        self.file = open_h5(self.path)
        try:
            self.format_version = check_format(self.file, self.path)
            self._swmr = bool(self.file.swmr_mode)
            self.info = self._read_info()
            self.rigs = [r for r in self.info.rigs if r in self.file.get("rigs", {})]
            self._ds = {p: self.file[p] for p in L.per_trigger_paths(self.rigs, "depthcam" in self.file)}
            for p in ("status", "events", "plants"):
                self._ds[p] = self.file[p]
            self._rows = [self._ds[p] for p in L.per_trigger_paths(self.rigs, "depthcam" in self.file)]
            self._rig_readers: dict[str, RigReader] = {}
            self._depth = DepthReader(self) if "depthcam" in self.file else None
            self._read_counts()
        except SessionError:
            self.file.close()
            raise
        except (KeyError, OSError, ValueError) as exc:
            self.file.close()
            raise SessionDamaged(f"{self.path}: damaged rigd session: {exc}") from None

    def _read_info(self) -> SessionInfo:
        a = self.file.attrs
        try:
            config = json.loads(_text(a.get("config", "{}")) or "{}")
        except ValueError:
            config = {"_unparsed": _text(a.get("config"))}
        try:
            rigs = json.loads(_text(a.get("rigs", "[]")))
        except ValueError:
            rigs = []
        if not rigs and "rigs" in self.file:
            rigs = sorted(self.file["rigs"].keys())
        return SessionInfo(
            format_version=int(a["format_version"]), session_id=_text(a.get("session_id")),
            row_id=_text(a.get("row_id")), operator=_text(a.get("operator")), note=_text(a.get("note")),
            started_utc=_text(a.get("started_utc")), stopped_utc=_text(a.get("stopped_utc")) or None,
            stopped_reason=_text(a.get("stopped_reason")) or None,
            software_version=_text(a.get("software_version")), host=_text(a.get("host")),
            config=config, trigger_mode=_text(a.get("trigger_mode")),
            interval=float(a.get("interval", float("nan"))), recovered=bool(int(a.get("recovered", 0))),
            recovered_utc=_text(a.get("recovered_utc")) or None, rigs=rigs,
            depthcam=bool(int(a.get("depthcam", 0))), compression=_text(a.get("compression")) or "none")

    def _read_counts(self) -> None:
        st = self._ds["status"][0]
        self.status = {k: (int(st[k]) if k not in ("stopped_reason", "state") else None)
                       for k in st.dtype.names}
        self.status["state"] = L.STATE_NAMES.get(int(st["state"]), f"code{int(st['state'])}")
        self.status["stopped_reason"] = _text(st["stopped_reason"]) or None
        extents = [ds.shape[0] for ds in self._rows]
        self.committed = int(st["n_triggers"])
        self.n_triggers = min([self.committed, *extents])
        self.n_events = min(int(st["n_events"]), self._ds["events"].shape[0])
        self.n_plants = min(int(st["n_plants"]), self._ds["plants"].shape[0])

    def refresh(self) -> int:
        """Pick up what a live writer committed since; returns the new ``n_triggers``."""
        if self._swmr:
            for ds in self._ds.values():
                ds.refresh()
        self._read_counts()
        return self.n_triggers

    def rig(self, name: str) -> RigReader:
        if name not in self.rigs:
            raise SessionError(f"{self.path}: no rig {name!r} (rigs: {', '.join(self.rigs) or 'none'})")
        if name not in self._rig_readers:
            self._rig_readers[name] = RigReader(self, name)
        return self._rig_readers[name]

    @property
    def depthcam(self) -> DepthReader | None:
        return self._depth

    @property
    def triggers(self) -> np.ndarray:
        return self._ds["triggers"][: self.n_triggers]

    @property
    def telemetry(self) -> np.ndarray:
        return self._ds["telemetry"][: self.n_triggers]

    @property
    def events(self) -> np.ndarray:
        return self._ds["events"][: self.n_events]

    def event_list(self) -> list[dict]:
        return [dict(t_utc_ns=int(e["t_utc_ns"]), t_monotonic_ns=int(e["t_monotonic_ns"]),
                     level=L.LEVEL_NAMES.get(int(e["level"]), "?"), source=_text(e["source"]),
                     message=_text(e["message"])) for e in self.events]

    def plant_list(self) -> list[dict]:
        """Used plant rows as dicts with text fields decoded, in slot order."""
        return [dict(slot=int(p["slot"]), plant_id=_text(p["plant_id"]), rig=_text(p["rig"]),
                     first_trigger=int(p["first_trigger"]), last_trigger=int(p["last_trigger"]),
                     decode_count=int(p["decode_count"]), quality=float(p["quality"])) for p in self.plants]

    @property
    def plants(self) -> np.ndarray:
        """Used plant rows (empty ``plant_id`` = unused slot), with their slot numbers in ``slot``."""
        rows = self._ds["plants"][: self.n_plants]
        used = np.flatnonzero(rows["plant_id"] != b"")
        out = np.zeros(used.size, dtype=L.PLANT_DTYPE.descr + [("slot", "<i8")])
        for name in L.PLANT_DTYPE.names:
            out[name] = rows[name][used]
        out["slot"] = used
        return out

    @property
    def calibration(self) -> dict | None:
        g = self.file.get("calibration")
        if g is None or not int(g.attrs.get("present", 0)):
            return None
        text = _text(g["json"][()])
        try:
            return json.loads(text)
        except ValueError:
            return {"_unparsed": text}

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> SessionReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_session(path) -> SessionReader:
    """Open a rigd session file for reading (also while it is being written)."""
    return SessionReader(path)
