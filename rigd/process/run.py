"""Process a session: for each rig and trigger, depth (ToF range + stereo), leaves, areas.

The stereo partner of trigger i is trigger i+1 (i-1 for the session's last trigger); its
baseline is the measured travel between the two, from ``/triggers["position_mm"]``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rigd.errors import UserError


class ProcessError(UserError):
    """Bad input to the processing stage (one line, exit 2)."""


@dataclass
class ImageResult:
    rig: str
    trigger: int
    partner: int
    baseline_cm: float
    labels: np.ndarray | None  # leaf label image
    leaves: list[dict] = field(default_factory=list)
    depth_s: float = 0.0
    area_s: float = 0.0
    status: str = "ok"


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


def process_image(ref, partner, dist_m, cm, tm, baseline_cm: float):
    """One reference image -> (disparity, depth cm, labels, leaves list of dicts, depth_s, area_s)."""
    from rigd.process.area import leaf_area_cm2
    from rigd.process.leaves import segment
    from rigd.process.stereo import depth_from_disparity, match
    from rigd.process.tof_range import disparity_range

    t0 = time.perf_counter()
    rng = disparity_range(dist_m, cm, tm, baseline_cm)
    disp = match(ref, partner, rng, sign=1 if baseline_cm > 0 else -1)
    z = depth_from_disparity(disp, cm.f, baseline_cm)
    t1 = time.perf_counter()
    labels, leaves = segment(ref, disp)
    rows = []
    for lf in leaves:
        x0, y0, x1, y1 = lf.bbox
        rows.append(dict(leaf=lf.label, area_cm2=leaf_area_cm2(z, lf.mask, cm), pixels=lf.pixels,
                         mean_z_cm=float(np.nanmean(z[lf.mask])), median_disparity=lf.median_disparity,
                         x0=x0, y0=y0, x1=x1, y1=y1))
    t2 = time.perf_counter()
    return disp, z, labels, rows, t1 - t0, t2 - t1


def process_session(session: Path, out: Path, *, rigs: list[str] | None = None, triggers: str | None = None,
                    overlay_dir: Path | None = None, calibration: Path | None = None,
                    progress: Callable[[int, int], None] | None = None) -> dict:
    """Run the stage over a session and write ``out``; returns the summary document."""
    from rigd.process import leaves as LV, stereo as ST, tof_range as TR, area as AR
    from rigd.process.overlay import write_overlay
    from rigd.process.results import write_results
    from rigd.session import open_session
    from rigd.session.errors import SessionError

    session = Path(session)
    if not session.exists():
        raise ProcessError(f"{session}: no such file")
    try:
        reader = open_session(session)
    except SessionError as exc:
        raise ProcessError(f"{session}: not a readable rigd session ({str(exc).splitlines()[0]})") from None
    except OSError as exc:
        raise ProcessError(f"{session}: not a rigd session ({str(exc).splitlines()[0]})") from None
    with reader:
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
        pos_mm = reader.triggers["position_mm"].astype(float)
        if overlay_dir is not None:
            try:
                Path(overlay_dir).mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ProcessError(f"--overlay {overlay_dir}: cannot create ({exc.strerror})") from None
        leaf_rows, image_rows = [], []
        total = len(names) * len(rows_range)
        done = 0
        overlays = []
        for name in names:
            rc = cal.rig(name)
            cm, tm = rc.colour_model(), rc.tof_model()
            rd = reader.rig(name)
            status = rd.status
            for i in rows_range:
                j = i + 1 if i + 1 < n else i - 1
                s_cm = (pos_mm[j] - pos_mm[i]) / 10.0
                res = dict(rig=name, trigger=i, partner=j, baseline_cm=s_cm, n_leaves=0, depth_s=0.0,
                           area_s=0.0, status="ok")
                if status[i] != 0 or status[j] != 0:
                    res["status"] = "skipped-frame"
                elif abs(s_cm) < 0.1:
                    res["status"] = "skipped-nomove"
                else:
                    ref = rd.colour(i)
                    disp, z, labels, lrows, ds, as_ = process_image(ref, rd.colour(j), rd.tof_distance(i),
                                                                    cm, tm, s_cm)
                    res.update(n_leaves=len(lrows), depth_s=ds, area_s=as_)
                    for lr in lrows:
                        leaf_rows.append(dict(lr, rig=name, trigger=i, baseline_cm=s_cm))
                    if overlay_dir is not None:
                        overlays.append(str(write_overlay(Path(overlay_dir) / f"{name}_t{i:04d}.png",
                                                          ref, labels, lrows)))
                image_rows.append(res)
                done += 1
                if progress:
                    progress(done, total)
        params = dict(r=TR.R_PATCH, k=TR.K_PAD, T_d=ST.T_D, radius=ST.RADIUS, eps=ST.EPS,
                      gamma=LV.GAMMA, T_c=LV.T_C, exg_t=LV.EXG_T, min_grey=LV.MIN_GREY, edge_i=LV.EDGE_I,
                      edge_d=LV.EDGE_D, min_px=LV.MIN_PX, open_r=LV.OPEN_R, grow_px=LV.GROW_PX, smooth_sigma=AR.SMOOTH_SIGMA)
        from rigd import __version__

        try:
            write_results(out, leaf_rows, image_rows, attrs=dict(
                session=str(session), session_id=reader.info.session_id, row_id=reader.info.row_id,
                software_version=__version__, params=params))
        except OSError as exc:
            raise ProcessError(f"-o {out}: cannot write ({exc.strerror or exc})") from None
    per_rig = {}
    for name in names:
        lr = [x for x in leaf_rows if x["rig"] == name]
        per_rig[name] = dict(images=sum(1 for x in image_rows if x["rig"] == name and x["status"] == "ok"),
                             leaves=len(lr), area_cm2=round(float(sum(x["area_cm2"] for x in lr)), 2))
    return dict(session=str(session), results=str(out), triggers=[rows_range.start, rows_range.stop],
                rigs=per_rig, leaves=len(leaf_rows),
                total_area_cm2=round(float(sum(x["area_cm2"] for x in leaf_rows)), 2),
                skipped=[dict(rig=x["rig"], trigger=x["trigger"], status=x["status"])
                         for x in image_rows if x["status"] != "ok"],
                overlays=overlays)
