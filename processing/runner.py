"""The runner: execute a processing plan over a session (depth, leaves, areas) and write results.

The session is opened read-only through ``rigd.session.reader``; the plan comes from
``processing.plan``; every parameter from ``processing.params`` (stored in the results).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from processing.errors import ProcessingError
from processing.params import Params

ProcessError = ProcessingError  # the name the first version used


def parse_triggers(spec: str | None, n: int) -> range:
    """``"3"``, ``"0:10"`` (end exclusive), ``"5:"`` -> a range of session rows; errors name the value."""
    if n == 0:
        raise ProcessError("the session has no triggers")
    if not spec:
        return range(n)
    try:
        if ":" in spec:
            a, b = spec.split(":", 1)
            lo, hi = int(a) if a else 0, int(b) if b else n
        else:
            lo = int(spec)
            hi = lo + 1
    except ValueError:
        raise ProcessError(f"--triggers {spec!r}: expected N or START:END") from None
    if not (0 <= lo < hi <= n):
        raise ProcessError(f"--triggers {spec!r} out of range: the session has triggers 0..{n - 1}")
    return range(lo, hi)


def session_calibration(reader, override: Path | None):
    """The Calibration to use: ``override`` file, else the one recorded in the session."""
    from calibration.calib import load_calibration, parse_calibration
    from calibration.errors import CalibrationError

    try:
        if override is not None:
            return load_calibration(override)
        cal = reader.calibration
        if not cal or "_unparsed" in cal and not cal.get("format"):
            raise ProcessError(f"{reader.path}: the session has no calibration; set `calibration` in the "
                               "config before scanning or pass --calibration FILE")
        return parse_calibration(json.dumps(cal), f"{reader.path}:/calibration")
    except CalibrationError as exc:
        raise ProcessError(str(exc)) from None


def open_reader(session: Path):
    """The session, read-only; a missing or foreign file is one ProcessingError."""
    from rigd.session.errors import SessionError
    from rigd.session.reader import open_session

    session = Path(session)
    if not session.exists():
        raise ProcessError(f"{session}: no such file")
    try:
        return open_session(session)
    except SessionError as exc:
        raise ProcessError(f"{session}: not a readable rigd session ({str(exc).splitlines()[0]})") from None
    except OSError as exc:
        raise ProcessError(f"{session}: not a rigd session ({str(exc).splitlines()[0]})") from None


def process_image(ref, partner, dist_m, cm, tm, baseline_cm: float, params: Params | None = None):
    """One reference image -> (DepthImage, labels, leaves list of dicts, area_s)."""
    from processing.depth.pipeline import depth_image
    from processing.measure.area import leaf_area_cm2
    from processing.segment.leaves import segment

    p = params or Params()
    dep = depth_image(ref, partner, dist_m, cm, tm, baseline_cm, p)
    t1 = time.perf_counter()
    disp, z = dep.disparity, dep.z_cm
    labels, leaves = segment(ref, disp, params=p)
    rows = []
    for lf in leaves:
        x0, y0, x1, y1 = lf.bbox
        rows.append(dict(leaf=lf.label, area_cm2=leaf_area_cm2(z, lf.mask, cm, sigma=p.smooth_sigma,
                                                               outlier_cm=p.outlier_cm),
                         pixels=lf.pixels, mean_z_cm=float(np.nanmean(z[lf.mask])),
                         median_disparity=lf.median_disparity, x0=x0, y0=y0, x1=x1, y1=y1))
    return dep, labels, rows, time.perf_counter() - t1


def process_session(session: Path, out: Path, *, rigs: list[str] | None = None, triggers: str | None = None,
                    overlay_dir: Path | None = None, calibration: Path | None = None,
                    params: Params | None = None,
                    progress: Callable[[int, int], None] | None = None,
                    shown: Callable[[np.ndarray], np.ndarray] | None = None,
                    plots_dir: Path | None = None, csv_dir: Path | None = None) -> dict:
    """Run the stage over a session and write ``out``; returns the summary document.

    ``shown``: what the overlays show of a frame (see :func:`processing.overlay.write_overlay`).
    ``plots_dir``: PNGs of the ToF segmentation and the measured leaf lengths;
    ``csv_dir``: tof_leaves.csv and leaf_lengths.csv (processing.leaf_stages)."""
    from processing.overlay import write_overlay
    from processing.plan import plan_pairs
    from processing.results import write_results
    p = params or Params()
    session = Path(session)
    with open_reader(session) as reader:
        cal = session_calibration(reader, calibration)
        names = rigs or list(reader.rigs)
        for r in names:
            if r not in reader.rigs:
                raise ProcessError(f"--rig {r!r}: the session has rigs {', '.join(reader.rigs)}")
            if r not in cal.rigs:
                raise ProcessError(f"--rig {r!r}: the calibration has no such rig ({', '.join(cal.rigs)})")
        n = reader.n_triggers
        rows_range = parse_triggers(triggers, n)
        if n < 2:
            raise ProcessError(f"{session}: stereo needs at least 2 triggers (the session has {n})")
        if overlay_dir is not None:
            try:
                Path(overlay_dir).mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ProcessError(f"--overlay {overlay_dir}: cannot create ({exc.strerror})") from None
        for flag, d in (("--plots", plots_dir), ("--csv", csv_dir)):
            if d is not None:
                try:
                    Path(d).mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise ProcessError(f"{flag} {d}: cannot create ({exc.strerror})") from None
        plan = plan_pairs({name: reader.rig(name).status for name in names},
                          reader.triggers["position_mm"], rows_range)
        leaf_rows, image_rows, overlays = [], [], []
        models = {}
        for done, job in enumerate(plan, 1):
            if job.rig not in models:
                rc = cal.rig(job.rig)
                models[job.rig] = (rc.colour_model(), rc.tof_model(), reader.rig(job.rig))
            cm, tm, rd = models[job.rig]
            res = dict(rig=job.rig, trigger=job.trigger, partner=job.partner, baseline_cm=job.baseline_cm,
                       n_leaves=0, depth_s=0.0, area_s=0.0, tof_share=0.0, occluded_share=0.0, status=job.status)
            if job.skip is None:
                ref = rd.colour(job.trigger)
                dep, labels, lrows, as_ = process_image(ref, rd.colour(job.partner), rd.tof_distance(job.trigger),
                                                        cm, tm, job.baseline_cm, p)
                res.update(n_leaves=len(lrows), depth_s=dep.seconds, area_s=as_, tof_share=dep.tof_share,
                           occluded_share=float(dep.match.occluded.mean()))
                for lr in lrows:
                    leaf_rows.append(dict(lr, rig=job.rig, trigger=job.trigger, baseline_cm=job.baseline_cm))
                if overlay_dir is not None:
                    overlays.append(str(write_overlay(Path(overlay_dir) / f"{job.rig}_t{job.trigger:04d}.png",
                                                      ref, labels, lrows, shown)))
            image_rows.append(res)
            if progress:
                progress(done, len(plan))
        from processing.leaf_stages import run_leaf_stages

        stages = run_leaf_stages(reader, cal, names, rows_range, plots_dir=plots_dir, shown=shown)
        from importlib.metadata import version

        __version__ = version("rigd")
        try:
            write_results(out, leaf_rows, image_rows, attrs=dict(
                session=str(session), session_id=reader.info.session_id, row_id=reader.info.row_id,
                software_version=__version__, params=p.model_dump(),
                plan=[j.as_dict() for j in plan], notes=stages["notes"], **stages["params"]),
                tables=stages["tables"])
        except OSError as exc:
            raise ProcessError(f"-o {out}: cannot write ({exc.strerror or exc})") from None
        csv_files = _write_csvs(csv_dir, stages["tables"]) if csv_dir is not None else []
    per_rig = {}
    for name in names:
        lr = [x for x in leaf_rows if x["rig"] == name]
        ok = [x for x in image_rows if x["rig"] == name and x["status"] == "ok"]
        per_rig[name] = dict(images=len(ok), leaves=len(lr), area_cm2=round(float(sum(x["area_cm2"] for x in lr)), 2),
                             tof_share=round(float(np.mean([x["tof_share"] for x in ok])), 3) if ok else None)
    return dict(session=str(session), results=str(out), triggers=[rows_range.start, rows_range.stop],
                rigs=per_rig, leaves=len(leaf_rows),
                total_area_cm2=round(float(sum(x["area_cm2"] for x in leaf_rows)), 2),
                skipped=[dict(rig=x["rig"], trigger=x["trigger"], status=x["status"])
                         for x in image_rows if x["status"] != "ok"],
                overlays=overlays, params=p.model_dump(),
                tof_leaves=len(stages["tables"]["tof_leaves"]),
                tof_targets=sum(1 for r in stages["tables"]["tof_leaves"] if r["has_target"]),
                leaf_lengths=len(stages["tables"]["leaf_lengths"]), notes=stages["notes"],
                plots=stages["plots"], csv=csv_files)


def _write_csvs(csv_dir: Path, tables: dict[str, list[dict]]) -> list[str]:
    from processing.results import EXTRA_TABLES, write_csv

    try:
        return [str(write_csv(Path(csv_dir) / f"{name}.csv", rows, EXTRA_TABLES[name])) for name, rows in tables.items()]
    except OSError as exc:
        raise ProcessError(f"--csv {csv_dir}: cannot write ({exc.strerror or exc})") from None
