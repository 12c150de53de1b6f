"""A labelled set for ``rigd process tune``: a session plus a directory of leaf label masks.

Label masks are named ``<rig>_t<NNNN>.png`` (the session row, as the overlays are), one
grey value per labelled leaf, 0 elsewhere, the colour image's size (8 or 16 bit). Each is
matched with the partner the plan gives it; only the depth stage runs while tuning.
"""

from __future__ import annotations

import re
from pathlib import Path

from processing.errors import ProcessingError
from processing.params import Params, save_params

LABEL_NAME = re.compile(r"^(?P<rig>.+)_t(?P<trigger>\d{4,})\.png$")


def tune_session(session: Path, labels_dir: Path, out: Path, *, start: Params | None = None, iterations: int = 2,
                 seed: int = 0, calibration: Path | None = None, grid: dict | None = None, progress=None) -> dict:
    from processing.depth.pipeline import depth_image
    from processing.depth.quality import read_label_mask
    from processing.plan import plan_pairs
    from processing.runner import open_reader, session_calibration
    from processing.tune import Sample, tune

    labels_dir = Path(labels_dir)
    if not labels_dir.is_dir():
        raise ProcessingError(f"--labels {labels_dir}: not a directory")
    files = sorted(p for p in labels_dir.glob("*.png") if LABEL_NAME.match(p.name))
    if not files:
        raise ProcessingError(f"--labels {labels_dir}: no label masks named <rig>_t<NNNN>.png")
    samples = []
    with open_reader(session) as reader:
        cal = session_calibration(reader, calibration)
        n = reader.n_triggers
        for f in files:
            m = LABEL_NAME.match(f.name)
            rig, i = m["rig"], int(m["trigger"])
            if rig not in reader.rigs or rig not in cal.rigs:
                raise ProcessingError(f"{f}: no rig {rig!r} in the session and its calibration")
            if not 0 <= i < n:
                raise ProcessingError(f"{f}: trigger {i} out of range (the session has 0..{n - 1})")
            try:
                lab = read_label_mask(f)
            except ValueError as exc:
                raise ProcessingError(str(exc)) from None
            rd = reader.rig(rig)
            job = plan_pairs({rig: rd.status}, reader.triggers["position_mm"], range(i, i + 1))[0]
            if job.skip:
                raise ProcessingError(f"{f}: trigger {i} cannot be matched ({job.status})")
            ref, partner, dist = rd.colour(i), rd.colour(job.partner), rd.tof_distance(i)
            if lab.shape != ref.shape[:2]:
                raise ProcessingError(f"{f}: label mask is {lab.shape[1]} x {lab.shape[0]} px, the colour image "
                                      f"{ref.shape[1]} x {ref.shape[0]} px")
            rc = cal.rig(rig)
            cm, tm = rc.colour_model(), rc.tof_model()
            samples.append(Sample(depth=lambda p, a=(ref, partner, dist, cm, tm, job.baseline_cm):
                                  depth_image(*a, params=p).disparity, labels=lab))
    p0 = start or Params()
    best, best_s, hist = tune(samples, p0, grid=grid, iterations=iterations, seed=seed, progress=progress)
    save_params(best, out, comment=f"rigd process tune: sum S {hist[0]['score']:.4f} -> {best_s:.4f} "
                                   f"over {len(samples)} labelled images of {Path(session).name}")
    changed = {k: v for k, v in best.model_dump().items() if v != p0.model_dump()[k]}
    return dict(params=str(out), images=len(samples), score_start=round(hist[0]["score"], 4),
                score_tuned=round(best_s, 4), changed=changed)
