"""A processing run over one or more sessions: plan, resume, execute, merge, hooks.

Output (``-o``):
- one session and ``-o R.h5`` (a file): the results file ``R.h5``; the run's manifest and
  parts live in ``R.h5.parts/`` until the merge succeeds (a restart resumes from them);
- otherwise ``-o DIR`` (a directory): ``DIR/manifest.json``, ``DIR/parts/<session_id>/
  <rig>_<lo>-<hi>.h5`` (kept: a rerun with the same arguments is a no-op) and one results
  file per session, ``DIR/<session stem>.results.h5``.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from processing.errors import ProcessingError
from processing.execute import manifest
from processing.execute.tasks import DEFAULT_CHUNK, Task, part_path, plan_tasks, run_task
from processing.params import Params

MAX_RETRIES = 2  # a failing task is tried 1 + 2 times, then reported

# After-merge hooks, per session: ``hook(session_path, tables, attrs) -> tables`` runs on the
# merged per-image rows of a session before its results file is written (the place for a
# row-level step such as cross-view fusion into plants). Register with ``after_merge``.
AFTER_MERGE: list[Callable[[str, dict[str, np.ndarray], dict], dict[str, np.ndarray]]] = []


def after_merge(hook):
    AFTER_MERGE.append(hook)
    return hook


@dataclass
class SessionPlan:
    path: str
    session_id: str
    row_id: str
    rigs: list[str]
    rows: range
    plan: list[dict]           # every pair of the session (the results' ``plan`` attr)
    results: Path = None       # where its merged results go
    tasks: list[Task] = field(default_factory=list)


def inspect_session(path: Path, rigs: list[str] | None, triggers: str | None, calibration: Path | None,
                    *, live: bool = False) -> tuple[SessionPlan, list[str]]:
    """Open a session read-only, check it can be processed, and plan its pairs (+ all its rigs)."""
    from processing.runner import open_reader

    with open_reader(path) as reader:
        return plan_session(reader, str(path), rigs, triggers, calibration, live=live)


def plan_session(reader, path: str, rigs: list[str] | None, triggers: str | None, calibration: Path | None,
                 *, live: bool = False) -> tuple[SessionPlan, list[str]]:
    from processing.plan import plan_pairs
    from processing.runner import parse_triggers, session_calibration

    if not live and reader.status["state"] == "writing":
        raise ProcessingError(f"{path}: is still open for writing (a scan is running, or its writer was "
                              "killed)", hint="process it live with --follow, or after `rigd session "
                              "recover` if the daemon died")
    cal = session_calibration(reader, calibration)
    names = rigs or list(reader.rigs)
    for r in names:
        if r not in reader.rigs:
            raise ProcessingError(f"--rig {r!r}: {path} has rigs {', '.join(reader.rigs)}")
        if r not in cal.rigs:
            what = f"--rig {r!r}" if rigs else f"the session's rig {r!r}"
            raise ProcessingError(f"{what}: the calibration has no such rig ({', '.join(cal.rigs)}); give the "
                                  "calibration of this trolley (--calibration FILE) or choose rigs with --rig")
    n = reader.n_triggers
    rows = parse_triggers(triggers, n)
    if n < 2:
        raise ProcessingError(f"{path}: stereo needs at least 2 triggers (the session has {n})")
    plan = plan_pairs({r: reader.rig(r).status for r in names}, reader.triggers["position_mm"], rows)
    return SessionPlan(path, reader.info.session_id, reader.info.row_id, names, rows,
                       [j.as_dict() for j in plan]), list(reader.rigs)


def file_mode(n_sessions: int, out: Path) -> bool:
    """``-o`` is one results file: one session and an .h5 name (or an existing file), not a directory."""
    out = Path(out)
    return n_sessions == 1 and not out.is_dir() and (out.suffix in (".h5", ".hdf5") or out.exists())


def layout(sessions: list[Path], out: Path) -> tuple[Path, Path, list[Path], bool]:
    """(work dir, parts dir, results path per session, file mode) for ``-o out``."""
    if file_mode(len(sessions), out):
        work = out.with_name(out.name + ".parts")
        return work, work / "parts", [out], True
    if out.exists() and not out.is_dir():
        raise ProcessingError(f"-o {out}: exists and is not a directory; several sessions need an output "
                              "directory (one results file per session)")
    stems = [s.name.rsplit(".", 1)[0] for s in sessions]
    dup = {x for x in stems if stems.count(x) > 1}
    if dup:
        raise ProcessingError(f"sessions share the file name {sorted(dup)[0]!r}; their results would collide "
                              "in one output directory", hint="rename one, or run them separately")
    if out.is_dir() and any(out.iterdir()) and not (out / manifest.NAME).exists():
        raise ProcessingError(f"-o {out}: a directory that is not a rigd processing output (no {manifest.NAME})",
                              hint="give a new or empty directory")
    return out, out / "parts", [out / f"{s}.results.h5" for s in stems], False


def session_dir(overlay_dir: Path, n_sessions: int, session_id: str) -> Path:
    """Overlays, plots and CSVs of several sessions go to one subdirectory per session (their names
    would collide); the CLI's row-level reports use the same rule."""
    return Path(overlay_dir) / session_id if n_sessions > 1 else Path(overlay_dir)


