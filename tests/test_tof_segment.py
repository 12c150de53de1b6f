"""ToF-only leaf segmentation (processing.tof) against known geometry and the simulator's truth."""

import numpy as np
import pytest

from calibration.models import ToFModel
from processing.tof import surface as S
from processing.tof.params import TofParams
from processing.tof.score import match, probe_ok
from processing.tof.segment import segment_frame

TM = ToFModel(f=88.0, x0_cm=2.0, y0_cm=-3.0, gain=1.0, offset_cm=1.5)


def _planes_frame(planes, rows=48, invalid=-1.0):
    """Distance/amplitude of a 64 x 50 frame seeing planes n.(P - c) = 0, each inside a pixel box."""
    d = np.full((50, 64), invalid, np.float32)
    a = np.zeros((50, 64), np.float32)
    truth = np.zeros((rows, 64), int)
    yp, xp = np.mgrid[0:rows, 0:64].astype(float)
    rx, ry = (xp - TM.xm) / TM.f, (yp - TM.ym) / TM.f  # X = x0 + rx Z, Y = y0 + ry Z
    for k, (n, c, box, amp) in enumerate(planes, 1):
        n, c = np.asarray(n, float), np.asarray(c, float)
        # n.(x0 + rx Z - cx, y0 + ry Z - cy, Z - cz) = 0
        Z = (n @ c - n[0] * TM.x0_cm - n[1] * TM.y0_cm) / (n[0] * rx + n[1] * ry + n[2])
        x0, y0, x1, y1 = box
        m = np.zeros((rows, 64), bool)
        m[y0:y1, x0:x1] = True
        d[:rows][m] = TM.tof_from_z(Z[m])
        a[:rows][m] = amp
        truth[m] = k
    return d, a, truth


def test_moment_sums_give_the_least_squares_fit_of_the_union():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-1, 1, (2, 60))
    z = 80 + 3 * x - 2 * y + 0.7 * x * x + rng.normal(0, 0.1, 60)
    lab = np.r_[np.ones(30, int), 2 * np.ones(30, int)]
    m = S.Moments.of_labels(lab, x, y, z, 3)
    coef = S.fit(m.AtA[1] + m.AtA[2], m.Atz[1] + m.Atz[2], 60, ridge=0.0)
    want = np.linalg.lstsq(S.design(x, y), z, rcond=None)[0]
    assert coef == pytest.approx(want, abs=1e-8)
    assert S.mse(coef, m.AtA[1] + m.AtA[2], m.Atz[1] + m.Atz[2], m.ztz[1] + m.ztz[2], 60) == pytest.approx(
        np.mean((S.design(x, y) @ want - z) ** 2), rel=1e-6)


def test_two_tilted_planes_come_out_as_two_leaves_with_their_normals_areas_and_targets():
    n1 = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    n2 = np.array([-0.5, 0.0, -1.0]) / np.linalg.norm([-0.5, 0.0, -1.0])
    d, a, truth = _planes_frame([(n1, (0, 0, 80), (8, 10, 24, 30), 900.0),
                                 (n2, (0, 0, 84), (30, 12, 50, 34), 300.0)])
    seg = segment_frame(d, a, TM, TofParams())
    assert seg.note is None and len(seg.leaves) == 2
    m = match(seg.labels, truth, 10)
    assert m["detected"] == 2 and min(m["ious"]) > 0.9
    for lf in seg.leaves:
        k = int(np.bincount(truth[seg.labels == lf.label]).argmax())
        n = n1 if k == 1 else n2
        assert np.degrees(np.arccos(abs(np.dot(lf.normal, n)))) < 1.0
        # true area: the pixels' footprints on the plane
        ys, xs = np.nonzero(truth == k)
        Z = TM.z_from_tof(d[ys, xs])
        true_area = np.sum((Z / TM.f) ** 2) / abs(n[2])
        assert lf.area_cm2 == pytest.approx(true_area, rel=0.02)
        assert lf.target_px is not None
        tn = np.broadcast_to(n, truth.shape + (3,))
        ok = probe_ok(lf, seg.labels, truth, tn)
        assert ok["ok"] and ok["clear_px"] >= 3 and ok["angle_deg"] < 1.0
        assert np.dot(lf.approach, [0, 0, 1]) > 0  # the probe moves away from the camera, onto the leaf


def test_far_small_and_low_segments_are_removed():
    n = np.array([0.0, 0.0, -1.0])
    d, a, _ = _planes_frame([(n, (0, 0, 200), (2, 2, 20, 20), 800.0),  # the row behind
                             (n, (0, 0, 80), (40, 2, 42, 4), 800.0),  # 4 px
                             (n, (0, 0, 80), (30, 30, 50, 46), 800.0)])  # low in the image
    seg = segment_frame(d, a, TM, TofParams(), height_cm=50.0)
    assert seg.leaves == []
    assert seg.removed["off_plant"] >= 2  # the far one and the one below the pots' top (height 60 - Y)


def test_all_invalid_frame_gives_a_note_not_a_crash():
    seg = segment_frame(np.full((50, 64), -1.0), np.zeros((50, 64)), TM)
    assert seg.leaves == [] and "valid" in seg.note and (seg.labels == 0).all()
    seg = segment_frame(np.full((50, 64), np.nan), np.full((50, 64), 500.0), TM)
    assert seg.leaves == [] and seg.note


