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


def register(app: typer.Typer) -> None:
    app.command("process")(process)