def part_done(parts_dir: Path, task: Task, h: str) -> bool:
    """A part file exists only complete (atomic rename); check it is this run's (same hash)."""
    import h5py

    p = part_path(parts_dir, task)
    if not p.exists():
        return False
    try:
        with h5py.File(p, "r") as f:
            return f.attrs.get("params_hash") == h
    except OSError:
        return False


def merge_session(sp: SessionPlan, parts_dir: Path, attrs: dict, *, params: Params,
                  calibration: Path | None = None, plots_dir: Path | None = None,
                  shown=None) -> tuple[dict[str, np.ndarray], dict]:
    """Merge a session's parts (plan order), run the session-level stages on the merged rows and
    write its results file atomically (after the hooks). Batch runs and --follow both end here,
    so their results are the same. Returns (tables, the stages' document).

    Session-level stages, in the parent over the session's rows: leaves across views and plants
    (processing.fuse), ToF-only segmentation and depth-camera leaf length (processing.leaf_stages)."""
    from processing.fuse import fuse_session
    from processing.leaf_stages import session_leaf_stages
    from processing.results import merge_tables, read_tables, write_tables

    if plots_dir is not None:
        Path(plots_dir).mkdir(parents=True, exist_ok=True)
    tables = merge_tables([read_tables(part_path(parts_dir, t))[1] for t in sp.tasks])
    tables = fuse_session(sp.path, tables, params, sp.rigs, calibration)
    stages = session_leaf_stages(sp.path, sp.rigs, sp.rows, calibration=calibration, plots_dir=plots_dir,
                                 shown=shown)
    tables.update(stages["arrays"])
    attrs = dict(attrs, notes=stages["notes"], **stages["params"])
    for hook in AFTER_MERGE:
        tables = hook(sp.path, tables, attrs)
    try:
        write_tables(sp.results, tables, attrs=attrs)
    except OSError as exc:
        raise ProcessingError(f"-o {sp.results}: cannot write ({exc.strerror or exc})") from None
    return tables, stages


