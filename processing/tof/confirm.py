"""Confirm probing targets across neighbouring triggers of the same rig (beyond the seeds).

One ToF frame cannot tell a leaf's true tilt from a smooth error over the image: another
ToF on the same modulation channel adds a beating depth ripple of several cm that a
5-10 px quadric fits as a tilt of tens of degrees, with a low residual. Such errors change
from trigger to trigger (phase, flying pixels, noise), the leaf does not: between two
triggers the trolley only travels along the row by the encoder's distance (camera X).
So a frame's candidate target (processing.tof.segment) stands only if every neighbouring
frame that sees the target point has a leaf surface there, at the same depth and with the
same normal (``TofParams.confirm_deg`` / ``confirm_dz_cm``). Fewer targets, but a robot
is not sent to a point one frame alone vouches for (seed 001 probes only leaves it trusts).

Pure: segmentations in, the leaves' ``target`` / ``confirm_*`` fields updated.
"""

from __future__ import annotations

import numpy as np

from processing.tof import surface as S
from processing.tof.params import TofParams
from processing.tof.segment import TofSegmentation


def surface_at(seg: TofSegmentation, tof_model, X: float, Y: float, Z: float):
    """(depth cm, unit normal) of the leaf surface ``seg`` has where the point (X, Y, Z) of its
    camera frame projects; None if that is outside the frame, "" if no leaf is there."""
    u, v = tof_model.project(X, Y, Z)
    u, v = int(round(float(u))), int(round(float(v)))
    h, w = seg.labels.shape
    if not (0 <= u < w and 0 <= v < h):
        return None
    lab = int(seg.labels[v, u])
    leaf = next((lf for lf in seg.leaves if lf.label == lab), None) if lab else None
    if leaf is None:
        return ""
    ox, oy = seg.origin_cm
    coef = np.asarray(leaf.coef)
    x, y = (X - ox) / S.UNIT_CM, (Y - oy) / S.UNIT_CM
    return float(S.evaluate(coef, x, y)), S.normal(coef, x, y)


def confirm_targets(seg: TofSegmentation, neighbours: list[tuple[TofSegmentation, float]], tof_model,
                    params: TofParams | None = None) -> None:
    """``neighbours``: (segmentation of another trigger of the same rig, encoder travel in cm from
    this trigger to that one). A leaf point at X here is at X - travel there."""
    p = params or TofParams()
    for lf in seg.leaves:
        if lf.target == "none" or lf.target_cm is None:
            continue
        X, Y, Z = lf.target_cm
        n = -np.asarray(lf.approach)
        degs, dzs, agree = [], [], True
        for nb, travel in neighbours:
            s = surface_at(nb, tof_model, X - travel, Y, Z)
            if s is None:  # out of that frame's view: it says nothing
                continue
            if s == "":  # no leaf there in that frame (removed, invalid, background)
                degs.append(90.0)
                dzs.append(float("inf"))
                agree = False
                continue
            z, nn = s
            deg = float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(n, nn)))))))
            dz = abs(z - Z)
            degs.append(deg)
            dzs.append(dz)
            agree &= deg <= p.confirm_deg and dz <= p.confirm_dz_cm
        lf.confirm_views = len(degs)
        if degs:
            lf.confirm_deg, lf.confirm_dz_cm = max(degs), max(dzs)
        lf.target = "unconfirmed" if not degs else "ok" if agree else "refused"
