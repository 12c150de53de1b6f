"""`rigd devices list` (filled in with the daemon issue)."""

from __future__ import annotations

import typer


def register(devices_app: typer.Typer) -> None:
    """Add `list` to `rigd devices`."""
