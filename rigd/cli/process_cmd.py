"""`rigd process`: a session's frames -> per-leaf areas (results HDF5, optional PNG overlays).

A thin layer over the ``processing`` package; ``rigd process tune`` tunes its parameters.
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

import typer
from typer.core import TyperGroup

from rigd.errors import UserError


class ProcessingUserError(UserError):
    """A processing.errors.ProcessingError surfaced through the CLI (exit 2, one message)."""


@contextlib.contextmanager
def user_errors():
    """Turn the processing package's errors (it does not import the CLI) into UserErrors."""
    from processing.errors import ProcessingError

    try:
        yield
    except ProcessingError as exc:
        raise ProcessingUserError(exc.message, hint=exc.hint, exit_code=exc.exit_code) from None


def _load_params(params: Path | None, method: str | None):
    from processing.params import Params, load_params, make_params

    p = load_params(params) if params is not None else Params()
    return make_params(p, where="--method", method=method) if method else p


def process(
    sessions: list[Path] = typer.Argument(..., help="Session file(s) (.h5) to process, all from one trolley."),
    out: Path = typer.Option(..., "--out", "-o", help="One session: a results file (R.h5). Several: an output "
                                                      "directory (one <stem>.results.h5 each + parts/, "
                                                      "manifest.json). Never a session."),
    rig: list[str] = typer.Option(None, "--rig", help="Rig to process (repeat for several; default all)."),
    triggers: str = typer.Option(None, "--triggers", help="Session rows: N or START:END (end exclusive)."),
    overlay: Path = typer.Option(None, "--overlay", help="Directory for PNG overlays (leaves outlined, areas)."),
    calibration: Path = typer.Option(None, "--calibration", help="Calibration JSON to use instead of the "
                                                                 "one recorded in the session."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    params: Path = typer.Option(None, "--params", help="Parameters file (JSON, e.g. from `rigd process tune`)."),
    method: str = typer.Option(None, "--method", help="Stereo optimiser: sgm (default), guided, expansion."),
    scheduler: str = typer.Option(None, "--scheduler", help="Run on an existing Dask cluster, tcp://HOST:PORT "
                                                            "(needs the scale extra; sessions and -o on a filesystem "
                                                            "the workers share)."),
    workers: int = typer.Option(None, "--workers", min=0, help="Local worker processes (default: one per "
                                                               "core; 0 = in this process)."),
    chunk: int = typer.Option(4, "--chunk", min=1, help="Triggers per task (one part file each)."),
    retries: int = typer.Option(2, "--retries", min=0, help="Retries of a failing task before it is reported."),
    follow: bool = typer.Option(False, "--follow", help="Process the session while it is written (SWMR), "
                                                        "at idle CPU priority; ends when the scan closes it."),
    csv_dir: Path = typer.Option(None, "--csv", help="Directory for CSV tables: leaves.csv (one row per physical "
                                                     "leaf), plants.csv, tof_leaves.csv, leaf_lengths.csv."),
    plots_dir: Path = typer.Option(None, "--plots", help="Directory for PNG plots: plants.png (area per plant), "
                                                         "ToF segmentation with probing targets, leaf lengths with "
                                                         "their midlines and, with --truth, truth_scatter.png."),
    truth: Path = typer.Option(None, "--truth", help="The simulator's truth.json of this session's scene "
                                                     "(`rigd sim`, `rigd demo`): adds the measured-vs-true "
                                                     "scatter to --plots and r / RMSE to the summary."),
) -> None:
    """Depth over the whole image (stereo, ToF search range where the ToF sees), leaves and 3-D areas (seed 000 s. 4-6).

    Also ToF-only leaves with probing targets (seeds 001/002) and, with the RGB-D camera,
    leaf lengths (seed 003): tables tof_leaves and leaf_lengths in the results (--csv, --plots).

    Each image of a rig is matched with the next one (the last with the previous), using
    the travel measured between them as the baseline. The work is planned as tasks
    (session, rig, trigger range) run by a local process pool, or by a Dask cluster with
    --scheduler; each task writes a part file, merged into the results at the end. An
    interrupted run restarted with the same arguments does only the missing tasks.
    `rigd process tune --help`: tune the parameters on labelled images. See docs/processing.md.
    """
    from tqdm import tqdm

    from drivers import tagging

    from processing.execute.executors import make_executor
    from processing.execute.follow import follow_session
    from processing.execute.run import file_mode, run_processing, session_dir

    if follow and len(sessions) != 1:
        raise UserError("--follow takes one session (the one being scanned)")
    if follow and scheduler:
        raise UserError("--follow runs in this process at idle priority; drop --scheduler")
    single_file = file_mode(len(sessions), out)
    for s in sessions:
        check_session_input(s, out)
    if single_file:
        check_results_target(sessions[0], out)
    from processing.report import load_truth

    with user_errors():
        truth_doc = load_truth(truth) if truth is not None else None

    bar = tqdm(total=0, desc="processing", unit="image", file=sys.stderr, leave=False, disable=None)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        with user_errors():
            p = _load_params(params, method)
            if follow:
                s = follow_session(sessions[0], out, rigs=rig or None, params=p, calibration=calibration,
                                   overlay_dir=overlay, shown=tagging.hide_u8, progress=progress)
                run = dict(out=str(out), sessions=[s], failed=[], follow=s["follow"])
            else:
                run = run_processing(sessions, out, rigs=rig or None, triggers=triggers, params=p,
                                     calibration=calibration, overlay_dir=overlay, shown=tagging.hide_u8,
                                     executor=make_executor(scheduler, workers), chunk=chunk, retries=retries,
                                     progress=progress, plots_dir=plots_dir, csv_dir=csv_dir)
    finally:
        bar.close()
    with user_errors():
        for s in run["sessions"]:  # the row-level reports from each written results file
            n = run.get("n_sessions", 1)  # --follow: one session
            sid = s.get("session_id", "")
            extra = _reports(Path(s["results"]), csv_dir and session_dir(csv_dir, n, sid),
                             plots_dir and session_dir(plots_dir, n, sid), truth_doc)
            for k in ("csv", "plots"):
                s[k] = list(s.get(k, [])) + extra.pop(k, [])
            s.update(extra)
    if json_out:
        rest = {k: v for k, v in run.items() if k != "sessions"}
        doc = dict(run["sessions"][0], **rest) if single_file and run["sessions"] else run
        typer.echo(json.dumps(doc, indent=2))
    else:
        for s in run["sessions"]:
            _print_summary(s, overlay)
        if "tasks" in run:
            t = run["tasks"]
            typer.echo(f"tasks: {t['total']} ({t['done_before']} done before, {t['ran']} run, {t['failed']} failed) "
                       f"on {run['executor']}")
    for f in run["failed"]:
        typer.echo(f"error: task failed after retries: {f['session']} rig {f['rig']} triggers "
                   f"{f['triggers'][0]}..{f['triggers'][1]}: {f['error']}", err=True)
    if run["failed"]:
        typer.echo("hint: rerun the same command to retry only the failed tasks", err=True)
        raise typer.Exit(1)


def _print_summary(s: dict, overlay: Path | None) -> None:
    typer.echo(f"{s['session']} -> {s['results']}  (triggers {s['triggers'][0]}..{s['triggers'][1] - 1})")
    for name, r in s["rigs"].items():
        tof = "" if r.get("tof_share") is None else f", ToF range on {100 * r['tof_share']:.0f} % of pixels"
        typer.echo(f"  {name}: {r['images']} images, {r['leaves']} leaves, {r['area_cm2']:.1f} cm²{tof}")
    typer.echo(f"  total: {s['leaves']} leaves, {s['total_area_cm2']:.1f} cm²")
    for k in s["skipped"]:
        typer.echo(f"  skipped {k['rig']} trigger {k['trigger']}: {k['status']}")
    typer.echo(f"  physical leaves: {s['physical_leaves']} (linked across triggers)")
    for pl in s["plants"]:
        mark = "" if pl["known"] else "  (unknown: label not read)" if pl["plant_id"] else "  (no plant row)"
        typer.echo(f"  plant {pl['plant_id'] or '-':<20} {pl['n_leaves']:3d} leaves  "
                   f"{pl['total_area_cm2']:8.1f} cm²{mark}")
    if "truth" in s:
        t = s["truth"]
        typer.echo(f"  vs truth: {t['n']} leaves matched, r = {t['r']}, RMSE = {t['rmse_cm2']} cm² "
                   f"({t['rmse_pct']} % of the mean true area)")
    if s["overlays"]:
        typer.echo(f"  overlays: {len(s['overlays'])} PNG in {overlay}")
    if "tof_leaves" in s:  # the session-level stages (not run by --follow)
        typer.echo(f"  ToF-only leaves: {s['tof_leaves']} ({s['tof_targets']} with a probing target); "
                   f"leaf lengths: {s['leaf_lengths']}")
    if s.get("plots"):
        typer.echo(f"  plots: {len(s['plots'])} PNG in {Path(s['plots'][0]).parent}")
    if s.get("csv"):
        typer.echo(f"  csv: {', '.join(s['csv'])}")
    for note in s.get("notes", []):
        typer.echo(f"note: {note}", err=True)


def check_session_input(session: Path, out: Path) -> None:
    """-o must never be (or hold) an input session."""
    import os

    if session.exists() and out.exists() and os.path.samefile(session, out):
        raise UserError(f"-o {out}: is the session itself; give a new file for the results")


def _reports(results: Path, csv_dir: Path | None, plots: Path | None, truth: dict | None) -> dict:
    """CSV tables, PNG plots and the truth comparison from the written results file."""
    from processing.report import match_truth, pair_stats, write_csv, write_plots
    from processing.results import read_results

    if csv_dir is None and plots is None and truth is None:
        return {}
    res = read_results(results)
    for d in (csv_dir, plots):
        if d is not None:
            Path(d).mkdir(parents=True, exist_ok=True)
    out: dict = {}
    if csv_dir is not None:
        out["csv"] = [str(p) for p in write_csv(res, csv_dir)]
    if truth is not None:
        st = pair_stats(match_truth(res, truth))
        out["truth"] = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in st.items()}
    if plots is not None:
        out["plots"] = [str(p) for p in write_plots(res, plots, truth)]
    return out


