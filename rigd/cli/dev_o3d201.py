"""`rigd devices probe o3d201` and `rigd fake o3d201` (filled in by the driver's issue)."""

from __future__ import annotations

import typer


def register_probe(probe_app: typer.Typer) -> None:
    """Add `probe o3d201` to `rigd devices probe`."""


def register_fake(fake_app: typer.Typer) -> None:
    """Add `o3d201` to `rigd fake`."""
