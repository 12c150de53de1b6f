"""The SWMR session writer: a bounded queue feeding one writer thread.

The trigger loop calls :meth:`SessionWriter.submit` and never waits on disk:
when the queue is full the trigger is counted as dropped, an event is logged
and ``submit`` returns False (the trigger still gets a row, status
``dropped``, so indexes are never skipped). ``event()`` and ``set_plant()``
also never block; the writer thread drains them.

Commit protocol per flush: data rows -> ``flush()`` -> ``/status.n_triggers``
-> ``flush()`` (-> ``os.fsync`` every ``fsync_every`` triggers, else a write-out
started without waiting, writeback.py). So every row below the committed count
was on disk before the count said so, and a reader or recovery after SIGKILL
trusts exactly those rows. With a codec, encoder threads compress the frames of
the next queued triggers meanwhile (encode.py); the writes stay in trigger order. Datasets grow in steps of
``extend_step`` rows (fewer metadata writes per flush); rows past the
committed count read as fill values and are cut off at close / recovery.
"""

from __future__ import annotations

import collections
import os
import queue
import re
import shutil
import socket
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import errno

import numpy as np

from rigd.session import layout as L
from rigd.session.encode import AHEAD_TRIGGERS, ChunkEncoder, default_threads
from rigd.session.writeback import start_writeback
from rigd.session.errors import SessionError
from rigd.session.lock import SessionLock
from rigd.session.rows import ChunkRows
from rigd.session.records import DepthRecord, RigFrame, TriggerRecord

_ROW_ID_RE = re.compile(L.ROW_ID_PATTERN)
_DROP_MARKS_MAX = 100_000


def utc_iso(t_ns: int) -> str:
    dt = datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc)
    return dt.strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def make_session_id(row_id: str, t_utc_ns: int) -> str:
    """``20261213T130501Z_R12``: UTC start second + row id."""
    dt = datetime.fromtimestamp(t_utc_ns / 1e9, tz=timezone.utc)
    return f"{dt:%Y%m%dT%H%M%SZ}_{row_id}"


def reserve_path(directory: Path, session_id: str) -> Path:
    """The close reserve beside a session being written (CLOSE_RESERVE_BYTES)."""
    return Path(directory) / f".{session_id}.close-reserve"


def default_free_bytes(directory: Path) -> int:
    """Free bytes on the filesystem that holds (or will hold) ``directory``: the one free-space query."""
    p = Path(directory)
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def below_floor(directory: Path, min_free_mb: float, free_bytes: Callable[[Path], int] | None = None
                ) -> str | None:
    """The one start-of-session disk check: None when at least ``min_free_mb`` is free, else why not."""
    free = (free_bytes or default_free_bytes)(directory) / 1e6
    if free >= min_free_mb:
        return None
    return f"{directory}: only {free:.0f} MB free, below the floor of {min_free_mb:.0f} MB (storage.min_free_mb)"


def writer_options(storage) -> dict:
    """``SessionWriter`` keyword arguments from a ``rigd.config.StorageConfig`` (the daemon's one mapping)."""
    flush_every = 1 if storage.flush == "per-trigger" else int(storage.flush_every)
    return dict(flush_every=flush_every, fsync_every=int(storage.fsync_every),
                min_free_mb=float(storage.min_free_mb), queue_size=int(storage.queue_size))


@dataclass
class _Item:
    seq: int
    trigger: TriggerRecord
    frames: dict
    depth: DepthRecord | None
    submitted_ns: int
    chunks: dict = field(default_factory=dict)  # ChunkRows -> Future of its frame's encoded chunk


class _Stop(Exception):
    """Internal: the writer stops early (disk low)."""


# Space kept back so that a full disk still lets the file be closed valid: a file of this
# size is allocated beside the session and deleted when the disk fills up (ENOSPC), which
# frees room for the metadata the close writes.
CLOSE_RESERVE_BYTES = 2 * 1024 * 1024
# The free-space check stops the scan while this many more triggers (of the size the last
# ones took) would still fit above the floor: the one being written and the next.
HEADROOM_TRIGGERS = 2
_HDF5_OVERHEAD = 1.1  # chunk index and metadata on top of the frames' own bytes


