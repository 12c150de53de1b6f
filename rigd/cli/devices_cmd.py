"""`rigd devices …`: what is configured, what answers, and one-device probes."""

from __future__ import annotations

import typer

devices_app = typer.Typer(help="List and probe devices (the first thing to run on site).", no_args_is_help=True)
probe_app = typer.Typer(help="Connect to one device, print its identity and one frame's summary.",
                        no_args_is_help=True)


def register(app: typer.Typer) -> None:
    from rigd.cli import dev_depthcam, dev_list, dev_o3d201, dev_trigger

    for mod in (dev_o3d201, dev_trigger, dev_depthcam):
        mod.register_probe(probe_app)
    dev_list.register(devices_app)
    devices_app.add_typer(probe_app, name="probe")
    app.add_typer(devices_app, name="devices")
