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


def parse_triggers(spec: str | None, n: int) -> range:
    """``"3"``, ``"0:10"`` (end exclusive), ``"5:"`` -> a range of session rows; errors name the value."""
    if n == 0:
        raise ProcessingError("the session has no triggers")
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
        raise ProcessingError(f"--triggers {spec!r}: expected N or START:END") from None
    if not (0 <= lo < hi <= n):
        raise ProcessingError(f"--triggers {spec!r} out of range: the session has triggers 0..{n - 1}")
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
            raise ProcessingError(f"{reader.path}: the session has no calibration; set `calibration` in the "
                               "config before scanning or pass --calibration FILE")
        return parse_calibration(json.dumps(cal), f"{reader.path}:/calibration")
    except CalibrationError as exc:
        raise ProcessingError(str(exc)) from None


def open_reader(session: Path):
    """The session, read-only; a missing or foreign file is one ProcessingError."""
    from rigd.session.errors import SessionError
    from rigd.session.reader import open_session

    session = Path(session)
    if not session.exists():
        raise ProcessingError(f"{session}: no such file")
    try:
        return open_session(session)
    except SessionError as exc:
        raise ProcessingError(f"{session}: not a readable rigd session ({str(exc).splitlines()[0]})") from None
    except OSError as exc:
        raise ProcessingError(f"{session}: not a rigd session ({str(exc).splitlines()[0]})") from None


def process_image(ref, partner, dist_m, cm, tm, baseline_cm: float, params: Params | None = None):
    """One reference image -> (DepthImage, labels, leaves list of dicts, area_s).

    Pure per-image work (detection + surface + area): the rows carry everything the
    cross-view step (:mod:`processing.fuse`) needs, in camera-local cm."""
    from processing.depth.pipeline import depth_image
    from processing.fuse.ends import leaf_ends
    from processing.measure.leaves import measure_leaves
    from processing.measure.tof_tilt import tof_samples
    from processing.segment.leaves import segment

    p = params or Params()
    dep = depth_image(ref, partner, dist_m, cm, tm, baseline_cm, p)
    t1 = time.perf_counter()
    disp, z = dep.disparity, dep.z_cm
    labels, leaves = segment(ref, disp, params=p, d_far=abs(baseline_cm) * cm.f / p.plant_z_max_cm)
    tof = tof_samples(dist_m, cm, tm, p.z_near_cm) if dist_m is not None else None
    rows = leaf_ends(labels, measure_leaves(z, labels, leaves, cm, p, tof=tof), cm)
    return dep, labels, rows, time.perf_counter() - t1


def process_jobs(reader, cal, jobs, params: Params, *, overlay_dir: Path | None = None,
                 shown: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[str, list[dict]]:
    """THE per-image seam: one task's planned pairs -> table rows ``{table name: [row dict, ...]}``.

    Everything an executor runs goes through here (embedded pool, Dask worker, --follow), so a
    stage that adds per-image work or a table adds it here (and registers the table's dtype in
    ``processing.results.TABLES``); merging copies every table a part file holds."""
    from processing.overlay import write_overlay

    leaf_rows, image_rows = [], []
    models = {}
    for job in jobs:
        if job.rig not in models:
            rc = cal.rig(job.rig)
            models[job.rig] = (rc.colour_model(), rc.tof_model(), reader.rig(job.rig))
        cm, tm, rd = models[job.rig]
        res = dict(rig=job.rig, trigger=job.trigger, partner=job.partner, baseline_cm=job.baseline_cm,
                   n_leaves=0, depth_s=0.0, area_s=0.0, tof_share=0.0, occluded_share=0.0, status=job.status)
        if job.skip is None:
            ref = rd.colour(job.trigger)
            dep, labels, lrows, as_ = process_image(ref, rd.colour(job.partner), rd.tof_distance(job.trigger),
                                                    cm, tm, job.baseline_cm, params)
            res.update(n_leaves=len(lrows), depth_s=dep.seconds, area_s=as_, tof_share=dep.tof_share,
                       occluded_share=float(dep.match.occluded.mean()))
            for lr in lrows:
                leaf_rows.append(dict(lr, rig=job.rig, trigger=job.trigger, baseline_cm=job.baseline_cm))
            if overlay_dir is not None:
                write_overlay(Path(overlay_dir) / f"{job.rig}_t{job.trigger:04d}.png", ref, labels, lrows, shown)
        image_rows.append(res)
    return {"leaves": leaf_rows, "images": image_rows}


def process_session(session: Path, out: Path, *, rigs: list[str] | None = None, triggers: str | None = None,
                    overlay_dir: Path | None = None, calibration: Path | None = None,
                    params: Params | None = None,
                    progress: Callable[[int, int], None] | None = None,
                    shown: Callable[[np.ndarray], np.ndarray] | None = None, executor=None,
                    plots_dir: Path | None = None, csv_dir: Path | None = None) -> dict:
    """Run the stage over one session and write the results file ``out``; returns its summary.

    ``executor``: see ``processing.execute.executors`` (default: in this process).
    ``shown``: what the overlays show of a frame (see :func:`processing.overlay.write_overlay`).
    ``plots_dir``: PNGs of the ToF segmentation and the measured leaf lengths;
    ``csv_dir``: tof_leaves.csv and leaf_lengths.csv (processing.leaf_stages)."""
    from processing.execute.run import run_processing

    run = run_processing([Path(session)], Path(out), rigs=rigs, triggers=triggers, params=params,
                         calibration=calibration, overlay_dir=overlay_dir, shown=shown, executor=executor,
                         progress=progress, plots_dir=plots_dir, csv_dir=csv_dir)
    if run["failed"]:
        f = run["failed"][0]
        raise ProcessingError(f"{f['session']} rig {f['rig']} triggers {f['triggers'][0]}..{f['triggers'][1]}: "
                           f"{f['error']}")
    return dict(run["sessions"][0], tasks=run["tasks"], executor=run["executor"])


def summarize(session: str, out: str, rows_range: range, names: list[str], tables: dict, params: Params,
              overlays: list[str]) -> dict:
    """The summary document of one session's merged results (the CLI prints or --json's it)."""
    leaves, images = tables["leaves"], tables["images"]
    per_rig = {}
    for name in names:
        b = name.encode()
        lr = leaves[leaves["rig"] == b]
        ok = images[(images["rig"] == b) & (images["status"] == b"ok")]
        per_rig[name] = dict(images=int(len(ok)), leaves=int(len(lr)), area_cm2=round(float(lr["area_cm2"].sum()), 2),
                             tof_share=round(float(np.mean(ok["tof_share"])), 3) if len(ok) else None)
    return dict(session=session, results=out, triggers=[rows_range.start, rows_range.stop],
                rigs=per_rig, leaves=int(len(leaves)),
                total_area_cm2=round(float(leaves["area_cm2"].astype(float).sum()), 2),
                skipped=[dict(rig=x["rig"].decode(), trigger=int(x["trigger"]), status=x["status"].decode())
                         for x in images if x["status"] != b"ok"],
                overlays=overlays, params=params.model_dump(),
                physical_leaves=int(len(tables.get("physical_leaves", ()))),
                plants=[dict(plant_id=r["plant_id"].decode(), known=bool(r["known"]), n_leaves=int(r["n_leaves"]),
                             total_area_cm2=round(float(r["total_area_cm2"]), 2))
                        for r in tables.get("plants", ())])