def is_disk_full(exc: BaseException) -> bool:
    """ENOSPC, also when HDF5 reports it inside its own (multi-line) error text."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(exc)
    return "No space left on device" in text or "errno = 28" in text or "Disk quota exceeded" in text


def _item_bytes(item: "_Item") -> int:
    """The bytes a trigger's frames take, before compression."""
    n = 0
    for fr in item.frames.values():
        for a in (fr.colour, fr.tof_distance, fr.tof_amplitude, fr.tof_header):
            n += getattr(a, "nbytes", 0)
    if item.depth is not None:
        for a in (item.depth.rgb, item.depth.depth_mm, item.depth.levels):
            n += getattr(a, "nbytes", 0)
    return n


class SessionWriter:
    """Write one session file. See docs/session-format.md and docs/ARCHITECTURE.md.

    Optional extras beyond the contract: ``free_bytes(directory) -> int`` (the
    free-space query, injectable for tests), ``disk_check_every`` (triggers
    between free-space checks), ``before_write(trigger)`` (called in the writer
    thread before each trigger is written), ``on_commit(n)`` (called after each
    commit with the committed trigger count), ``session_id`` (explicit id),
    ``event_buffer`` (size of the pending-event buffer), ``extend_step`` (rows
    the datasets grow by at a time), ``encode_threads`` (threads compressing frames
    ahead of the writer thread, rigd/session/encode.py; 0 = the writer thread compresses),
    ``writeback`` (start the kernel's write-out after each commit, rigd/session/writeback.py).
    """

    def __init__(self, directory, spec: L.SessionSpec, flush_every: int = 1, fsync_every: int = 0,
                 min_free_mb: float = 2048, queue_size: int = 64, *,
                 free_bytes: Callable[[Path], int] | None = None, disk_check_every: int = 10,
                 before_write: Callable[[TriggerRecord], None] | None = None,
                 on_commit: Callable[[int], None] | None = None,
                 session_id: str | None = None, event_buffer: int = 1024, poll_s: float = 0.05,
                 extend_step: int = 16, encode_threads: int | None = None, writeback: bool = True):
        if flush_every < 1:
            raise ValueError("flush_every must be >= 1")
        if fsync_every < 0:
            raise ValueError("fsync_every must be >= 0")
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        self.directory = Path(directory)
        self.spec = spec
        self.flush_every = int(flush_every)
        self.fsync_every = int(fsync_every)
        self.min_free_mb = float(min_free_mb)
        self.queue_size = int(queue_size)
        self._free_bytes = free_bytes or default_free_bytes
        self.disk_check_every = max(1, int(disk_check_every))
        self._before_write = before_write
        self._on_commit = on_commit
        self._requested_id = session_id
        self._event_cap = int(event_buffer)
        self._poll_s = poll_s
        self.extend_step = max(1, int(extend_step))
        self._extent = 0
        self.encode_threads = default_threads() if encode_threads is None else max(0, int(encode_threads))
        self._encoder: ChunkEncoder | None = None
        self.writeback = bool(writeback)
        self._ahead: collections.deque[_Item] = collections.deque()  # taken from the queue, compressing

        self.session_id: str | None = None
        self.path: Path | None = None  # current name (.partial while writing)
        self.final_path: Path | None = None
        self.stopped_reason: str | None = None
        self.error: BaseException | None = None

        self._rig_names = [r.name for r in spec.rigs]
        self._rig_set = set(self._rig_names)
        self._q: queue.Queue[_Item] = queue.Queue(maxsize=self.queue_size)
        self._lock = threading.Lock()
        self._seq = 0
        self._accepting = False
        self._closing = threading.Event()
        self._done = threading.Event()
        self._commit_cv = threading.Condition()
        self._thread: threading.Thread | None = None
        self._file = None
        self._flock: SessionLock | None = None

        self._events: list[tuple] = []
        self._plants: dict[int, tuple] = {}
        self._drop_marks: collections.deque = collections.deque()
        self.dropped = 0
        self.drop_marks_lost = 0
        self.events_lost = 0
        self.rejected = 0
        self._n = 0  # rows written (extent)
        self._committed = 0  # rows vouched for by /status (on disk before the count was)
        self._n_events = 0
        self._n_plants = 0
        self._since_flush = 0
        self._since_fsync = 0
        self._last_write_ms = 0.0
        self._last_flush_ms = 0.0
        self._free_mb = float("nan")
        self._trigger_bytes = 0  # the largest trigger so far, with HDF5 overhead
        self._budget = 0         # bytes above floor + headroom at the last check, less what was written since
        self._reserve: Path | None = None

    # ---------------------------------------------------------------- start
    def _check_spec(self) -> None:
        if not _ROW_ID_RE.match(self.spec.row_id or ""):
            raise SessionError(f"row_id {self.spec.row_id!r}: use {L.ROW_ID_RULE}")
        if len(self._rig_set) != len(self._rig_names):
            raise SessionError(f"rig names are not unique: {self._rig_names}")
        for r in self.spec.rigs:
            if not re.match(r"^[A-Za-z0-9_-]{1,16}$", r.name):
                raise SessionError(f"rig name {r.name!r}: use 1-16 letters, digits, '_' or '-'")

    def _check_free(self) -> float:
        try:
            free = self._free_bytes(self.directory) / 1e6
        except OSError as exc:
            raise SessionError(f"{self.directory}: cannot read free space: {exc.strerror or exc}") from None
        self._free_mb = free
        return free

    def _paths(self, sid: str) -> tuple[Path, Path, Path]:
        d = self.directory
        return d / f"{sid}.h5{L.PARTIAL_SUFFIX}", d / f"{sid}.h5", d / f"{sid}.lock"

    def start(self) -> Path:
        """Create ``<dir>/<session_id>.h5.partial`` + lock, the full layout, switch SWMR on."""
        import h5py

        from rigd import __version__

        if self._thread is not None:
            raise RuntimeError("SessionWriter.start() called twice")
        self._check_spec()
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SessionError(f"{self.directory}: cannot create session directory: {exc.strerror}") from None
        if not os.access(self.directory, os.W_OK):
            raise SessionError(f"{self.directory}: session directory is not writable")
        free = self._check_free()
        if free < self.min_free_mb:
            raise SessionError(below_floor(self.directory, self.min_free_mb, lambda d: int(free * 1e6)),
                               hint="free some space or lower storage.min_free_mb")

        t_utc = time.time_ns()
        sid = self._requested_id
        if sid is None:
            base = make_session_id(self.spec.row_id, t_utc)
            sid, k = base, 1
            while any(p.exists() for p in self._paths(sid)):
                k += 1
                sid = f"{base}-{k}"
        partial, final, lockp = self._paths(sid)
        self._flock = SessionLock(lockp)
        self._flock.acquire()
        try:
            for p in (final, partial):
                if p.exists():
                    what = "an unfinished (crashed?) session: run `rigd session recover`" \
                        if p == partial else "a finished session"
                    raise SessionError(f"{p}: already exists ({what}); refusing to overwrite")
            try:
                f = h5py.File(partial, "w", libver=L.LIBVER)
            except OSError as exc:
                raise SessionError(f"{partial}: cannot create: {exc}") from None
            try:
                L.create_layout(f, self.spec, session_id=sid, started_utc=utc_iso(t_utc),
                                started_utc_ns=t_utc, software_version=__version__,
                                host=socket.gethostname())
                f.swmr_mode = True
                f.flush()
            except BaseException:
                f.close()
                partial.unlink(missing_ok=True)
                raise
        except BaseException:
            self._flock.release()
            raise
        self._file = f
        self._bind(f)
        self.session_id, self.path, self.final_path = sid, partial, final
        self._reserve = reserve_path(self.directory, sid)
        try:
            fd = os.open(self._reserve, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600)
            try:
                os.posix_fallocate(fd, 0, CLOSE_RESERVE_BYTES)
            finally:
                os.close(fd)
        except OSError as exc:
            self._release_reserve()
            f.close()
            partial.unlink(missing_ok=True)
            self._flock.release()
            raise SessionError(f"{self.directory}: no room for a session ({exc.strerror or exc})",
                               hint="free some space") from None
        self._accepting = True
        self._thread = threading.Thread(target=self._run, name=f"session-writer-{sid}", daemon=True)
        self._thread.start()
        return partial

    def _bind(self, f) -> None:
        from rigd.session.codecs import codec

        paths = L.per_trigger_paths(self._rig_names, self.spec.depthcam)
        z = codec(self.spec.compression)
        self._cols = {p: ChunkRows(f[p], z.encoder(f[p].dtype.itemsize)) for p in paths}
        self._ds_status = f["status"]
        self._ds_events = f["events"]
        self._ds_plants = f["plants"]
        c = self._cols
        self._rig_ds = {r.name: (r, *(c[f"rigs/{r.name}/{k}"] for k in (
            "colour", "tof/distance", "tof/amplitude", "tof/header", "status", "t_ns", "flash_fired")))
            for r in self.spec.rigs}
        if self.spec.depthcam:
            self._depth_ds = tuple(c[f"depthcam/{k}"] for k in ("rgb", "depth_mm", "levels", "status", "t_ns",
                                                                "frame_id", "t_device_us"))
        self._small = [col for col in c.values() if col.buf is not None]
        if self.encode_threads and any(col.encode is not None for col in c.values()):
            self._encoder = ChunkEncoder(self.encode_threads)
        self._trig_row = np.zeros(1, dtype=L.TRIGGER_DTYPE)
        self._tele_row = np.zeros(1, dtype=L.TELEMETRY_DTYPE)
        self._status_row = np.zeros(1, dtype=self._ds_status.dtype)

    # -------------------------------------------------------- caller side
    def submit(self, trigger: TriggerRecord, frames: dict[str, RigFrame],
               depth: DepthRecord | None = None) -> bool:
        """Queue one trigger; never blocks. False = not written (dropped or writer stopped)."""
        for name in frames:
            if name not in self._rig_set:
                raise ValueError(f"unknown rig {name!r}; this session has {self._rig_names}")
        now = time.monotonic_ns()
        with self._lock:
            if not self._accepting:
                self.rejected += 1
                return False
            item = _Item(self._seq, trigger, frames, depth, now)
            self._seq += 1
            try:
                self._q.put_nowait(item)
                return True
            except queue.Full:
                self.dropped += 1
                if len(self._drop_marks) < _DROP_MARKS_MAX:
                    self._drop_marks.append(item)
                    item.frames, item.depth = {}, None  # keep only the trigger record
                else:
                    self.drop_marks_lost += 1
                self._event_locked("warning", "session.writer",
                                   f"queue full ({self.queue_size}): trigger {trigger.index} dropped "
                                   f"(total dropped {self.dropped})")
                return False

    def event(self, level: str = "info", source: str = "", message: str = "") -> bool:
        """Log an event into ``/events``; thread-safe, never blocks. False = buffer full (counted)."""
        if level not in L.LEVEL_CODES:
            raise ValueError(f"event level {level!r}: use one of {sorted(L.LEVEL_CODES)}")
        with self._lock:
            return self._event_locked(level, source, message)

    def _event_locked(self, level: str, source: str, message: str) -> bool:
        if len(self._events) >= self._event_cap:
            self.events_lost += 1
            return False
        self._events.append((time.time_ns(), time.monotonic_ns(), L.LEVEL_CODES[level], source, message))
        return True

    def set_plant(self, slot: int, plant_id: str, rig: str, first_trigger: int, last_trigger: int,
                  decode_count: int, quality: float) -> None:
        """Create or update plant row ``slot`` (0 <= slot < max_plants); never blocks."""
        if not 0 <= slot < self.spec.max_plants:
            raise ValueError(f"plant slot {slot} outside 0..{self.spec.max_plants - 1}")
        rec = (L.fixed_bytes(str(plant_id), L.PLANT_ID_LEN), L.fixed_bytes(str(rig), L.RIG_NAME_LEN),
               int(first_trigger), int(last_trigger), int(decode_count), float(quality), time.time_ns())
        with self._lock:
            self._plants[slot] = rec

    def stats(self) -> dict:
        return dict(queue_depth=self._queued(), dropped=self.dropped, written=self._n,
                    committed=self._committed, last_write_ms=self._last_write_ms,
                    last_flush_ms=self._last_flush_ms, free_mb=self._free_mb,
                    events_lost=self.events_lost, rejected=self.rejected,
                    stopped_reason=self.stopped_reason)

    def _queued(self) -> int:
        """Triggers accepted but not yet written (the queue and those taken ahead to compress)."""
        return self._q.qsize() + len(self._ahead)

    @property
    def running(self) -> bool:
        return self._thread is not None and not self._done.is_set()

    def wait_committed(self, n: int, timeout_s: float) -> bool:
        """Wait until at least ``n`` triggers are committed (or the writer stopped)."""
        with self._commit_cv:
            return self._commit_cv.wait_for(lambda: self._committed >= n or self._done.is_set(),
                                            timeout=timeout_s) and self._committed >= n

    def close(self, timeout_s: float = 120.0) -> Path:
        """Drain the queue, write stopped_utc, close and rename to ``<session_id>.h5``."""
        if self._thread is None:
            raise RuntimeError("SessionWriter.close() before start()")
        with self._lock:
            self._accepting = False
        self._closing.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise SessionError(f"{self.path}: writer did not finish within {timeout_s:.0f} s")
        return self.path

    def __enter__(self) -> SessionWriter:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._thread is not None and not self._done.is_set():
            self.close()

    # -------------------------------------------------------- writer thread
    def _run(self) -> None:
        try:
            while True:
                item = self._take()
                if item is not None:
                    self._write_marks(before_seq=item.seq)
                    self._write_trigger(item)
                    self._drain_side()
                    if self._since_flush >= self.flush_every:
                        self._commit()
                else:
                    self._write_marks(before_seq=None)
                    dirty = self._drain_side()
                    if dirty or self._since_flush:
                        self._commit()
                    if self._closing.is_set() and self._q.empty():
                        break
        except _Stop:
            pass
        except BaseException as exc:
            with self._lock:
                self._accepting = False
            if is_disk_full(exc):
                self._disk_full()
            else:  # keep the reason; the file stays .partial for `recover`
                self.error = exc
                self.stopped_reason = "write-error"
        finally:
            self._finish()

    def _take(self) -> _Item | None:
        """The next trigger to write (None after ``poll_s`` without one), and the encoding of the
        ones queued behind it started, so they compress while this one is written."""
        if self._ahead:
            item = self._ahead.popleft()
        else:
            try:
                item = self._q.get(timeout=self._poll_s)
            except queue.Empty:
                return None
            self._encode_ahead(item)
        while self._encoder is not None and len(self._ahead) < AHEAD_TRIGGERS:
            try:
                nxt = self._q.get_nowait()
            except queue.Empty:
                break
            self._encode_ahead(nxt)
            self._ahead.append(nxt)
        return item

    def _encode_ahead(self, item: _Item) -> None:
        if self._encoder is None:
            return
        for name, fr in item.frames.items():
            _, colour, dist, amp, *_ = self._rig_ds[name]
            for col, arr in ((colour, fr.colour), (dist, fr.tof_distance), (amp, fr.tof_amplitude)):
                self._encode_one(item, col, arr)
        if self.spec.depthcam and item.depth is not None:
            rgb, dmm, lev = self._depth_ds[:3]
            for col, arr in ((rgb, item.depth.rgb), (dmm, item.depth.depth_mm), (lev, item.depth.levels)):
                self._encode_one(item, col, arr)

    def _encode_one(self, item: _Item, col, arr) -> None:
        fut = self._encoder.submit(col, arr)
        if fut is not None:
            item.chunks[col] = fut

    def _disk_full(self) -> None:
        """The disk filled between checks: give back the reserve, keep what /status vouched for.

        Rows after the last commit may be half written; the file is cut back to the committed
        count and then closed normally, so every trigger a reader (or `rigd status`) was told
        about is in the closed file."""
        self._release_reserve()
        lost = self._n - self._committed + self._discard_queue()
        self._n = self._committed
        with self._lock:
            self.dropped += lost
            self._event_locked("error", "session.writer",
                               f"disk full in {self.directory}: stopped after {self._committed} triggers; "
                               f"{lost} not written")
        self.stopped_reason = "disk-full"

    def _discard_queue(self) -> int:
        """Empty the queue of triggers that will not be written; returns how many."""
        n = len(self._ahead)
        for item in self._ahead:
            for fut in item.chunks.values():
                fut.cancel()
        self._ahead.clear()
        while True:
            try:
                self._q.get_nowait()
                n += 1
            except queue.Empty:
                return n

    def _release_reserve(self) -> None:
        if self._reserve is not None:
            try:
                self._reserve.unlink()
            except FileNotFoundError:
                pass
            self._reserve = None

    def _write_marks(self, before_seq: int | None) -> None:
        while True:
            with self._lock:
                if not self._drop_marks or (before_seq is not None and self._drop_marks[0].seq > before_seq):
                    return
                mark = self._drop_marks.popleft()
            self._write_trigger(mark, dropped=True)

    def _disk_check(self) -> None:
        free = self._check_free()
        headroom = HEADROOM_TRIGGERS * self._trigger_bytes
        self._budget = int(free * 1e6 - self.min_free_mb * 1e6 - headroom)
        if self._budget < 0:
            with self._lock:
                self._accepting = False
            lost = 1 + self._discard_queue()  # the trigger being written now and the queued ones
            with self._lock:
                self.dropped += lost
                self._event_locked("error", "session.writer",
                                   f"disk low: {free:.0f} MB free < floor {self.min_free_mb:.0f} MB + room for "
                                   f"{HEADROOM_TRIGGERS} triggers of {self._trigger_bytes / 1e6:.1f} MB in "
                                   f"{self.directory}; stopping, {lost} queued triggers not written")
            self.stopped_reason = "disk-low"
            raise _Stop()

    def _write_trigger(self, item: _Item, dropped: bool = False) -> None:
        t_pick = time.monotonic_ns()
        trig = item.trigger
        if not dropped:
            if self._before_write is not None:
                self._before_write(trig)
            size = int(_item_bytes(item) * _HDF5_OVERHEAD)
            self._trigger_bytes = max(self._trigger_bytes, size)
            # Periodically, and at every trigger once the space left is within reach of the
            # bytes the triggers actually take.
            if self._n % self.disk_check_every == 0 or self._budget < size:
                self._disk_check()
            self._budget -= size
        n = self._n
        if n + 1 > self._extent:  # grow in steps: fewer object-header writes per flush
            self._extent = n + self.extend_step
            for col in self._cols.values():
                col.extend(self._extent)
        miss = L.STATUS_CODES["dropped" if dropped else "missing"]
        for name, (spec, colour, dist, amp, head, status, t_ns, flash) in self._rig_ds.items():
            fr = item.frames.get(name)
            if fr is None:
                status.put(n, miss)
                continue
            code = L.STATUS_CODES.get(fr.status)
            if code is None:
                self._event("error", f"{name}", f"trigger {trig.index}: unknown status {fr.status!r}")
                code = L.STATUS_CODES["corrupt"]
            bad = False
            bad |= not self._put(colour, n, fr.colour, spec.colour_shape, np.uint8, name, "colour", item)
            bad |= not self._put(dist, n, fr.tof_distance, spec.tof_shape, np.float32, name, "tof_distance", item)
            bad |= not self._put(amp, n, fr.tof_amplitude, spec.tof_shape, np.float32, name, "tof_amplitude", item)
            bad |= not self._put(head, n, fr.tof_header, (spec.tof_header_len,), np.float32, name,
                                 "tof_header", item)
            status.put(n, L.STATUS_CODES["corrupt"] if bad else code)
            t_ns.put(n, int(fr.t_ns))
            flash.put(n, 1 if fr.flash_fired else 0)
        if self.spec.depthcam:
            rgb, dmm, lev, dstat, dt, fid, tdev = self._depth_ds
            d = item.depth
            if d is None:
                dstat.put(n, miss)
            else:
                code = L.STATUS_CODES.get(d.status, L.STATUS_CODES["corrupt"])
                bad = not self._put(rgb, n, d.rgb, tuple(self.spec.depth_rgb_shape), np.uint8, "depthcam", "rgb", item)
                bad |= not self._put(dmm, n, d.depth_mm, tuple(self.spec.depth_shape), np.float32, "depthcam",
                                     "depth_mm", item)
                bad |= not self._put(lev, n, d.levels, tuple(self.spec.depth_shape), np.uint8, "depthcam",
                                     "levels", item)
                dstat.put(n, L.STATUS_CODES["corrupt"] if bad else code)
                dt.put(n, int(d.t_ns))
                fid.put(n, int(d.frame_id))
                tdev.put(n, int(d.t_device_us))
        t_done = time.monotonic_ns()
        r = self._trig_row
        r["index"], r["t_monotonic_ns"], r["t_utc_ns"] = trig.index, trig.t_monotonic_ns, trig.t_utc_ns
        r["controller_t_us"], r["position_mm"], r["ticks"] = trig.controller_t_us, trig.position_mm, trig.ticks
        r["skew_us"], r["late_ms"] = trig.skew_us, trig.late_ms
        r["submitted_ns"], r["written_ns"] = item.submitted_ns, t_done
        r["write_latency_ms"] = (t_done - item.submitted_ns) / 1e6
        r["dropped"] = 1 if dropped else 0
        self._cols["triggers"].put(n, r[0])
        self._last_write_ms = (t_done - t_pick) / 1e6
        t = self._tele_row
        t["index"] = trig.index
        t["queue_wait_ms"] = (t_pick - item.submitted_ns) / 1e6
        t["write_ms"] = self._last_write_ms
        t["prev_flush_ms"] = self._last_flush_ms
        t["queue_depth"] = self._queued()
        t["dropped_total"] = self.dropped
        t["events_lost_total"] = self.events_lost
        t["free_mb"] = self._free_mb
        self._cols["telemetry"].put(n, t[0])
        for col in self._small:
            col.write()
        self._n = n + 1
        self._since_flush += 1
        self._since_fsync += 1

    def _put(self, col, n, arr, shape, dtype, rig, what, item: _Item) -> bool:
        """Write one frame; False (and an event) when it has the wrong shape or type."""
        if arr is None:
            return True
        a = np.asarray(arr)
        if a.shape != tuple(shape) or a.dtype != dtype:
            self._event("error", rig, f"trigger {item.trigger.index}: {what} has shape {a.shape} {a.dtype}, "
                        f"expected {tuple(shape)} {np.dtype(dtype)}; stored as corrupt")
            return False
        if col.buf is None:
            fut = item.chunks.pop(col, None)  # compressed ahead (encode.py), else encoded here
            col.frame(n, a, None if fut is None else fut.result())  # one chunk per frame, straight to the file
        else:
            col.put(n, a)
        return True

    def _event(self, level, source, message) -> None:
        with self._lock:
            self._event_locked(level, source, message)

    def _drain_side(self) -> bool:
        with self._lock:
            events, self._events = self._events, []
            plants, self._plants = self._plants, {}
        if events:
            room = self.spec.max_events - self._n_events
            if len(events) > room:
                with self._lock:
                    self.events_lost += len(events) - room
                events = events[:room]
            if events:
                rows = np.zeros(len(events), dtype=self._ds_events.dtype)
                for i, (tu, tm, lv, src, msg) in enumerate(events):
                    rows[i] = (tu, tm, lv, L.fixed_bytes(str(src), L.SOURCE_LEN),
                               L.fixed_bytes(str(msg), L.MESSAGE_LEN))
                k = self._n_events
                self._ds_events.resize(k + len(rows), axis=0)
                self._ds_events[k:k + len(rows)] = rows
                self._n_events = k + len(rows)
        if plants:
            top = max(plants) + 1
            if top > self._ds_plants.shape[0]:
                self._ds_plants.resize(top, axis=0)
            for slot, rec in plants.items():
                self._ds_plants[slot] = rec
            self._n_plants = int(self._ds_plants.shape[0])
        return bool(events or plants)

    def _write_status(self, state: str, n_triggers: int) -> None:
        from h5py import h5s

        s = self._status_row
        s["n_triggers"] = n_triggers
        s["n_events"] = self._n_events
        s["n_plants"] = self._n_plants
        s["dropped"] = self.dropped
        s["events_lost"] = self.events_lost
        s["state"] = L.STATE_CODES[state]
        s["stopped_reason"] = L.fixed_bytes(self.stopped_reason or "", L.REASON_LEN)
        s["updated_utc_ns"] = time.time_ns()
        # The whole one-row dataset at once, low level: h5py's ds[0] = row builds a selection in Python.
        self._ds_status.id.write(h5s.ALL, h5s.ALL, s)

    def _commit(self, state: str = "writing", fsync: bool = False) -> None:
        """Rows to disk first, then the count that vouches for them (see module docstring)."""
        t0 = time.monotonic_ns()
        f = self._file
        f.flush()  # rows first ...
        self._write_status(state, self._n)
        f.flush()  # ... then the count (cheap: only /status is dirty now)
        if fsync or (self.fsync_every and self._since_fsync >= self.fsync_every):
            os.fsync(f.id.get_vfd_handle())
            self._since_fsync = 0
        elif self.writeback:
            start_writeback(f.id.get_vfd_handle())
        self._since_flush = 0
        self._last_flush_ms = (time.monotonic_ns() - t0) / 1e6
        with self._commit_cv:
            self._committed = self._n
            self._commit_cv.notify_all()
        if self._on_commit is not None:
            self._on_commit(self._n)

    def _finish(self) -> None:
        f = self._file
        with self._lock:
            self._accepting = False
        try:
            if f is not None and self.error is None:
                self._write_marks(before_seq=None)
                self._drain_side()
                self.stopped_reason = self.stopped_reason or "closed"
                stop_ns = time.time_ns()
                a = f.attrs
                a.modify("stopped_utc", np.bytes_(L.fixed_bytes(utc_iso(stop_ns), L.UTC_LEN)))
                a.modify("stopped_reason", np.bytes_(L.fixed_bytes(self.stopped_reason, L.REASON_LEN)))
                a.modify("n_triggers", np.int64(self._n))
                for col in self._cols.values():  # cut the pre-allocated tail
                    col.extend(self._n)
                self._commit(state="closed", fsync=True)
                f.close()
                self._file = None
                os.replace(self.path, self.final_path)
                dfd = os.open(self.directory, os.O_RDONLY)
                try:
                    os.fsync(dfd)
                finally:
                    os.close(dfd)
                self.path = self.final_path
        except BaseException as exc:
            self.error = self.error or exc
            self.stopped_reason = "write-error"
        finally:
            if self._file is not None:
                try:
                    self._file.close()
                except Exception:
                    pass
                self._file = None
            self._release_reserve()
            if self._encoder is not None:
                self._encoder.close()
            if self._flock is not None:
                self._flock.release()
            self._done.set()
            with self._commit_cv:
                self._commit_cv.notify_all()
