"""Check a session file, and make a crashed one whole again.

A SWMR writer killed mid-scan leaves the HDF5 superblock's "file open for
write" flags set: plain ``h5py.File(p, 'r')`` and h5dump refuse it. Recovery
clears them with ``h5clear -s`` (hdf5-tools), trims every per-trigger dataset
to the committed count, marks the file ``recovered`` and renames a
``.h5.partial`` to ``.h5``.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rigd.session import layout as L
from rigd.session.errors import SessionError
from rigd.session.lock import is_locked
from rigd.session.reader import SessionReader, _superblock_offset, _text, check_format, stored_eof
from rigd.session.writer import reserve_path, utc_iso

PARTIAL = ".h5.partial"


def lock_path_for(p: Path) -> Path:
    name = p.name
    sid = name[: -len(PARTIAL)] if name.endswith(PARTIAL) else p.stem
    return p.with_name(f"{sid}.lock")


def reserve_path_for(p: Path) -> Path:
    """The writer's close reserve beside session ``p`` (a crash leaves it behind)."""
    return reserve_path(p.parent, lock_path_for(p).stem)


def _plain_open_ok(p: Path) -> bool:
    import h5py

    try:
        h5py.File(p, "r").close()
        return True
    except OSError:
        return False


def clear_status_flags(p: Path) -> None:
    """``h5clear -s``: clear the superblock's write-access flags left by a killed writer."""
    tool = shutil.which("h5clear")
    if tool is None:
        raise SessionError(f"{p}: cannot recover: `h5clear` not found",
                           hint="install hdf5-tools (apt-get install hdf5-tools)")
    r = subprocess.run([tool, "-s", str(p)], capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        msg = (r.stderr or r.stdout).strip().splitlines()
        raise SessionError(f"{p}: h5clear -s failed: {msg[-1] if msg else 'exit ' + str(r.returncode)}",
                           exit_code=1)


@dataclass
class Truncation:
    """A file cut short: it ends at ``size`` bytes, its data reaches ``needed``; rows from
    ``first_lost_row`` on have bytes past the end (None: only unreferenced space is missing)."""

    size: int
    needed: int
    first_lost_row: int | None

    def text(self) -> str:
        lost = (f"triggers from {self.first_lost_row} on are cut off" if self.first_lost_row is not None
                else "no trigger data is in the missing part")
        return (f"truncated: the file ends at byte {self.size} but its data reaches byte {self.needed} "
                f"({self.needed - self.size} bytes missing); {lost}")


def find_truncation(f, p: Path, names) -> Truncation | None:
    """Chunks of the per-trigger datasets ``names`` that reach past the end of the file on disk."""
    size = p.stat().st_size
    needed, first_lost = size, None
    for name in names:
        ds = f[name]
        dsid = ds.id
        if ds.chunks is None:
            continue
        try:
            n_chunks = dsid.get_num_chunks()
        except (OSError, RuntimeError, ValueError):
            continue
        for i in range(n_chunks):
            info = dsid.get_chunk_info(i)
            if info.byte_offset is None:
                continue
            end = int(info.byte_offset) + int(info.size)
            if end > size:
                needed = max(needed, end)
                row = int(info.chunk_offset[0])
                first_lost = row if first_lost is None else min(first_lost, row)
    if needed == size:
        return None
    return Truncation(size, needed, first_lost)


@dataclass
class RecoverReport:
    path: Path
    n_triggers: int
    trimmed_rows: int
    was_open: bool
    renamed_from: Path | None
    n_events: int
    n_plants: int
    rig_counts: dict = field(default_factory=dict)
    nothing_to_do: bool = False
    truncation: Truncation | None = None

    def text(self) -> str:
        if self.nothing_to_do:
            return f"{self.path}: closed cleanly, {self.n_triggers} triggers; nothing to recover"
        lines = [f"{self.path}: recovered {self.n_triggers} intact triggers, "
                 f"{self.n_events} events, {self.n_plants} plants"]
        if self.truncation is not None:
            lines.append(f"  the file was {self.truncation.text()}: kept triggers 0..{self.n_triggers - 1}")
        if self.trimmed_rows:
            lines.append(f"  cut {self.trimmed_rows} row(s) past the last commit (pre-allocated or partly written)")
        if not self.was_open:
            lines.append("  the file was not left open; marked recovered anyway")
        if self.renamed_from is not None:
            lines.append(f"  renamed from {self.renamed_from.name}")
        for rig, c in self.rig_counts.items():
            lines.append(f"  {rig}: " + ", ".join(f"{k} {v}" for k, v in c.items() if v or k == "frames"))
        return "\n".join(lines)


def recover(path) -> RecoverReport:
    """Make a crashed session openable by plain h5py/h5dump; see module docstring."""
    import h5py

    from rigd.session.codecs import load_plugins

    load_plugins()

    p = Path(path)
    holder = is_locked(lock_path_for(p))
    if holder:
        raise SessionError(f"{p}: still being written by {holder}; recover only after the writer is gone")
    # Validate first (SWMR read works on a crashed file) and learn the committed count.
    try:
        with SessionReader(p) as r:
            intact = r.n_triggers
            n_events, n_plants = r.n_events, r.n_plants
            rigs, depth = r.rigs, r.depthcam is not None
            state = r.status["state"]
            cut = find_truncation(r.file, p, L.per_trigger_paths(rigs, depth))
    except (OSError, RuntimeError) as exc:
        raise SessionError(f"{p}: nothing can be recovered: the file's own structure is unreadable "
                           f"({str(exc).splitlines()[0]}); if it was cut short, its metadata was in the "
                           f"missing part", exit_code=1) from None
    if cut is not None:
        # The bytes past the cut are gone; give the file its length back (zeros) so HDF5 opens
        # it, and keep only the triggers whose every chunk lies before the cut.
        sb = _superblock_offset(p) or 0
        eoa = stored_eof(p, sb, even_if_open=True) or 0
        with p.open("r+b") as fh:
            fh.truncate(max(cut.needed, eoa))
        if cut.first_lost_row is not None:
            intact = min(intact, cut.first_lost_row)
    was_open = not _plain_open_ok(p)
    if not was_open and state == "closed" and not p.name.endswith(PARTIAL):
        return RecoverReport(p, intact, 0, False, None, n_events, n_plants, nothing_to_do=True)
    if was_open:
        clear_status_flags(p)
    trimmed = 0
    try:
        f = h5py.File(p, "r+")
    except OSError as exc:
        raise SessionError(f"{p}: cannot open for recovery after h5clear: {exc}", exit_code=1) from None
    with f:
        check_format(f, p)
        for name in L.per_trigger_paths(rigs, depth):
            ds = f[name]
            if ds.shape[0] > intact:
                trimmed = max(trimmed, ds.shape[0] - intact)
                ds.resize(intact, axis=0)
        if f["events"].shape[0] > n_events:
            f["events"].resize(n_events, axis=0)
        st = f["status"][0]
        st["n_triggers"] = intact
        st["n_events"] = n_events
        st["n_plants"] = n_plants
        st["state"] = L.STATE_CODES["recovered"]
        if not _text(st["stopped_reason"]):
            st["stopped_reason"] = b"crashed"
        f["status"][0] = st
        now = utc_iso(time.time_ns())
        a = f.attrs
        a.modify("recovered", np.int8(1))
        a.modify("recovered_utc", np.bytes_(L.fixed_bytes(now, L.UTC_LEN)))
        a.modify("n_triggers", np.int64(intact))
        if not _text(a.get("stopped_reason")):
            a.modify("stopped_reason", np.bytes_(L.fixed_bytes("crashed", L.REASON_LEN)))
        if not _text(a.get("stopped_utc")) and intact:
            last_utc = int(f["triggers"][intact - 1]["t_utc_ns"])
            a.modify("stopped_utc", np.bytes_(L.fixed_bytes(utc_iso(last_utc), L.UTC_LEN)))
        f.flush()
    renamed = None
    if p.name.endswith(PARTIAL):
        target = p.with_name(p.name[: -len(".partial")])
        if target.exists():
            raise SessionError(f"{p}: recovered in place; not renamed because {target.name} already exists")
        p.rename(target)
        renamed, p = p, target
    lock_path_for(p).unlink(missing_ok=True)  # stale lock of the dead writer (nobody holds it)
    reserve_path_for(p).unlink(missing_ok=True)  # and its close reserve (see SessionWriter)
    with SessionReader(p) as r:
        counts = {name: r.rig(name).counts() for name in r.rigs}
    return RecoverReport(p, intact, trimmed, was_open, renamed, n_events, n_plants, counts, truncation=cut)


@dataclass
class CheckReport:
    path: Path
    problems: list[str]
    notes: list[str]
    n_triggers: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


def check(path, *, read_data: bool = True, progress: bool = False) -> CheckReport:
    """Look for damage: crashed-not-recovered, inconsistent counts, unreadable chunks.

    Raises SessionError for files that are not (readable) sessions at all.
    """
    p = Path(path)
    problems: list[str] = []
    notes: list[str] = []
    live = is_locked(lock_path_for(p))
    try:
        return _check(p, live, problems, notes, read_data, progress)
    except (OSError, RuntimeError) as exc:
        problems.append(f"unreadable metadata: {str(exc).splitlines()[0]}")
        return CheckReport(p, problems, notes, 0)


def _check(p, live, problems, notes, read_data, progress) -> CheckReport:
    with SessionReader(p) as r:
        st = r.status
        n = r.n_triggers
        if live:
            notes.append(f"being written by {live}: checked the {n} triggers committed so far")
        elif st["state"] == "writing":
            problems.append("crashed, not recovered: the writer never closed it "
                            f"(run `rigd session recover {p}`)")
        cut = find_truncation(r.file, p, [ds.name for ds in r._rows])
        if cut is not None:
            problems.append(cut.text() + f" (`rigd session recover {p}` keeps the triggers before the cut)")
        if r.committed > n:
            problems.append(f"counts inconsistent: /status says {r.committed} triggers, "
                            f"the shortest dataset has {n} rows")
        if st["state"] in ("closed", "recovered"):
            attr_n = int(r.file.attrs.get("n_triggers", -1))
            if attr_n != r.committed:
                problems.append(f"counts inconsistent: attribute n_triggers={attr_n}, /status says "
                                f"{r.committed}")
            for ds in r._rows:
                if ds.shape[0] != n:
                    problems.append(f"counts inconsistent: {ds.name} has {ds.shape[0]} rows, expected {n}")
        if r.info.recovered:
            notes.append(f"recovered on {r.info.recovered_utc}")
        if r.n_events > r.file["events"].shape[0] or r.n_plants > r.file["plants"].shape[0]:
            problems.append("counts inconsistent: events/plants beyond the dataset extent")
        trig = r.triggers
        if n and np.any(np.diff(trig["index"]) <= 0):
            problems.append("trigger indexes are not strictly increasing")
        for name in r.rigs:
            codes = r.rig(name).status
            bad = np.setdiff1d(np.unique(codes), list(L.STATUS_CODES.values()))
            if bad.size:
                problems.append(f"rigs/{name}/status has unknown codes {bad.tolist()}")
        if read_data:
            from tqdm import tqdm

            def size(ds) -> int:
                try:
                    return ds.id.get_storage_size()
                except (OSError, RuntimeError):
                    return 0  # its read below reports the problem

            total = sum(size(ds) for ds in r._rows)
            with tqdm(total=total, unit="B", unit_scale=True, desc="reading", disable=None if progress else True,
                      leave=False) as bar:
                for ds in r._rows:
                    row_bytes = max(1, size(ds) // max(1, ds.shape[0]))
                    step = max(1, (16 << 20) // row_bytes)
                    for i in range(0, n, step):
                        try:
                            ds[i:min(n, i + step)]
                        except (OSError, RuntimeError, ValueError) as exc:
                            problems.append(f"unreadable data in {ds.name} rows {i}..{min(n, i + step) - 1}: "
                                            f"{str(exc).splitlines()[0]}")
                            break
                        bar.update(row_bytes * (min(n, i + step) - i))
        return CheckReport(p, problems, notes, n)
