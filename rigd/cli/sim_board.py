"""`rigd sim board`: render the two-layer calibration board into a board-capture directory + truth.json."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(sim_app: typer.Typer) -> None:
    """Add the command to the `rigd sim` group."""

    @sim_app.command("board")
    def board(
        out: Path = typer.Option(..., "--out", help="capture directory to write (created)"),
        seed: int = typer.Option(0, "--seed", help="random seed (noise, board placement)"),
        f: Optional[float] = typer.Option(None, "--f", help="colour focal length f, px (default 1100)"),
        tof_f: Optional[float] = typer.Option(None, "--tof-f", help="ToF focal length f', px (default 88)"),
        x0: Optional[float] = typer.Option(None, "--x0", help="ToF offset X0, cm"),
        y0: Optional[float] = typer.Option(None, "--y0", help="ToF offset Y0, cm"),
        baseline: float = typer.Option(5.0, "--baseline", help="travel s between the two shots, cm"),
        tof_gain: Optional[float] = typer.Option(None, "--tof-gain", help="z'->Z gain"),
        tof_offset: Optional[float] = typer.Option(None, "--tof-offset", help="z'->Z offset, cm"),
        z: str = typer.Option("40:120:5", "--z", help="front-layer distances START:STOP:STEP cm"),
        rig: str = typer.Option("all", "--rig", help="rig name (rig0..rig3) or 'all'"),
        no_noise: bool = typer.Option(False, "--no-noise", help="render without noise (debugging)"),
        labels_out: Optional[Path] = typer.Option(None, "--labels-out",
                                                  help="also write LDA training pairs here (as shipped)"),
    ) -> None:
        """Render board captures (colour + ToF, two shots s apart per position) with ground truth."""
        from rigd.cli.calibrate_cmd import user_errors

        with user_errors():
            _board(out, seed, dict(f=f, tof_f=tof_f, x0=x0, y0=y0, tof_gain=tof_gain, tof_offset_cm=tof_offset),
                   baseline, z, rig, not no_noise, labels_out)


def _board(out, seed, overrides, baseline, z, rig, noise, labels_out) -> None:
    import json

    import numpy as np
    from tqdm import tqdm

    from calibration.board import BoardGeometry, parse_z_range
    from calibration.captures import CaptureWriter
    from calibration.errors import CalibrationError
    from rigd.sim.board import board_centre, render_shot, write_label_pairs
    from rigd.sim import validate

    try:
        zs = parse_z_range(z)
    except ValueError as exc:
        raise CalibrationError(f"--z: {exc}") from None
    cam = validate.camera(**overrides)
    params = validate.trolley(cam, baseline_cm=baseline)
    board = BoardGeometry()
    validate.board_distances(zs, cam, board)
    names = [r.name for r in params.rigs]
    if rig != "all" and rig not in names:
        raise CalibrationError(f"--rig: unknown rig {rig!r} (have {', '.join(names)}, all)")
    rigs = [r for r in params.rigs if rig in ("all", r.name)]
    writer = CaptureWriter(out, board, baseline, source="sim", planned_z_cm=zs)
    truth = {"format": "rigd-board-truth", "seed": seed, "trolley": params.model_dump(),
             "board": board.model_dump(), "baseline_cm": baseline, "rigs": {}}
    with tqdm(total=len(rigs) * len(zs), desc="board", unit="pos", file=None, disable=None) as bar:
        for ri, r in enumerate(params.rigs):
            if r not in rigs:
                continue
            rng = np.random.default_rng([seed, ri])
            positions = []
            for zc in zs:
                centre = board_centre(baseline, rng)
                shots = [render_shot(r.camera, board, zc, i, baseline, centre, rng, noise) for i in (0, 1)]
                writer.add_position(r.name, zc, [(s.colour, s.tof_distance, s.tof_amplitude) for s in shots])
                positions.append({"z_cm": zc, "centre_cm": list(centre), "shots": [s.truth for s in shots]})
                bar.update(1)
            truth["rigs"][r.name] = {"camera": r.camera.model_dump(), "positions": positions}
    (Path(out) / "truth.json").write_text(json.dumps(truth))
    if labels_out is not None:
        write_label_pairs(labels_out, rigs[0].camera, board, seed=seed)
    typer.echo(f"wrote {len(rigs) * len(zs)} board positions to {out}", err=True)
