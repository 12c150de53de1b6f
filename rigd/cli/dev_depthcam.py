"""`rigd devices probe depthcam` and `rigd fake depthcam`.

The fake depth camera is a pyusb backend object (``usb.backend.IBackend``): it
lives inside the process that uses it and cannot be served to another process
(that would take a kernel USB gadget or USB/IP). So ``rigd fake depthcam``
runs the real driver against the fake backend in-process — a self-check /
replay loop printing one line per frame pair — and ``probe --fake`` does the
same for one frame.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import typer

from rigd.errors import UserError

_CHECK = {
    "DeviceNotFound": "",  # the driver's message already says what to check
    "DeviceTimeout": "the camera sent no frame in time: check the USB cable/port (USB 2.0 high speed or better) "
                     "and that the stream is not held by another program",
    "DeviceDisconnected": "the camera went away: check the cable and its power",
    "DeviceRefused": "the camera refused a request: check udev permissions and that the firmware is supported",
    "ProtocolError": "the camera sent bytes this driver does not understand (see drivers/depthcam/PROTOCOL.md)",
}


def _usb_id(text: str, what: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise UserError(f"{what} {text!r} is not a number (e.g. 0x04b4)") from None
    if not 0 <= value <= 0xFFFF:
        raise UserError(f"{what} {text!r} is out of range 0..0xffff")
    return value


def _summary(frame) -> dict:
    import numpy as np

    from drivers import tagging

    d = frame.depth_mm
    valid = d[np.isfinite(d)]
    tag = tagging.decode_u8(frame.rgb)
    out = {"frame_id": frame.frame_id, "t_device_us": frame.t_device_us, "rgb_shape": list(frame.rgb.shape),
           "depth_shape": list(d.shape), "valid_pixels": int(valid.size),
           "trigger_tag": None if tag is None else tag[0]}
    if valid.size:
        out.update(min_mm=float(valid.min()), median_mm=float(np.median(valid)), max_mm=float(valid.max()))
    else:
        out.update(min_mm=None, median_mm=None, max_mm=None)
    return out


def _fake_backend(fixture: Path | None):
    from drivers.depthcam.fake import FakeDepthCamBackend

    if fixture is None:
        return FakeDepthCamBackend()
    if not fixture.is_file():
        raise UserError(f"--fixture {fixture}: no such file", hint="see fixtures/depthcam/README.md")
    try:
        return FakeDepthCamBackend(fixture=str(fixture))
    except Exception as exc:  # noqa: BLE001 - a bad fixture file is bad input
        raise UserError(f"--fixture {fixture}: not a depthcam recording ({exc})") from None


def register_probe(probe_app: typer.Typer) -> None:
    """Add `probe depthcam` to `rigd devices probe`."""

    @probe_app.command("depthcam")
    def probe_depthcam(
        vid: str = typer.Option("0x04b4", "--vid", help="USB vendor id"),
        pid: str = typer.Option("0x1003", "--pid", help="USB product id"),
        serial: str = typer.Option(None, "--serial", help="pick the camera with this serial number"),
        fake: bool = typer.Option(False, "--fake", help="use the built-in fake camera (no hardware needed)"),
        fixture: Path = typer.Option(None, "--fixture", help="with --fake: replay this recording (.npz)"),
        offset_mm: float = typer.Option(600.0, "--offset-mm", help="calibrated depth of grey level 0 (mm)"),
        mm_per_level: float = typer.Option(0.78125, "--mm-per-level", min=1e-6, help="calibrated mm per level"),
        timeout: float = typer.Option(2.0, "--timeout", min=0.01, max=60, help="seconds per request/frame"),
        as_json: bool = typer.Option(False, "--json", help="print a JSON document on stdout"),
    ) -> None:
        """Find the USB RGB-D camera, print its identity and a summary of one frame pair."""
        from drivers.depthcam import DepthCamera
        from drivers.errors import DeviceError

        v, p = _usb_id(vid, "--vid"), _usb_id(pid, "--pid")
        if fixture is not None and not fake:
            raise UserError("--fixture needs --fake")
        backend = _fake_backend(fixture) if fake else None
        cam = DepthCamera(vid=v, pid=p, serial=serial, backend=backend, depth_offset_mm=offset_mm,
                          depth_mm_per_level=mm_per_level, timeout_s=timeout)
        try:
            with cam:
                ident = cam.identity()
                cam.arm()
                frame = cam.grab(timeout)
        except DeviceError as exc:
            hint = _CHECK.get(type(exc).__name__, "check the cable and VID:PID")
            typer.echo(f"rigd: {exc}{'; ' + hint if hint else ''}", err=True)
            raise typer.Exit(1) from None
        doc = {"identity": {**ident.as_dict(), "fake": fake}, "frame": _summary(frame)}
        if as_json:
            typer.echo(json.dumps(doc))
            return
        f = doc["frame"]
        typer.echo(f"{ident.extra['manufacturer']} {ident.model} serial {ident.serial} firmware {ident.firmware} "
                   f"({v:04x}:{p:04x}{', fake' if fake else ''})")
        rng = (f"{f['min_mm']:.1f} / {f['median_mm']:.1f} / {f['max_mm']:.1f} mm" if f["valid_pixels"]
               else "no valid pixels")
        typer.echo(f"frame {f['frame_id']}: rgb {'x'.join(map(str, f['rgb_shape']))}, depth "
                   f"{'x'.join(map(str, f['depth_shape']))}, {f['valid_pixels']} valid pixels, min/median/max {rng}")


def register_fake(fake_app: typer.Typer) -> None:
    """Add `depthcam` to `rigd fake`."""

    @fake_app.command("depthcam")
    def fake_depthcam(
        fixture: Path = typer.Option(None, "--fixture", help="replay this recording (.npz; default: two planes "
                                     "at 650 and 750 mm)"),
        frames: int = typer.Option(0, "--frames", min=0, help="stop after N frame pairs (0 = until Ctrl-C)"),
        interval: float = typer.Option(0.5, "--interval", min=0.0, max=60, help="seconds between frames"),
    ) -> None:
        """Run the real driver against the fake USB camera in this process and print each frame (JSON lines).

        A pyusb backend cannot be served to another process, so this is a
        self-check / replay loop rather than a server; use `probe depthcam
        --fake` or `DepthCamera(backend=FakeDepthCamBackend(...))` in code.
        """
        from drivers.depthcam import DepthCamera
        from drivers.errors import DeviceError

        backend = _fake_backend(fixture)
        stop = threading.Event()
        typer.echo("fake depthcam (in-process pyusb backend, see `--help`); Ctrl-C stops", err=True)
        n = 0
        try:
            with DepthCamera(backend=backend) as cam:
                typer.echo(json.dumps({"identity": cam.identity().as_dict()}))
                cam.arm()
                while frames == 0 or n < frames:
                    typer.echo(json.dumps(_summary(cam.grab())))
                    n += 1
                    if (frames == 0 or n < frames) and interval:
                        stop.wait(interval)
        except DeviceError as exc:
            typer.echo(f"rigd: fake depthcam: {exc}", err=True)
            raise typer.Exit(1) from None
