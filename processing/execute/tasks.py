"""Tasks as plain data, and the worker side of one task (open read-only, process, write a part).

A task never carries an h5py object or a numpy image: only the session's path, its rig and a
trigger range, so any executor can ship it (pickled by reference to :func:`run_task`).
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import asdict, dataclass
from pathlib import Path

DEFAULT_CHUNK = 4  # triggers per task: small enough to balance 2 workers, big enough to amortise the open


@dataclass(frozen=True)
class Task:
    session: str      # path as the workers see it (a shared filesystem for a cluster)
    session_id: str
    rig: str
    lo: int           # first session row
    hi: int           # end row (exclusive)

    @property
    def key(self) -> str:
        return f"{self.session_id}/{self.rig}_{self.lo:06d}-{self.hi:06d}"

    @property
    def n_images(self) -> int:
        return self.hi - self.lo

    def describe(self) -> str:
        return f"{self.session} rig {self.rig} triggers {self.lo}..{self.hi - 1}"

    def as_dict(self) -> dict:
        return asdict(self)


def plan_tasks(session: str, session_id: str, rigs: list[str], rows: range, chunk: int) -> list[Task]:
    """Rig-major, then trigger order: the order parts are merged in (deterministic)."""
    return [Task(session, session_id, rig, lo, min(lo + chunk, rows.stop))
            for rig in rigs for lo in range(rows.start, rows.stop, chunk)]


def part_path(parts_dir: str | Path, task: Task) -> Path:
    return Path(parts_dir) / f"{task.key}.h5"


def process_task(reader, cal, task: Task, params, *, parts_dir: str | Path, params_hash: str,
                 overlay_dir: str | None = None, shown=None) -> Path:
    """Process one task on an open reader and write its part file atomically; returns its path."""
    from processing.plan import plan_pairs
    from processing.results import rows_to_array, write_tables
    from processing.runner import process_jobs

    jobs = plan_pairs({task.rig: reader.rig(task.rig).status}, reader.triggers["position_mm"],
                      range(task.lo, task.hi))
    ov = Path(overlay_dir.replace("{session_id}", task.session_id)) if overlay_dir else None
    if ov is not None:
        ov.mkdir(parents=True, exist_ok=True)
    tables = process_jobs(reader, cal, jobs, params, overlay_dir=ov, shown=shown)
    out = part_path(parts_dir, task)
    out.parent.mkdir(parents=True, exist_ok=True)
    return write_tables(out, {name: rows_to_array(name, rows) for name, rows in tables.items()},
                        attrs=dict(task=task.as_dict(), params_hash=params_hash))


def run_task(task: Task, *, params: dict, params_hash: str, parts_dir: str, calibration: str | None = None,
             overlay_dir: str | None = None, shown=None, live: bool = False) -> dict:
    """Process one task inside a worker; returns ``{"key", "images", "seconds", "pid", "peak_rss_mb"}``
    (the worker process's peak resident memory so far).

    ``live``: the session may still be written (``--follow``); otherwise one still open for
    writing is refused (its last rows are not final)."""
    from processing.errors import ProcessingError
    from processing.params import make_params
    from processing.runner import open_reader, session_calibration

    t0 = time.perf_counter()
    with open_reader(Path(task.session)) as reader:
        if not live and reader.status["state"] == "writing":
            raise ProcessingError(f"{task.session}: still open for writing")
        if task.hi > reader.n_triggers:
            raise ProcessingError(f"{task.session}: has {reader.n_triggers} triggers, task needs {task.hi}")
        cal = session_calibration(reader, Path(calibration) if calibration else None)
        process_task(reader, cal, task, make_params(params), parts_dir=parts_dir, params_hash=params_hash,
                     overlay_dir=overlay_dir, shown=shown)
    return dict(key=task.key, images=task.n_images, seconds=time.perf_counter() - t0, pid=os.getpid(),
                peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
