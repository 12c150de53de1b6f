"""`rigd demo`: a complete simulated scan on the built-in fake trolley."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from rigd.sim.presets import Preset


def demo(
    out: Path = typer.Option(None, "--out", "-o", metavar="DIR",
                             help="Where the session, socket and preview go and stay "
                                  "(default: a temporary directory, removed at the end unless --keep)."),
    keep: bool = typer.Option(False, "--keep", help="Keep the temporary directory (it holds ~10 MB per trigger)."),
    triggers: int = typer.Option(20, "--triggers", "-n", min=2, max=2000, help="Triggers to scan (5 cm apart)."),
    seed: int = typer.Option(1, "--seed", min=0, help="Simulator seed (>= 0): the same seed gives the same row."),
    speed: float = typer.Option(250.0, "--speed-mm-s", min=10.0, max=5000.0, help="Simulated trolley speed."),
    depthcam: bool = typer.Option(True, "--depthcam/--no-depthcam", help="Include the USB RGB-D camera."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    preset: Preset = typer.Option(Preset.clean, "--preset", help="Simulated scene: clean or greenhouse "
                                  "(dense canopy, sun, sensor artefacts; see docs/simulator.md)."),
    process: bool = typer.Option(True, "--process/--no-process", help="After the scan, process rig1 (leaves, "
                                 "areas, plants) and print each plant beside the simulator's truth."),
) -> None:
    """Start the fake trolley, scan a simulated row through the real daemon and drivers, print what it captured.

    All devices are fakes on real endpoints (loopback TCP, a pseudo-terminal, a pyusb
    backend) fed by the simulator. Exit 0 when every frame arrived and the plants
    decoded match the simulator's truth, 1 otherwise.
    """
    import shutil
    import tempfile

    from rigd.demo.run import run_demo

    temporary = out is None
    workdir = Path(tempfile.mkdtemp(prefix="rigd-demo-")) if temporary else out
    try:
        s = run_demo(workdir, triggers=triggers, seed=seed, speed_mm_s=speed, depthcam=depthcam, preset=preset.value,
                     process=process)
        typer.echo(json.dumps(s.as_dict(), indent=2) if json_out else s.text())
    finally:
        size_mb = sum(p.stat().st_size for p in workdir.rglob("*") if p.is_file()) / 1e6 if workdir.exists() else 0
        if temporary and not keep:
            shutil.rmtree(workdir, ignore_errors=True)
            typer.echo(f"rigd demo: wrote {size_mb:.0f} MB to {workdir} and removed it "
                       f"(--keep or --out DIR keeps the session and preview)", err=True)
        else:
            typer.echo(f"rigd demo: the session and preview are in {workdir} ({size_mb:.0f} MB)", err=True)
    bad = s.problems or any(c["ok"] != s.triggers for c in s.rigs.values())
    bad = bad or sorted(s.plant_ids) != sorted(s.plants_truth)
    if bad:
        typer.echo("rigd demo: the scan did not match the simulator's truth (see above)", err=True)
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
