"""`rigd process`: a session's frames -> per-leaf areas (results HDF5, optional PNG overlays)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer


def process(
    session: Path = typer.Argument(..., help="Session file (.h5) to process."),
    out: Path = typer.Option(..., "--out", "-o", help="Results file to write (HDF5; never the session)."),
    rig: list[str] = typer.Option(None, "--rig", help="Rig to process (repeat for several; default all)."),
    triggers: str = typer.Option(None, "--triggers", help="Session rows: N or START:END (end exclusive)."),
    overlay: Path = typer.Option(None, "--overlay", help="Directory for PNG overlays (leaves outlined, areas)."),
    calibration: Path = typer.Option(None, "--calibration", help="Calibration JSON to use instead of the "
                                                                 "one recorded in the session."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Depth from stereo inside the ToF search range, leaf detection and 3-D leaf areas (seed 000 s. 4-6).

    Each image of a rig is matched with the next one (the last with the previous), using
    the travel measured between them as the baseline. See docs/processing.md.
    """
    from tqdm import tqdm

    from rigd.process.run import process_session

    check_results_target(session, out)

    bar = tqdm(total=0, desc="processing", unit="image", file=sys.stderr, leave=False, disable=None)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        s = process_session(session, out, rigs=rig or None, triggers=triggers, overlay_dir=overlay,
                            calibration=calibration, progress=progress)
    finally:
        bar.close()
    if json_out:
        typer.echo(json.dumps(s, indent=2))
        return
    typer.echo(f"{s['session']} -> {s['results']}  (triggers {s['triggers'][0]}..{s['triggers'][1] - 1})")
    for name, r in s["rigs"].items():
        typer.echo(f"  {name}: {r['images']} images, {r['leaves']} leaves, {r['area_cm2']:.1f} cm²")
    typer.echo(f"  total: {s['leaves']} leaves, {s['total_area_cm2']:.1f} cm²")
    for k in s["skipped"]:
        typer.echo(f"  skipped {k['rig']} trigger {k['trigger']}: {k['status']}")
    if s["overlays"]:
        typer.echo(f"  overlays: {len(s['overlays'])} PNG in {overlay}")


def check_results_target(session: Path, out: Path) -> None:
    """Refuse ``-o`` unless it is a new file or a results file of this very session (exit 2).

    The raw session must never be written: not by name, not through a symlink or hard link
    (same inode), and no other rigd session either. A damaged input session is reported
    here the way `rigd session info` reports it (exit 2).
    """
    import os

    from rigd.cli.outputs import check_output_file
    from rigd.cli.session_cmd import _damaged
    from rigd.errors import UserError
    from rigd.session import open_session
    from rigd.session.errors import SessionDamaged, SessionError

    if session.exists() and out.exists() and os.path.samefile(session, out):
        raise UserError(f"-o {out}: is the session itself; give a new file for the results")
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

    from rigd.process.results import FORMAT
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


def register(app: typer.Typer) -> None:
    app.command("process")(process)
