"""`rigd devices probe trigger` and `rigd fake trigger` (filled in by the driver's issue)."""

from __future__ import annotations

import typer


def register_probe(probe_app: typer.Typer) -> None:
    """Add `probe trigger` to `rigd devices probe`."""


def register_fake(fake_app: typer.Typer) -> None:
    """Add `trigger` to `rigd fake`."""
