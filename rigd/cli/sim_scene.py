"""`rigd sim scene`: render a seeded greenhouse row as every rig would see it, with ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rigd.errors import UserError
from rigd.sim.presets import Preset

def _build_params(plants, f, tof_f, x0, y0, baseline, tof_gain, tof_offset, sunlight):
    from rigd.sim import validate

    cam = validate.camera(f=f, tof_f=tof_f, x0=x0, y0=y0, tof_gain=tof_gain, tof_offset_cm=tof_offset)
    return validate.trolley(cam, baseline_cm=baseline, sunlight=sunlight), validate.scene(plants)


def _prepare_out(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".rigd-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise UserError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None


def register(sim_app: typer.Typer) -> None:
    """Add the command to the `rigd sim` group."""

    @sim_app.command("scene")
    def scene_cmd(
        out: Path = typer.Option(..., "--out", help="Output directory (created if missing)."),
        seed: int = typer.Option(0, "--seed", min=0, help="Scene seed; same seed -> identical files."),
        triggers: int = typer.Option(10, "--triggers", min=1, max=100000, help="Number of triggers to render."),
        plants: Optional[int] = typer.Option(None, "--plants", help="Plants in the row (default 6)."),
        f: Optional[float] = typer.Option(None, "--f", help="Colour focal length f, px (default 1100)."),
        tof_f: Optional[float] = typer.Option(None, "--tof-f", help="ToF focal length f', px (default 88)."),
        x0: Optional[float] = typer.Option(None, "--x0", help="ToF offset X0 from the colour camera, cm."),
        y0: Optional[float] = typer.Option(None, "--y0", help="ToF offset Y0 from the colour camera, cm."),
        baseline: Optional[float] = typer.Option(None, "--baseline", help="Travel between triggers s, cm (default 5)."),
        tof_gain: Optional[float] = typer.Option(None, "--tof-gain", help="Z_cm = gain * z'_cm + offset (default 1)."),
        tof_offset: Optional[float] = typer.Option(None, "--tof-offset", help="ToF offset, cm (default 1.5)."),
        sunlight: Optional[float] = typer.Option(None, "--sunlight", help="Sunlight gradient strength 0..1."),
        depthcam: bool = typer.Option(True, "--depthcam/--no-depthcam", help="Also render the RGB-D depth camera."),
        preset: Preset = typer.Option(Preset.clean, "--preset", help="clean: sparse, flash only (unit tests); "
                                      "greenhouse: dense peppers, clutter, sun, sensor artefacts (docs/simulator.md)."),
    ) -> None:
        """Render K triggers of a seeded greenhouse row: colour/ToF per rig, depth camera, truth.json.

        Per trigger OUT/tNNNN/ holds rigR_colour.png, rigR_tof_distance.npy and rigR_tof_amplitude.npy (float32, metres, -1 = invalid pixel), rigR_tof.png (false colour), depthcam_rgb.png, depthcam_levels.png (0 = out of range), overview.png and truth.npz (depth and leaf-id masks).

        OUT/truth.json holds every parameter, the plants, leaves and per-trigger truth. See docs/simulator.md.
        """
        import sys

        from tqdm import tqdm

        from rigd.sim.output import truth_document, write_json, write_trigger
        from rigd.sim.presets import scene_params as scene_params_for
        from rigd.sim.render import render_trigger
        from rigd.sim.scene import Scene

        trolley, scene_params = _build_params(plants, f, tof_f, x0, y0, baseline, tof_gain, tof_offset, sunlight)
        scene_params = scene_params_for(preset.value, **scene_params.model_dump(exclude_unset=True))
        _prepare_out(out)
        scene = Scene.generate(seed, trolley, params=scene_params, preset=preset.value)
        names = [r.name for r in trolley.rigs]
        summaries = []
        try:
            for i in tqdm(range(triggers), desc="rendering", unit="trigger", file=sys.stderr):
                r = render_trigger(scene, i, depthcam=depthcam)
                summary = r.truth.summary()
                summary["files"] = write_trigger(out, r, names)
                summaries.append(summary)
            write_json(out / "truth.json", truth_document(scene, summaries))
        except OSError as exc:
            raise UserError(f"--out {out}: write failed ({exc})") from None
        typer.echo(str(out / "truth.json"))