def check_results_target(session: Path, out: Path) -> None:
    """Refuse ``-o`` unless it is a new file or a results file of this very session (exit 2).

    The raw session must never be written: not by name, not through a symlink or hard link
    (same inode), and no other rigd session either. A damaged input session is reported
    here the way `rigd session info` reports it (exit 2).
    """
    from rigd.cli.outputs import check_output_file
    from rigd.cli.session_cmd import _damaged
    from rigd.errors import UserError
    from rigd.session import open_session
    from rigd.session.errors import SessionDamaged, SessionError

    check_session_input(session, out)
    check_output_file(out, "-o")
    if not session.exists():
        return  # process_session names the missing input
    try:
        with open_session(session) as r:
            session_id = r.info.session_id
    except SessionDamaged:  # damaged: refused as `rigd session info` refuses it (exit 2)
        raise
    except SessionError:  # not a session at all: process_session says so (exit 2)
        return
    except (OSError, RuntimeError) as exc:
        raise _damaged(session, exc) from None
    if not out.exists():
        return
    what = _what_is(out, session_id)
    if what:
        raise UserError(f"-o {out}: exists and {what}; not overwriting it (remove it or give a new file)")


def _what_is(path: Path, session_id: str) -> str:
    """'' when ``path`` is a results file of session ``session_id``, else what it is instead."""
    import h5py

    from processing.results import FORMAT
    from rigd.session import layout as L
    from rigd.session.reader import _text

    try:
        with h5py.File(path, "r", locking=False) as f:
            fmt = _text(f.attrs.get("format", ""))
            sid = _text(f.attrs.get("session_id", ""))
    except (OSError, RuntimeError):
        return "is not a rigd results file"
    if fmt == L.FORMAT:
        return "is a rigd session"
    if fmt != FORMAT:
        return "is not a rigd results file"
    return "" if sid == session_id else f"holds the results of another session ({sid or 'unknown'})"


