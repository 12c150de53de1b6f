"""``rigd process --follow``: process a session while the daemon writes it (SWMR reads).

Trigger i of a rig is processed once trigger i + 1 is committed (its stereo partner: both
frames are in); when the session closes, the last trigger (matched with the one before).
Each processed trigger is a one-trigger task whose part file lands in the same work
directory as a batch run's, so the merged results equal ``rigd process`` of the closed
session (same rows, same order, same values), and a restarted follow resumes.

The process drops to idle CPU priority first (SCHED_IDLE, else nice 19): acquisition is
never made to wait; processing only uses cycles nothing else wants.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

from processing.errors import ProcessingError
from processing.execute import manifest
from processing.execute.run import part_done, layout, merge_session, plan_session
from processing.execute.tasks import Task, process_task
from processing.params import Params

POLL_S = 0.2  # how often a live session is refreshed while nothing new is committed


def idle_priority() -> str:
    """Lower this process to idle CPU priority; returns what it got (for the summary)."""
    got = []
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        got.append("SCHED_IDLE")
    except (AttributeError, OSError):
        pass
    try:
        os.nice(19 - os.nice(0))
        got.append(f"nice {os.nice(0)}")
    except OSError:
        pass
    return ", ".join(got) or "unchanged"


def follow_session(session: Path, out: Path, *, rigs: list[str] | None = None, params: Params | None = None,
                   calibration: Path | None = None, overlay_dir: Path | None = None, shown=None,
                   progress: Callable[[int, int], None] | None = None, poll_s: float = POLL_S,
                   stop: Callable[[], bool] | None = None) -> dict:
    """Follow ``session`` until it closes; write ``out`` (a results file or a directory, as batch)."""
    from importlib.metadata import version

    from processing.runner import open_reader, session_calibration, summarize

    from rigd.session.reader import PARTIAL_SUFFIX

    priority = idle_priority()
    p = params or Params()
    # The writer renames <id>.h5.partial to <id>.h5 when it closes: follow either name; the
    # results name the final one (as a batch run of the closed session would).
    session = Path(session)
    final = session.with_name(session.name.removesuffix(PARTIAL_SUFFIX))
    if not session.exists() and final.with_name(final.name + PARTIAL_SUFFIX).exists():
        session = final.with_name(final.name + PARTIAL_SUFFIX)
    work, parts_dir, results, one_file = layout([final], Path(out))
    with open_reader(session) as reader:
        sid = reader.info.session_id
        cal = session_calibration(reader, calibration)
        names = rigs or list(reader.rigs)
        for r in names:
            if r not in reader.rigs:
                raise ProcessingError(f"--rig {r!r}: {session} has rigs {', '.join(reader.rigs)}")
        # chunk 1 in the manifest: a follow run and `rigd process --chunk 1` share their parts
        ident = manifest.identity(p.model_dump(), sessions=[dict(path=str(final), session_id=sid)],
                                  rigs=rigs or [], triggers=None, chunk=1,
                                  calibration=str(calibration) if calibration else None)
        h = manifest.check_or_create(work, ident)
        ov = str(overlay_dir) if overlay_dir else None
        next_i = 0  # first trigger not yet processed (all rigs)
        max_lag = 0
        while True:
            n = reader.refresh()
            closed = reader.status["state"] != "writing" or (stop is not None and stop())
            ready = n if closed else max(0, n - 1)  # trigger i needs i + 1 committed, until the close
            max_lag = max(max_lag, n - next_i)
            if next_i >= ready:
                if closed:
                    break
                time.sleep(poll_s)
                continue
            for rig in names:
                t = Task(str(session), sid, rig, next_i, next_i + 1)
                if not part_done(parts_dir, t, h):
                    process_task(reader, cal, t, p, parts_dir=parts_dir, params_hash=h, overlay_dir=ov, shown=shown)
            next_i += 1
            if progress:
                progress(next_i, n)
        n = reader.n_triggers
        # merge exactly as a batch run of the closed session would (rig-major, plan attrs)
        sp, _ = plan_session(reader, str(final), rigs, None, calibration, live=True)
    sp.results = results[0]
    sp.tasks = [Task(str(session), sid, rig, i, i + 1) for rig in sp.rigs for i in range(n)]
    attrs = dict(session=sp.path, session_id=sid, row_id=sp.row_id, software_version=version("rigd"),
                 params=p.model_dump(), plan=sp.plan, params_hash=h)
    tables, _ = merge_session(sp, parts_dir, attrs, params=p, calibration=calibration, shown=shown)
    if one_file:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    s = summarize(sp.path, str(sp.results), sp.rows, sp.rigs, tables, p, [])
    return dict(s, follow=dict(priority=priority, max_lag_triggers=max_lag, triggers=n))
