"""`rigd session label FILE --trigger T --plant ID`: fix a plant assignment in a finished session.

Edits ``/plants`` in place (the row holding trigger T gets the new id; with
``--split`` only triggers T.. of that row) and records the change as an
``/events`` entry (source ``session.label``), updating the ``/status`` counts.
The session must be closed (not being written): a crashed file is recovered
first with ``rigd session recover``. Exit codes: 0 done, 2 bad input (a damaged
file, not a session, trigger in no plant row, file still open).
"""

from __future__ import annotations

from pathlib import Path

import typer


def label_cmd(
    file: Path = typer.Argument(..., help="A closed session file (.h5)."),
    trigger: int = typer.Option(..., "--trigger", "-t", help="A trigger index inside the plant row to fix."),
    plant: str = typer.Option(..., "--plant", "-p", help="The correct plant id (the text of its QR label)."),
    split: bool = typer.Option(False, "--split", help="Relabel only triggers from --trigger to the end of "
                               "that row (two plants were merged because a label was missed)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Show the new rows, change nothing."),
) -> None:
    """Reassign the plant of trigger T (and its whole row) to plant ID, and log the change."""
    rows, what = apply_relabel(file, trigger, plant, split=split, dry_run=dry_run)
    typer.echo(("would change: " if dry_run else "changed: ") + what, err=True)
    for r in rows:
        typer.echo(f"{r.plant_id}\t{r.rig}\t{r.first_trigger}\t{r.last_trigger}\t{r.decode_count}\t{r.quality:.3f}")


def apply_relabel(path: Path, trigger: int, plant_id: str, split: bool = False, dry_run: bool = False):
    """Relabel in the file's ``/plants``; returns (new rows, description). Raises SessionError / UserError."""
    import time

    import numpy as np

    from rigd.errors import UserError
    from rigd.plants import PlantRow, plant_id_problem, relabel
    from rigd.session import layout as L
    from rigd.session.errors import SessionDamaged, SessionError
    from rigd.session.reader import _text, check_format, open_h5
    from rigd.session.recover import check

    problem = plant_id_problem(plant_id)
    if problem:
        raise UserError(f"--plant: {problem}")
    # Never edit a damaged file: the same verdict as `rigd session check` (which names the damage).
    rep = check(path, read_data=True)
    if not rep.ok:
        raise SessionDamaged(f"{path}: damaged: {rep.problems[0]}; not editing it",
                             hint=f"`rigd session check {path}` lists what is wrong")
    f = open_h5(path, "r" if dry_run else "r+")
    try:
        check_format(f, path)
        try:
            status = f["status"]
            plants_ds = f["plants"]
            events_ds = f["events"]
        except KeyError as exc:
            raise SessionDamaged(f"{path}: damaged rigd session: missing {exc}") from None
        st = status[0]
        state = L.STATE_NAMES.get(int(st["state"]), "?")
        if state == "writing":
            raise SessionError(f"{path}: session is still marked as being written",
                               hint=f"if the writer crashed, run `rigd session recover {path}` first")
        n_plants = min(int(st["n_plants"]), plants_ds.shape[0])
        old = plants_ds[:n_plants]
        used = [r for r in old if r["plant_id"] != b""]
        rows = [PlantRow(_text(r["plant_id"]), _text(r["rig"]), int(r["first_trigger"]), int(r["last_trigger"]),
                         int(r["decode_count"]), float(r["quality"])) for r in used]
        try:
            new_rows, what = relabel(rows, trigger, plant_id, split=split)
        except ValueError as exc:
            raise UserError(f"{path}: {exc}") from None
        if dry_run:
            return new_rows, what
        if len(new_rows) > plants_ds.maxshape[0]:
            raise UserError(f"{path}: /plants is full ({plants_ds.maxshape[0]} slots); cannot split")
        now = time.time_ns()
        before = {(_text(r["plant_id"]), int(r["first_trigger"]), int(r["last_trigger"])): int(r["updated_utc_ns"])
                  for r in used}
        recs = np.zeros(max(len(new_rows), n_plants), dtype=plants_ds.dtype)  # unused slots stay blank
        for i, r in enumerate(new_rows):
            recs[i] = (L.fixed_bytes(r.plant_id, L.PLANT_ID_LEN), L.fixed_bytes(r.rig, L.RIG_NAME_LEN),
                       r.first_trigger, r.last_trigger, r.decode_count, r.quality,
                       before.get((r.plant_id, r.first_trigger, r.last_trigger), now))
        if len(recs) > plants_ds.shape[0]:
            plants_ds.resize(len(recs), axis=0)
        plants_ds[: len(recs)] = recs
        st["n_plants"] = len(recs)
        n_events = min(int(st["n_events"]), events_ds.shape[0])
        if n_events < events_ds.maxshape[0]:
            ev = np.zeros(1, dtype=events_ds.dtype)
            ev[0] = (now, time.monotonic_ns(), L.LEVEL_CODES["info"], L.fixed_bytes("session.label", L.SOURCE_LEN),
                     L.fixed_bytes(f"relabel at trigger {trigger}: {what}", L.MESSAGE_LEN))
            events_ds.resize(n_events + 1, axis=0)
            events_ds[n_events] = ev[0]
            st["n_events"] = n_events + 1
        else:
            what += " (event log full: change not logged in /events)"
        st["updated_utc_ns"] = now
        status[0] = st
        return new_rows, what
    finally:
        f.close()


def register_label(session_app: typer.Typer) -> None:
    """Add `label` to the `rigd session` group."""
    session_app.command("label")(label_cmd)
