"""`rigd fake DEVICE`: run one fake device (or the whole trolley) in the foreground until interrupted."""

from __future__ import annotations

import typer

fake_app = typer.Typer(help="Serve a fake device on a real endpoint (loopback TCP, pty, pyusb backend).",
                       no_args_is_help=True)


def register(app: typer.Typer) -> None:
    from rigd.cli import dev_depthcam, dev_o3d201, dev_trigger, fake_trolley

    for mod in (dev_o3d201, dev_trigger, dev_depthcam, fake_trolley):
        mod.register_fake(fake_app)
    app.add_typer(fake_app, name="fake")
