"""`rigd fake trolley`: the whole simulated trolley on real endpoints, for a real `rigd daemon`.

Four O3D201s on loopback TCP, the trigger controller on a pseudo-terminal, the colour cameras
as frame servers and the depth camera's USB forwarded on loopback sockets
(``docs/protocols/fake-endpoints.md``) — served until Ctrl-C or SIGTERM, with the config
that points `rigd daemon --config FILE` at them. The README's operator section walks through it.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from typing import Optional

import typer

from rigd.errors import UserError


def fake_trolley(
    config_out: Optional[Path] = typer.Option(None, "--config-out", "-o", metavar="FILE",
                                              help="Write the daemon's config here (default: print it on stdout)."),
    workdir: Optional[Path] = typer.Option(None, "--workdir", metavar="DIR",
                                           help="Sessions and the control socket go here "
                                                "(default: a new temporary directory, kept)."),
    rigs: int = typer.Option(4, "--rigs", min=1, max=4, help="Rigs on the trolley (without --sim)."),
    depthcam: bool = typer.Option(True, "--depthcam/--no-depthcam", help="Include the USB RGB-D camera."),
    speed: float = typer.Option(250.0, "--speed-mm-s", min=10.0, max=5000.0, metavar="MM_S",
                                help="Trolley speed; with the default 50 mm trigger spacing, 250 mm/s = 5 Hz."),
    sim: int = typer.Option(0, "--sim", min=0, max=2000, metavar="TRIGGERS",
                            help="Feed the cameras a simulated row of this many triggers (rendered first; "
                                 "repeats after). 0 = the fakes' own test patterns (instant start)."),
    seed: int = typer.Option(1, "--seed", help="Simulator seed (with --sim)."),
) -> None:
    """Serve the whole simulated trolley (rigs, controller, depth camera) until Ctrl-C.

    Then, in a second terminal, `rigd daemon --config FILE`, and in a third the scan commands
    (`rigd scan start --config FILE --row R1`, `rigd status`, `rigd hz`, `rigd jitter`,
    `rigd scan stop`).
    """
    import grp
    import signal
    import threading

    from rigd.demo.toml_out import dumps
    from rigd.demo.trolley import FakeTrolley

    if workdir is None:
        workdir = Path(tempfile.mkdtemp(prefix="rigd-fake-trolley-"))
    try:
        workdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--workdir {workdir}: cannot create it ({exc.strerror})") from None
    workdir = workdir.resolve()
    bank = None
    if sim:
        from rigd.demo.bank import FrameBank
        from rigd.demo.run import _progress

        bar = _progress(sim, "rendering the row")
        bank = FrameBank(seed, sim, depthcam=depthcam, progress=lambda i: bar.update(1))
        bar.close()
    # The socket is for this user's group (the config's default group, rigd, may not exist here).
    group = grp.getgrgid(os.getgid()).gr_name
    trolley = FakeTrolley(bank, workdir, speed_mm_s=speed, depthcam=depthcam, n_rigs=rigs, serve=True,
                          overrides={"control": {"group": group}})
    def say(message: str) -> None:
        typer.echo(message, err=True)

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        trolley.start()
        text = "# written by `rigd fake trolley`: valid while it runs\n" + dumps(trolley.config_data)
        if config_out is not None:
            config_out = config_out.resolve()
            tmp = config_out.with_name(config_out.name + ".tmp")
            try:
                tmp.write_text(text)
                tmp.replace(config_out)
            except OSError as exc:
                raise UserError(f"--config-out {config_out}: cannot write it ({exc.strerror})") from None
        else:
            sys.stdout.write(text)
            sys.stdout.flush()
        cfg = trolley.cfg
        say(f"fake trolley: {len(cfg.rigs)} rigs, controller on {cfg.controller.port}"
            + (", depth camera" if cfg.depthcam else "") + f"; sessions in {cfg.storage.directory}")
        for rig in cfg.rigs:
            say(f"  {rig.name}: ToF {rig.tof.host}:{rig.tof.xmlrpc_port}/{rig.tof.data_port}, "
                f"colour {rig.colour.device}")
        if cfg.depthcam:
            say(f"  depthcam: USB forwarded at {cfg.depthcam.url}")
        where = str(config_out) if config_out else "FILE (the config above, saved)"
        say(f"next: rigd daemon --config {where}   (Ctrl-C here stops the trolley)")
        say("ready")
        stop.wait()
    finally:
        trolley.stop()
    say("fake trolley stopped")


def register_fake(fake_app: typer.Typer) -> None:
    fake_app.command("trolley")(fake_trolley)
