"""`rigd devices probe trigger` and `rigd fake trigger`: the serial trigger/flash controller."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from rigd.errors import UserError

HINT = ("check the USB cable and --port; the udev rule systemd/99-rigd.rules names the controller "
        "/dev/rigd-trigger, and your user needs the 'dialout' group for permission")


def register_probe(probe_app: typer.Typer) -> None:
    """Add `probe trigger` to `rigd devices probe`."""
    probe_app.command("trigger")(probe_trigger)


def register_fake(fake_app: typer.Typer) -> None:
    """Add `trigger` to `rigd fake`."""
    fake_app.command("trigger")(fake_trigger)


def probe_trigger(
    port: str = typer.Option(..., "--port", help="Serial port of the controller, e.g. /dev/rigd-trigger."),
    baud: int = typer.Option(115200, "--baud", min=1, help="Baud rate (the protocol's default is 115200)."),
    timeout_s: float = typer.Option(1.0, "--timeout-s", min=0.01, help="Reply timeout per command."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of text."),
) -> None:
    """Identify the trigger controller, read the encoder and fire one trigger (flashes fire!)."""
    from drivers.errors import DeviceError
    from drivers.trigger import TriggerController

    ctl = TriggerController(port, baud, timeout_s=timeout_s, name="controller")
    try:
        ctl.open()
        ident = ctl.identity()
        ticks = ctl.position()
        ev = ctl.fire()
        faults = ctl.take_faults()
        counters = ctl.counters
    except DeviceError as exc:
        raise UserError(str(exc), hint=HINT, exit_code=1) from None
    finally:
        ctl.close()
    out = {"port": port, "identity": ident.as_dict(), "position_ticks": ticks,
           "fire": {"seq": ev.seq, "t_us": ev.t_us, "ticks": ev.ticks, "flashes": list(ev.flashes)},
           "counters": counters, "faults": [str(f) for f in faults]}
    if as_json:
        typer.echo(json.dumps(out))
        return
    fired = "".join("1" if f else "0" for f in ev.flashes)
    typer.echo(f"controller  {ident.model}  serial {ident.serial}  firmware {ident.firmware}  "
               f"protocol {ident.extra.get('protocol')}")
    typer.echo(f"encoder     {ticks} ticks  ({ident.extra.get('ticks_per_mm')} ticks/mm, "
               f"{ident.extra.get('ticks_per_rev')} ticks/rev)")
    typer.echo(f"fire        trig {ev.seq}  t_us {ev.t_us}  ticks {ev.ticks}  flashes ch0..3 {fired}")
    if not all(ev.flashes):
        missing = [str(i) for i, f in enumerate(ev.flashes) if not f]
        typer.echo(f"warning: flash channel(s) {', '.join(missing)} did not confirm firing", err=True)
    for f in faults:
        typer.echo(f"warning: {f}", err=True)


def fake_trigger(
    speed_mm_s: float = typer.Option(500.0, "--speed-mm-s", min=0.0, help="Simulated trolley speed."),
    ticks_per_mm: float = typer.Option(4.0, "--ticks-per-mm", min=0.001, help="Simulated encoder resolution."),
    jitter: float = typer.Option(0.0, "--jitter", min=0.0, max=0.99, help="Speed jitter fraction per 10 ms."),
    fixture: Path = typer.Option(None, "--fixture", help="Replay a recorded JSONL fixture instead of simulating."),
    link: Path = typer.Option(None, "--link", help="Also make this symlink to the pty (like the udev name)."),
    flash_fail: list[int] = typer.Option([], "--flash-fail", help="Flash channel that never fires (repeatable)."),
) -> None:
    """Serve a fake trigger controller on a pseudo-terminal; prints its path, runs until Ctrl-C."""
    import threading

    from drivers.errors import ProtocolError
    from drivers.trigger.fake import Faults, FakeController

    if fixture is not None and not fixture.is_file():
        raise UserError(f"--fixture {fixture}: no such file")
    try:
        fake = FakeController(speed_mm_s, ticks_per_mm, faults=Faults(flash_fail=set(flash_fail)), jitter=jitter,
                              fixture=fixture, link_path=link)
    except ProtocolError as exc:
        raise UserError(f"--fixture {fixture}: {exc}") from None
    path = fake.start()
    typer.echo(path)
    typer.echo(f"fake trigger controller on {path}" + (f" (link {link})" if link else "")
               + "; Ctrl-C stops", err=True)
    idle = threading.Event()
    try:
        while fake.running:
            idle.wait(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        fake.stop()
