"""`rigd sim …`: render simulated scenes and calibration boards (with ground truth)."""

from __future__ import annotations

import typer

sim_app = typer.Typer(help="Render simulated trolley scenes and calibration boards.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    # Each renderer adds its own command to the group.
    from rigd.cli import sim_board, sim_scene

    sim_scene.register(sim_app)
    sim_board.register(sim_app)
    app.add_typer(sim_app, name="sim")
