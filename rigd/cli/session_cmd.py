"""`rigd session …`: inspect, check, recover and preview HDF5 session files."""

from __future__ import annotations

import json
from pathlib import Path

import typer

session_app = typer.Typer(help="Inspect, check, recover and preview session files.", no_args_is_help=True)

FILE_ARG = typer.Argument(..., help="Session file (.h5, or .h5.partial while/after writing).")


def _damaged(path: Path, exc: Exception):
    """h5py raises OSError/RuntimeError on damaged metadata or chunks: one line, exit 2 (bad input)."""
    from rigd.session.errors import SessionDamaged

    return SessionDamaged(f"{path}: damaged: {str(exc).splitlines()[0]}",
                          hint=f"`rigd session check {path}` lists what is wrong")


def summary(path: Path) -> dict:
    """The `info --json` document."""
    from rigd.session import open_session

    with open_session(path) as r:
        i = r.info
        rigs = {name: r.rig(name).counts() for name in r.rigs}
        out = dict(
            path=str(path), format_version=r.format_version, session_id=i.session_id, row_id=i.row_id,
            operator=i.operator, note=i.note, started_utc=i.started_utc, stopped_utc=i.stopped_utc,
            stopped_reason=i.stopped_reason, state=r.status["state"], recovered=i.recovered,
            software_version=i.software_version, host=i.host, trigger_mode=i.trigger_mode,
            interval=i.interval, compression=i.compression, n_triggers=r.n_triggers, dropped=r.status["dropped"],
            events_lost=r.status["events_lost"], rigs=rigs, plants=int(len(r.plants)), events=r.n_events,
            calibration=(r.file["calibration"].attrs.get("id", "") or None) if r.calibration else None,
        )
        if r.depthcam is not None:
            out["depthcam"] = r.depthcam.counts()
        levels: dict[str, int] = {}
        for e in r.event_list():
            levels[e["level"]] = levels.get(e["level"], 0) + 1
        out["events_by_level"] = levels
        if r.n_triggers:
            tr = r.triggers
            out["position_mm"] = [float(tr["position_mm"][0]), float(tr["position_mm"][-1])]
            tel = r.telemetry
            out["write_ms_max"] = float(tel["write_ms"].max())
    return out


@session_app.command("info")
def info(
    file: Path = FILE_ARG,
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
    events: int = typer.Option(5, "--events", help="Show the last N events (human output)."),
) -> None:
    """Summarise a session: metadata, triggers, per-rig frame counts, plants, events."""
    try:
        s = summary(file)
    except (OSError, RuntimeError) as exc:
        raise _damaged(file, exc) from None
    if json_out:
        typer.echo(json.dumps(s, indent=2))
        return
    typer.echo(f"{s['session_id']}  row {s['row_id']}  operator {s['operator'] or '-'}  "
               f"(format {s['format_version']}, {s['state']}"
               f"{', recovered' if s['recovered'] and s['state'] != 'recovered' else ''})")
    typer.echo(f"  {s['started_utc']} -> {s['stopped_utc'] or '(not stopped)'}"
               f"{'  [' + s['stopped_reason'] + ']' if s['stopped_reason'] else ''}")
    typer.echo(f"  {s['n_triggers']} triggers, {s['trigger_mode']} mode, interval {s['interval']:g}; "
               f"dropped {s['dropped']}")
    for name, c in s["rigs"].items():
        typer.echo(f"  {name}: {c['frames']} frames, ok {c['ok']}, late {c['late']}, missing {c['missing']}, "
                   f"corrupt {c['corrupt']}, dropped {c['dropped']}")
    if "depthcam" in s:
        d = s["depthcam"]
        typer.echo(f"  depthcam: {d['frames']} frames, ok {d['ok']}, missing {d['missing']}")
    typer.echo(f"  {s['plants']} plants, {s['events']} events {s['events_by_level'] or ''}")
    if events > 0 and s["events"]:
        from rigd.session import open_session
        from rigd.session.writer import utc_iso

        with open_session(file) as r:
            for e in r.event_list()[-events:]:
                typer.echo(f"    {utc_iso(e['t_utc_ns'])} {e['level']:7s} {e['source']}: {e['message']}")


@session_app.command("check")
def check(
    file: Path = FILE_ARG,
    fast: bool = typer.Option(False, "--fast", help="Skip reading every chunk (metadata checks only)."),
) -> None:
    """Exit 0 if the session is intact, 1 if damaged (reason on stderr), 2 if not a session."""
    from rigd.session.errors import SessionDamaged
    from rigd.session.recover import check as do_check

    try:
        rep = do_check(file, read_data=not fast, progress=True)
    except SessionDamaged as exc:  # damaged (truncated, crashed) rather than "not a session": the verdict
        text = str(exc)
        text = text[len(f"{file}: "):] if text.startswith(f"{file}: ") else text  # name the path once
        typer.echo(f"{file}: damaged: {text}", err=True)
        raise typer.Exit(1) from None
    for n in rep.notes:
        typer.echo(f"{file}: note: {n}", err=True)
    if rep.ok:
        typer.echo(f"{file}: intact, {rep.n_triggers} triggers")
        return
    for p in rep.problems:
        typer.echo(f"{file}: damaged: {p}", err=True)
    raise typer.Exit(1)


@session_app.command("recover")
def recover(file: Path = FILE_ARG) -> None:
    """Make a crashed session readable by plain h5py/h5dump; rename .h5.partial to .h5."""
    from rigd.session.recover import recover as do_recover

    try:
        rep = do_recover(file)
    except (OSError, RuntimeError) as exc:
        raise _damaged(file, exc) from None
    typer.echo(rep.text())


@session_app.command("preview")
def preview(
    file: Path = FILE_ARG,
    out: Path = typer.Option(..., "-o", "--output", help="PNG file to write."),
    triggers: int = typer.Option(4, "--triggers", "-k", min=1, max=50, help="How many triggers to show."),
) -> None:
    """Write a PNG contact sheet: colour and false-colour ToF distance per rig over a few triggers."""
    from rigd.cli.outputs import check_output_file
    from rigd.session.preview import contact_sheet

    check_output_file(out, "-o", make_parents=True)  # an unwritable output is not the session's fault
    try:
        p = contact_sheet(file, out, triggers=triggers)
    except (OSError, RuntimeError) as exc:
        raise _damaged(file, exc) from None
    typer.echo(f"wrote {p}", err=True)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the root app."""
    from rigd.cli.label_cmd import register_label  # `rigd session label` (QR/plants engineer)

    register_label(session_app)
    app.add_typer(session_app, name="session")