def test_simulated_clean_frame_against_truth():
    from rigd.sim.presets import CLEAN, make_scene
    from rigd.sim.render import leaf_ids, render_tof

    scene = make_scene(3, CLEAN)
    rig = scene.trolley.rigs[2]
    dist, amp, sf = render_tof(scene, 2, 4)
    truth = leaf_ids(sf)
    seg = segment_frame(dist, amp, rig.camera.tof_model(), TofParams(), height_cm=rig.height_cm)
    m = match(seg.labels, truth, 20)
    assert m["leaves"] >= 3 and m["detected"] / m["leaves"] >= 0.4
    tn = np.stack(sf.normal, axis=-1)
    checks = [probe_ok(lf, seg.labels, truth, tn) for lf in seg.leaves if lf.target_px is not None]
    assert checks and all(c["on_leaf"] for c in checks)
    assert np.mean([c["ok"] for c in checks]) >= 0.75
    for lf in seg.leaves:  # centroids of the segments on leaves are where the truth depth says
        on = (seg.labels == lf.label) & (truth > 0)
        if on.sum() > lf.pixels / 2:
            assert lf.centroid_cm[2] == pytest.approx(float(np.median(sf.Z[on])), abs=2.0)


# -- targets confirmed across neighbouring triggers (processing/tof/confirm.py) ---------------
N_TILT = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])


def _leaf_seen_from(x_cm: float, ripple_m: float = 0.0, box=(16, 10, 42, 36)):
    """A tilted leaf filling ``box`` (ToF px, at encoder position 0), seen by the rig at encoder
    position ``x_cm`` (the leaf stays put, the camera frame moves by the travel); ``ripple_m``: a
    plane-wave depth ripple over the image as another ToF on the same channel adds
    (rigd/sim/effects.py)."""
    shift = int(round(x_cm * TM.f / 80.0))
    x0, y0, x1, y1 = box
    d, a, truth = _planes_frame([(N_TILT, (-x_cm, 0, 80), (x0 - shift, y0, x1 - shift, y1), 900.0)])
    yy, xx = np.mgrid[0:50, 0:64]
    d = np.where(d > 0, d + ripple_m * np.sin(2 * np.pi * (0.04 * xx + 0.02 * yy) + 0.4), d)
    return segment_frame(d, a, TM, TofParams()), truth


def _target_leaf(seg):
    assert len(seg.leaves) == 1
    return seg.leaves[0]


def test_a_target_the_neighbouring_triggers_see_alike_is_confirmed():
    from processing.tof.stage import confirm_rig

    position_cm = [0.0, 0.0, 0.0, -5.0, 0.0, 5.0]
    segs = {t: _leaf_seen_from(position_cm[t])[0] for t in (3, 4, 5)}
    confirm_rig(segs, position_cm, TM)
    for t, seg in segs.items():
        lf = _target_leaf(seg)
        assert lf.target == "ok" and lf.row()["has_target"]
        assert lf.confirm_views == 2  # confirm_triggers = 2: the other two on either side
        assert lf.confirm_deg < 1.0 and lf.confirm_dz_cm < 0.2


def test_a_rippled_frame_is_refused_and_a_lone_frame_stays_unconfirmed():
    from processing.tof.stage import confirm_rig

    small = (24, 16, 36, 28)  # 144 px: the ripple tilts it without splitting it
    clean, _ = _leaf_seen_from(0.0, box=small)
    rippled, truth = _leaf_seen_from(5.0, ripple_m=0.03, box=small)
    lf = _target_leaf(rippled)
    assert lf.target == "candidate"  # one frame alone finds nothing wrong ...
    tn = np.broadcast_to(N_TILT, truth.shape + (3,))
    assert probe_ok(lf, rippled.labels, truth, tn)["angle_deg"] > 20  # ... though its normal is off
    confirm_rig({0: clean, 1: rippled}, [0.0, 5.0], TM)
    assert lf.target == "refused" and not lf.row()["has_target"] and lf.confirm_deg > 10
    assert _target_leaf(clean).target == "refused"  # the pair disagrees: neither is trusted
    alone, _ = _leaf_seen_from(0.0)
    empty = segment_frame(np.full((50, 64), -1.0), np.zeros((50, 64)), TM)
    confirm_rig({0: alone, 1: empty}, [0.0, 5.0], TM)  # a neighbour without valid pixels says nothing
    assert _target_leaf(alone).target == "unconfirmed" and not _target_leaf(alone).row()["has_target"]


def test_simulated_greenhouse_confirmed_targets_hold_against_truth():
    """rig1 and rig3 share a ToF channel in the greenhouse look (interference ripple): their
    candidates are refused; the confirmed targets of every rig pass the probing check."""
    from processing.tof.stage import confirm_rig
    from rigd.sim.presets import GREENHOUSE, make_scene
    from rigd.sim.render import leaf_ids, render_tof

    scene = make_scene(2, GREENHOUSE)
    position_cm = [scene.shift_cm(i) for i in range(10)]
    states = {}
    for r in (1, 2):
        rig = scene.trolley.rigs[r]
        tm = rig.camera.tof_model()
        frames = {t: render_tof(scene, r, t) for t in (6, 7, 8)}
        segs = {t: segment_frame(d, a, tm, TofParams(), height_cm=rig.height_cm) for t, (d, a, _) in frames.items()}
        confirm_rig(segs, position_cm, tm)
        states[r] = [lf.target for lf in segs[7].leaves]
        sf = frames[7][2]
        tn = np.stack(sf.normal, axis=-1)
        for lf in segs[7].leaves:
            if lf.target == "ok":
                assert probe_ok(lf, segs[7].labels, leaf_ids(sf), tn)["ok"]
    assert "ok" in states[2] and "ok" not in states[1]