def run_processing(sessions: list[Path], out: Path, *, rigs: list[str] | None = None, triggers: str | None = None,
                   params: Params | None = None, calibration: Path | None = None, overlay_dir: Path | None = None,
                   shown=None, executor=None, chunk: int = DEFAULT_CHUNK, retries: int = MAX_RETRIES,
                   progress: Callable[[int, int], None] | None = None, live: bool = False,
                   plots_dir: Path | None = None, csv_dir: Path | None = None) -> dict:
    """Process ``sessions`` into ``out``; returns the run summary (see ``layout`` for ``out``)."""
    from importlib.metadata import version

    from processing.execute.executors import InlineExecutor
    from processing.runner import summarize

    p = params or Params()
    sessions = [Path(s) for s in sessions]
    if chunk < 1:
        raise ProcessingError(f"--chunk {chunk}: must be at least 1")
    plans, first_rigs = [], None
    for s in sessions:
        sp, all_rigs = inspect_session(s, rigs, triggers, calibration, live=live)
        if first_rigs is None:
            first_rigs = (s, all_rigs)
        elif all_rigs != first_rigs[1]:
            raise ProcessingError(f"{s}: has rigs {', '.join(all_rigs)}, {first_rigs[0]} has "
                                  f"{', '.join(first_rigs[1])}: sessions from different trolleys in one run",
                                  hint="process each trolley's sessions in their own run")
        plans.append(sp)
    ids = [sp.session_id for sp in plans]
    if len(set(ids)) != len(ids):
        raise ProcessingError("the same session is given twice (same session_id)")
    work, parts_dir, results, one_file = layout(sessions, Path(out))
    for flag, d in (("--overlay", overlay_dir), ("--plots", plots_dir), ("--csv", csv_dir)):
        if d is not None:
            try:
                Path(d).mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ProcessingError(f"{flag} {d}: cannot create ({exc.strerror})") from None
    ident = manifest.identity(p.model_dump(), sessions=[dict(path=sp.path, session_id=sp.session_id)
                                                        for sp in plans],
                              rigs=rigs or [], triggers=triggers, chunk=chunk,
                              calibration=str(calibration) if calibration else None)
    h = manifest.check_or_create(work, ident)
    for sp, res in zip(plans, results):
        sp.results = res
        sp.tasks = plan_tasks(sp.path, sp.session_id, sp.rigs, sp.rows, chunk)
    all_tasks = [t for sp in plans for t in sp.tasks]
    todo = [t for t in all_tasks if not part_done(parts_dir, t, h)]
    total = sum(t.n_images for t in all_tasks)
    done_images = total - sum(t.n_images for t in todo)
    if progress:
        progress(done_images, total)
    fn = partial(run_task, params=p.model_dump(), params_hash=h, parts_dir=str(parts_dir),
                 calibration=str(calibration) if calibration else None,
                 overlay_dir=str(session_dir(overlay_dir, len(plans), "{session_id}")) if overlay_dir else None,
                 shown=shown, live=live)
    ex = executor or InlineExecutor()
    failed, peak = [], {}
    for t, res, err in ex.run(fn, todo, retries):
        if res is not None:
            peak[res["pid"]] = max(peak.get(res["pid"], 0.0), res["peak_rss_mb"])
        if err is not None:
            failed.append(dict(session=t.session, rig=t.rig, triggers=[t.lo, t.hi - 1], error=err))
        done_images += t.n_images
        if progress:
            progress(done_images, total)
    bad = {f["session"] for f in failed}
    sw = version("rigd")
    summaries = []
    for sp in plans:
        if sp.path in bad:
            continue  # never a results file with rows missing; a rerun retries the failed tasks
        attrs = dict(session=sp.path, session_id=sp.session_id, row_id=sp.row_id, software_version=sw,
                     params=p.model_dump(), plan=sp.plan, params_hash=h)
        tables, stages = merge_session(
            sp, parts_dir, attrs, params=p, calibration=calibration, shown=shown,
            plots_dir=session_dir(plots_dir, len(plans), sp.session_id) if plots_dir else None)
        csv_files = _write_csvs(session_dir(csv_dir, len(plans), sp.session_id), stages["tables"]) if csv_dir else []
        im = tables["images"]
        overlays = [str(session_dir(overlay_dir, len(plans), sp.session_id) / f"{r.decode()}_t{int(i):04d}.png")
                    for r, i, s in zip(im["rig"], im["trigger"], im["status"]) if s == b"ok"] if overlay_dir else []
        summary = summarize(sp.path, str(sp.results), sp.rows, sp.rigs, tables, p, overlays)
        lens = stages["tables"]
        summary.update(tof_leaves=len(lens["tof_leaves"]),
                       tof_targets=sum(1 for r in lens["tof_leaves"] if r["has_target"]),
                       leaf_lengths=len(lens["leaf_lengths"]), notes=stages["notes"], plots=stages["plots"],
                       csv=csv_files, session_id=sp.session_id)
        summaries.append(summary)
    if one_file and not failed:
        shutil.rmtree(work, ignore_errors=True)
    return dict(out=str(out), executor=ex.name, params_hash=h, sessions=summaries, n_sessions=len(plans),
                tasks=dict(total=len(all_tasks), done_before=len(all_tasks) - len(todo),
                           ran=len(todo) - len(failed), failed=len(failed)),
                failed=failed, peak_rss_mb_per_worker=sorted(round(v, 1) for v in peak.values()),
                params=p.model_dump())


def _write_csvs(csv_dir: Path, tables: dict[str, list[dict]]) -> list[str]:
    from processing.results import EXTRA_TABLES, write_csv

    Path(csv_dir).mkdir(parents=True, exist_ok=True)
    try:
        return [str(write_csv(Path(csv_dir) / f"{name}.csv", rows, EXTRA_TABLES[name])) for name, rows in tables.items()]
    except OSError as exc:
        raise ProcessingError(f"--csv {csv_dir}: cannot write ({exc.strerror or exc})") from None
