"""`rigd calibrate …`: guided board capture, least-squares solve and the fit report (seed 000, section 3)."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import List, Optional

import typer

from rigd.errors import UserError

calibrate_app = typer.Typer(help="Calibrate the rigs with the two-layer board: capture, solve, report.",
                            no_args_is_help=True)


class CalibrationUserError(UserError):
    """A calibration.errors.CalibrationError surfaced through the CLI (exit 2, one message)."""


@contextlib.contextmanager
def user_errors():
    """Turn the calibration package's errors (which cannot import rigd) into UserErrors."""
    from calibration.errors import CalibrationError

    try:
        yield
    except CalibrationError as exc:
        raise CalibrationUserError(exc.message, hint=exc.hint) from None


def _software() -> str:
    from rigd import __version__

    return f"rigd {__version__}"


@calibrate_app.command("solve")
def solve(
    captures: List[Path] = typer.Argument(..., help="board-capture directories (rigd calibrate capture / sim board)"),
    output: Path = typer.Option(..., "-o", "--output", help="calibration JSON to write"),
    json_out: bool = typer.Option(False, "--json", help="print the fitted parameters as JSON on stdout"),
    labels: Optional[Path] = typer.Option(None, "--labels",
                                          help="LDA training labels for a real board (NAME.png + NAME.mask.png)"),
) -> None:
    """Fit f, f', X0, Y0 and the z'->Z line per rig from board captures; print a table (or --json)."""
    from rigd.cli.outputs import check_output_file

    check_output_file(output, "-o")
    with user_errors():
        _solve(captures, output, json_out, labels)


def _solve(captures, output, json_out, labels) -> None:
    import json

    from tqdm import tqdm

    from calibration.calib import Calibration, Provenance
    from calibration.captures import load_captures
    from calibration.detect import load_classifier
    from calibration.errors import CalibrationError
    from calibration.solve import observe_captures, fit_rig

    sets = [load_captures(p) for p in captures]
    base = sets[0].manifest
    for cs in sets[1:]:
        if cs.manifest.baseline_cm != base.baseline_cm or cs.manifest.board != base.board:
            raise CalibrationError(f"capture {cs.name}: baseline or board differs from {sets[0].name}",
                                   hint="solve capture sets of one board and one trolley together")
    clf = load_classifier(labels)
    total = sum(len(cs.positions(r)) for cs in sets for r in cs.rigs())
    with tqdm(total=total, desc="detect", unit="pos", disable=None) as bar:
        by_rig = observe_captures(sets, clf, progress=lambda _msg: bar.update(1))
    rigs = {rig: fit_rig(rig, obs, base.board, base.baseline_cm) for rig, obs in sorted(by_rig.items())}
    cal = Calibration(provenance=Provenance(captures=[str(Path(c.path).resolve()) for c in sets],
                                            software=_software(), labels=str(labels) if labels else "builtin",
                                            baseline_cm=base.baseline_cm, board=base.board), rigs=rigs)
    cal.save(output)
    if json_out:
        typer.echo(json.dumps(cal.summary()))
    else:
        typer.echo(_table(cal))
    typer.echo(f"wrote {output}", err=True)


def _table(cal) -> str:
    head = (f"{'rig':6} {'f px':>9} {'f_tof px':>9} {'X0 cm':>7} {'Y0 cm':>7} {'gain':>7} {'off cm':>7} "
            f"{'rms px':>7} {'rms tof':>7} {'rms Z':>6} {'pos':>4}")
    lines = [head, "-" * len(head)]
    for n, r in cal.rigs.items():
        lines.append(f"{n:6} {r.f:9.2f} {r.f_tof:9.3f} {r.x0_cm:7.2f} {r.y0_cm:7.2f} {r.tof_gain:7.4f} "
                     f"{r.tof_offset_cm:7.2f} {r.rms_px:7.3f} {r.rms_tof_px:7.3f} {r.rms_depth_cm:6.2f} "
                     f"{r.n_positions:4d}")
    return "\n".join(lines)


@calibrate_app.command("report")
def report(
    calibration: Path = typer.Argument(..., help="calibration JSON (rigd calibrate solve)"),
    output: Path = typer.Option(..., "-o", "--output", help="PNG to write"),
) -> None:
    """Plot d against Z with the fit (colour and ToF), residuals and the depth line, as a PNG."""
    from rigd.cli.outputs import check_output_file, write_failed

    check_output_file(output, "-o")
    with user_errors():
        from calibration.calib import load_calibration
        from calibration.report import plot_report

        cal = load_calibration(calibration)
        try:
            plot_report(cal, output)
        except OSError as exc:
            raise write_failed(output, "-o", exc) from None
    typer.echo(f"wrote {output}", err=True)


