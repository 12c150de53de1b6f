"""Calibration recovers the simulator's truth on noisy two-layer boards (seed 000, eqs. 5-8)."""

import numpy as np
import pytest

from calibration.board import BoardGeometry, parse_z_range
from calibration.detect import load_classifier
from calibration.solve import fit_rig, observe
from rigd.sim.board import board_centre, render_shot
from rigd.sim.params import CameraParams

BOARD = BoardGeometry()
S = 5.0

CASES = [  # (seed, camera truth) -- all away from the defaults
    (11, CameraParams(f=1200.0, tof_f=85.0, x0=4.0, y0=-2.5, tof_gain=1.0, tof_offset_cm=1.5)),
    (12, CameraParams(f=1010.0, tof_f=92.0, x0=-3.2, y0=1.7, tof_gain=1.03, tof_offset_cm=-2.0)),
    (13, CameraParams(f=1160.0, tof_f=80.5, x0=1.1, y0=3.4, tof_gain=0.97, tof_offset_cm=4.0,
                      tof_noise_m=0.006, colour_noise=3.0)),
]


@pytest.fixture(scope="module")
def clf():
    return load_classifier()  # the labels shipped in calibration/labels/


@pytest.fixture(scope="module")
def fits(clf):
    """Each case calibrated once over the full 40:120:5 range (shared by the tests below)."""
    cache = {}

    def get(seed, cam):
        if seed not in cache:
            cache[seed] = _calibrate(cam, seed, clf, parse_z_range("40:120:5"))
        return cache[seed]
    return get


def _calibrate(cam, seed, clf, zs):
    rng = np.random.default_rng(seed)
    obs = []
    for z in zs:
        centre = board_centre(S, rng)
        shots = [render_shot(cam, BOARD, z, i, S, centre, rng) for i in (0, 1)]
        obs.append(observe("sim", "rig0", z, [(s.colour, s.tof_distance, s.tof_amplitude) for s in shots],
                           BOARD, S, clf))
    return fit_rig("rig0", obs, BOARD, S)


@pytest.mark.parametrize("seed,cam", CASES, ids=[f"seed{c[0]}" for c in CASES])
def test_recovers_truth_over_full_range(seed, cam, fits):
    r = fits(seed, cam)
    assert abs(r.f / cam.f - 1) < 0.005
    assert abs(r.f_tof / cam.tof_f - 1) < 0.01
    assert abs(r.x0_cm - cam.x0) < 0.3
    assert abs(r.y0_cm - cam.y0) < 0.3
    assert abs(r.tof_gain / cam.tof_gain - 1) < 0.01
    assert abs(r.tof_offset_cm - cam.tof_offset_cm) < 1.0
    assert r.n_positions == 17 and all(p.n_colour > 0 for p in r.residuals)
    assert r.rms_px < 0.2  # sub-pixel centres


def test_calibrated_models_map_tof_to_colour_like_truth(fits):
    seed, cam = CASES[0]
    r = fits(seed, cam)
    from calibration.models import tof_to_colour

    rng = np.random.default_rng(3)
    xp, yp = rng.uniform(5, 58, 200), rng.uniform(5, 42, 200)
    z_m = cam.tof_model().tof_from_z(rng.uniform(55, 120, 200))
    x_t, y_t, Z_t = tof_to_colour(cam.colour_model(), cam.tof_model(), xp, yp, z_m)
    x_c, y_c, Z_c = tof_to_colour(r.colour_model(), r.tof_model(), xp, yp, z_m)
    assert np.max(np.abs(Z_c - Z_t)) < 0.5  # cm
    assert np.max(np.hypot(x_c - x_t, y_c - y_t)) < 1.0  # colour px (1 ToF px ~ 13 colour px)


def test_residuals_per_position_are_recorded(fits):
    seed, cam = CASES[1]
    r = fits(seed, cam)
    assert [p.z_cm for p in r.residuals] == parse_z_range("40:120:5")
    for p in r.residuals:
        assert p.n_colour >= 3 and p.rms_px is not None and p.rms_px < 0.3
        assert p.n_tof >= 1 and p.rms_tof_px < 0.3
        assert abs(p.depth_residual_cm) < 0.5
    # the report's points are the observations: one colour point per matched square pair
    assert len(r.points.colour) == sum(p.n_colour for p in r.residuals) + sum(1 for q in r.points.colour if not q[2])
