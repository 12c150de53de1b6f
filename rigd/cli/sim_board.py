"""`rigd sim board` (filled in by its issue)."""

from __future__ import annotations

import typer


def register(sim_app: typer.Typer) -> None:
    """Add the command to the `rigd sim` group."""