@calibrate_app.command("capture")
def capture(
    out: Path = typer.Option(..., "--out", help="board-capture directory to write"),
    rig: str = typer.Option("all", "--rig", help="rig name or 'all'"),
    z: str = typer.Option("40:120:5", "--z", help="front-layer distances START:STOP:STEP cm"),
    sim: bool = typer.Option(False, "--sim", help="capture from the simulator instead of the rigs"),
    seed: int = typer.Option(0, "--seed", help="simulator seed (with --sim)"),
    yes: bool = typer.Option(False, "--yes", "-y", help="do not ask: assume the board is placed (scripts)"),
    config: Optional[Path] = typer.Option(None, "--config", help="trolley config (live capture)"),
    labels: Optional[Path] = typer.Option(None, "--labels", help="LDA labels for the live check"),
) -> None:
    """Guide the technician through the board positions: place, two shots s apart, check, redo."""
    with user_errors():
        _capture(out, rig, z, sim, seed, yes, config, labels)


def _ask_stdin(question: str) -> str:
    typer.echo(question, err=True, nl=False)
    line = sys.stdin.readline()
    if line == "":
        raise CalibrationUserError("input ended before the capture was complete",
                                   hint="use --yes to capture without questions")
    return line


def _capture(out, rig, z, sim, seed, yes, config, labels) -> None:
    from tqdm import tqdm

    from calibration.board import BoardGeometry, parse_z_range
    from calibration.captures import CaptureWriter
    from calibration.detect import load_classifier
    from calibration.errors import CalibrationError
    from calibration.workflow import run_capture

    try:
        zs = parse_z_range(z)
    except ValueError as exc:
        raise CalibrationError(f"--z: {exc}") from None
    board = BoardGeometry()
    clf = load_classifier(labels)
    with contextlib.ExitStack() as stack:
        if sim:
            from rigd.sim.board import SimBoardSource
            from rigd.sim.params import TrolleyParams

            params = TrolleyParams()
            names, baseline = [r.name for r in params.rigs], params.baseline_cm
            source = SimBoardSource(params, board, seed)
        else:
            source, names, baseline = _live_source(config, stack)
        if rig != "all" and rig not in names:
            raise CalibrationError(f"--rig: unknown rig {rig!r} (have {', '.join(names)}, all)")
        rigs = [n for n in names if rig in ("all", n)]
        writer = CaptureWriter(out, board, baseline, source="sim" if sim else "live", planned_z_cm=zs)
        ask = (lambda q: "") if yes else _ask_stdin
        with tqdm(total=len(rigs) * len(zs), desc="positions", unit="pos", disable=None if yes else True) as bar:
            run_capture(source, rigs, zs, writer, clf, ask, lambda m: typer.echo(m, err=True), auto=yes,
                        progress=lambda: bar.update(1))
    typer.echo(f"wrote {len(rigs) * len(zs)} board positions to {out}", err=True)


def _live_source(config, stack):
    """Open the rigs' cameras and the trigger controller from the trolley config."""
    from calibration.workflow import LiveBoardSource
    from drivers.colour import ColourCamera
    from drivers.errors import DeviceError
    from drivers.o3d201 import O3D201Camera
    from drivers.trigger import TriggerController
    from rigd.config import load_config

    cfg = load_config(config)
    rigs, names = {}, []
    try:
        ctl = TriggerController(cfg.controller.port, baud=cfg.controller.baud, timeout_s=cfg.controller.timeout_s)
        ctl.open()
        stack.callback(ctl.close)
        for i, r in enumerate(cfg.rigs):
            name = r.name or f"rig{i}"
            col = ColourCamera(r.colour.device, width=r.colour.width, height=r.colour.height,
                               pixel_format=r.colour.pixel_format, exposure_us=r.colour.exposure_us,
                               name=f"{name}.colour")
            tof = O3D201Camera(r.tof.host, xmlrpc_port=r.tof.xmlrpc_port, data_port=r.tof.data_port,
                               timeout_s=r.tof.timeout_s, name=f"{name}.tof")
            for dev in (col, tof):
                dev.open()
                stack.callback(dev.close)
            tof.configure(trigger_mode="hw_rising")
            col.arm()
            tof.arm()
            rigs[name] = (col, tof)
            names.append(name)
        ctl.arm()
    except DeviceError as exc:
        raise CalibrationUserError(f"live capture: {exc}", hint="use --sim to try the workflow without hardware")
    # the two shots are one trigger interval apart in distance mode; 5 cm (the paper's s) otherwise
    baseline_cm = getattr(cfg.trigger, "interval_mm", 50.0) / 10.0
    source = LiveBoardSource(rigs, ctl, baseline_cm=baseline_cm,
                             ticks_per_mm=getattr(cfg.trigger, "ticks_per_mm", None))
    return source, names, baseline_cm


def register(app: typer.Typer) -> None:
    """Add this module's commands to the root app."""
    app.add_typer(calibrate_app, name="calibrate")
