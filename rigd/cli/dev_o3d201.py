"""`rigd devices probe o3d201` and `rigd fake o3d201`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from rigd.errors import UserError

_CHECK = {
    "DeviceNotFound": "check the camera's IP address and port, and that it is powered",
    "DeviceTimeout": "check the Ethernet cable/switch and that nothing else holds the camera (one client at a time)",
    "DeviceDisconnected": "check the Ethernet cable and the camera's power; the link dropped",
    "DeviceRefused": "the camera refused a command: check it is not busy with another client or in a menu",
    "ProtocolError": "the camera sent bytes this driver does not understand: check --data-port points at the "
                     "image server (default 50002), not another service",
}
# A failure on the XML-RPC port says nothing about --data-port: point at the port that failed.
_CHECK_XMLRPC = {
    "DeviceNotFound": "check the camera's IP address and --xmlrpc-port (default 8080), and that it is powered",
    "ProtocolError": "the server on --xmlrpc-port did not answer like an O3D201: check the address and "
                     "--xmlrpc-port (default 8080)",
}


def hint_for(exc) -> str:
    """What to check next for a probe failure, by error type and by the channel that failed."""
    kind = type(exc).__name__
    on_image_channel = "image channel" in str(exc)
    table = _CHECK if on_image_channel else {**_CHECK, **_CHECK_XMLRPC}
    return table.get(kind, "check the address, ports and cable")


def _summary(distance) -> dict:
    import numpy as np

    from drivers.o3d201.protocol import VALID_ROWS

    d = distance[:VALID_ROWS]
    valid = d[np.isfinite(d) & (d > 0)]
    out: dict = {"shape": list(distance.shape), "valid_rows": VALID_ROWS, "valid_pixels": int(valid.size)}
    if valid.size:
        out.update(min_m=float(valid.min()), median_m=float(np.median(valid)), max_m=float(valid.max()))
    else:
        out.update(min_m=None, median_m=None, max_m=None)
    return out


def register_probe(probe_app: typer.Typer) -> None:
    """Add `probe o3d201` to `rigd devices probe`."""

    @probe_app.command("o3d201")
    def probe_o3d201(
        host: str = typer.Option(..., "--host", help="camera IP address"),
        xmlrpc_port: int = typer.Option(8080, "--xmlrpc-port", min=1, max=65535, help="XML-RPC port"),
        data_port: int = typer.Option(0, "--data-port", min=0, max=65535,
                                      help="image port; 0 = ask the camera (MDAXMLGetTCPPortCP)"),
        timeout: float = typer.Option(2.0, "--timeout", min=0.01, max=60, help="seconds per call/frame"),
        as_json: bool = typer.Option(False, "--json", help="print a JSON document on stdout"),
    ) -> None:
        """Connect to an O3D201, print its identity and a summary of one software-triggered frame."""
        from drivers.errors import DeviceError
        from drivers.o3d201 import O3D201Camera

        cam = O3D201Camera(host, xmlrpc_port, data_port or None, timeout_s=timeout, name=f"o3d201@{host}",
                           heartbeat_s=0, reconnect_attempts=1)
        try:
            with cam:
                ident = cam.identity()
                cam.read_settings()  # keep the camera's frequency/exposure; only switch to software trigger
                cam.configure(trigger_mode="software")
                cam.arm()
                cam.trigger()
                frame = cam.grab(timeout)
        except DeviceError as exc:
            hint = hint_for(exc)
            typer.echo(f"rigd: o3d201 at {host}:{xmlrpc_port}: {exc}; {hint}", err=True)
            raise typer.Exit(1) from None
        doc = {"identity": {"device_type": ident.model, "firmware": ident.firmware, "host": host},
               "frame": {**_summary(frame.distance), "t_device_us": frame.t_device_us}}
        if as_json:
            typer.echo(json.dumps(doc))
            return
        f = doc["frame"]
        typer.echo(f"{ident.model} firmware {ident.firmware} at {host}")
        rng = (f"{f['min_m']:.3f} / {f['median_m']:.3f} / {f['max_m']:.3f} m" if f["valid_pixels"] else "no valid pixels")
        typer.echo(f"frame {f['shape'][0]}x{f['shape'][1]}: {f['valid_pixels']} valid pixels in rows 0..47, "
                   f"min/median/max {rng}")


def register_fake(fake_app: typer.Typer) -> None:
    """Add `o3d201` to `rigd fake`."""

    @fake_app.command("o3d201")
    def fake_o3d201(
        host: str = typer.Option("127.0.0.1", "--host", help="address to listen on"),
        xmlrpc_port: int = typer.Option(0, "--xmlrpc-port", min=0, max=65535, help="0 = any free port"),
        data_port: int = typer.Option(0, "--data-port", min=0, max=65535, help="0 = any free port"),
        fixture: Path = typer.Option(None, "--fixture", help="recorded fixture directory to replay "
                                     "(default: synthetic plane + box scene)"),
        rig: int = typer.Option(0, "--rig", min=0, max=15, help="rig number stamped into each frame's tag"),
        drop_after: int = typer.Option(None, "--drop-after", min=0, help="fault: reset the link mid-image after N frames"),
        stall_after: int = typer.Option(None, "--stall-after", min=0, help="fault: hold frame N+1 back for --stall-s"),
        stall_s: float = typer.Option(5.0, "--stall-s", min=0, help="length of the stall, s"),
        slow_s: float = typer.Option(0.0, "--slow-s", min=0, help="fault: added latency per reply, s"),
        refuse: list[str] = typer.Option([], "--refuse", help="fault: answer this XML-RPC method with an error "
                                         "(repeatable), e.g. MDAXMLTriggerImage"),
        heartbeat_timeout: float = typer.Option(None, "--heartbeat-timeout-s", min=0.1,
                                                help="drop a heartbeat client silent this long"),
    ) -> None:
        """Serve a fake O3D201 (XML-RPC + image server) until Ctrl-C.

        Prints {"host", "xmlrpc_port", "data_port"} as one JSON line on stdout.
        """
        from drivers.o3d201.fake import FakeO3D201, Faults

        if fixture is not None and not (fixture / "images.bin").is_file():
            raise UserError(f"--fixture {fixture}: not an O3D201 fixture directory (no images.bin)",
                            hint="see fixtures/o3d201/README.md")
        try:
            faults = Faults(drop_after_frames=drop_after, stall_after_frames=stall_after, stall_s=stall_s,
                            slow_s=slow_s, refuse=set(refuse))
            fake = FakeO3D201(fixture=fixture, host=host, xmlrpc_port=xmlrpc_port, data_port=data_port,
                              faults=faults, rig=rig, heartbeat_timeout_s=heartbeat_timeout).start()
        except OSError as exc:
            raise UserError(f"cannot listen on {host}: {exc.strerror or exc}",
                            hint="pick other ports or stop whatever holds them") from None
        except Exception as exc:  # bad fixture bytes (ProtocolError) and the like
            raise UserError(f"--fixture {fixture}: {exc}") from None
        typer.echo(json.dumps({"host": host, "xmlrpc_port": fake.xmlrpc_port, "data_port": fake.data_port}))
        sys.stdout.flush()
        typer.echo(f"fake O3D201 on {host}: xmlrpc {fake.xmlrpc_port}, data {fake.data_port}; Ctrl-C stops",
                   err=True)
        fake.serve_forever()
