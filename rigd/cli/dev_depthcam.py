"""`rigd devices probe depthcam` and `rigd fake depthcam` (filled in by the driver's issue)."""

from __future__ import annotations

import typer


def register_probe(probe_app: typer.Typer) -> None:
    """Add `probe depthcam` to `rigd devices probe`."""


def register_fake(fake_app: typer.Typer) -> None:
    """Add `depthcam` to `rigd fake`."""