def tune(
    session: Path = typer.Argument(..., help="Session file (.h5) holding the labelled images."),
    labels: Path = typer.Option(..., "--labels", help="Directory of label masks <rig>_t<NNNN>.png "
                                                      "(leaf ids, 0 = not labelled; docs/processing.md)."),
    out: Path = typer.Option(..., "--out", "-o", help="Parameters file to write (JSON)."),
    start: Path = typer.Option(None, "--params", help="Start from this parameters file (default: the paper's)."),
    iterations: int = typer.Option(2, "--iterations", min=1, help="Passes over all parameters (order randomised)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the randomised parameter order."),
    calibration: Path = typer.Option(None, "--calibration", help="Calibration JSON instead of the session's."),
    only: str = typer.Option(None, "--only", help="Comma-separated parameters to tune (default: all of "
                                                  "T_d, T_e, T_k, alpha_v, n_v, r, k)."),
) -> None:
    """Tune the depth parameters on labelled leaves by the quality score S (seed 000 s. 4.3-4.4).

    Sequential per-parameter search maximising the sum of S over the labelled images; writes
    the tuned parameters for `rigd process --params FILE`. Progress on stderr.
    """
    from tqdm import tqdm

    from processing.tuning_set import tune_session
    from processing.tune import select_grid

    with user_errors():
        grid = select_grid(only)
    total = iterations * sum(len(v) for v in grid.values())
    bar = tqdm(total=total, desc="tuning", unit="try", file=sys.stderr, leave=False, disable=None)
    try:
        with user_errors():
            res = tune_session(session, labels, out, start=_load_params(start, None), iterations=iterations,
                               seed=seed, calibration=calibration, grid=grid, progress=lambda *a: bar.update(1))
    finally:
        bar.close()
    typer.echo(json.dumps(res, indent=2))


class _ProcessGroup(TyperGroup):
    """`rigd process SESSION ...` runs the stage; `rigd process tune ...` the tuning loop."""

    def parse_args(self, ctx, args):
        if not args or args[0] not in self.commands:
            args = ["run", *args]
        return super().parse_args(ctx, args)


def register(app: typer.Typer) -> None:
    grp = typer.Typer(cls=_ProcessGroup, help="Depth, leaves and 3-D leaf areas from a session "
                      "(`rigd process SESSION -o R.h5`); `rigd process tune` tunes the parameters.")
    grp.command("run", help=process.__doc__)(process)
    grp.command("tune")(tune)
    app.add_typer(grp, name="process")
