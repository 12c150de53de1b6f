"""ToF search range (eqs. 13-15) and range-restricted stereo against the simulator's truth."""

import numpy as np
import pytest
from scipy.ndimage import maximum_filter, minimum_filter

from calibration.models import ColourModel
from rigd.process.stereo import depth_from_disparity, match
from rigd.process.tof_range import disparity_range
from rigd.sim.params import TrolleyParams
from rigd.sim.render import render_trigger
from rigd.sim.scene import Scene

RIG = 1


@pytest.fixture(scope="module")
def pair():
    tp = TrolleyParams()
    scene = Scene.generate(1, tp, n_plants=3)
    r0 = render_trigger(scene, 3, depthcam=False, rigs=[RIG])
    r1 = render_trigger(scene, 4, depthcam=False, rigs=[RIG])
    cp = tp.rigs[RIG].camera
    name = tp.rigs[RIG].name
    cm, tm = ColourModel(cp.f), cp.tof_model()
    rng = disparity_range(r0.rigs[name].tof_distance, cm, tm, tp.baseline_cm)
    t = r0.truth.rigs[name]
    d_true = tp.baseline_cm * cp.f / np.where(t.colour_depth > 0, t.colour_depth, np.nan)
    return dict(tp=tp, cm=cm, tm=tm, rng=rng, t=t, d_true=d_true,
                ref=r0.rigs[name].colour, partner=r1.rigs[name].colour)


def _clean_tof_coverage(p):
    """Leaf pixels whose ToF pixel and its 8 neighbours see the same leaf (not a mixed pixel)."""
    t, cm, tm = p["t"], p["cm"], p["tm"]
    yy, xx = np.nonzero(t.colour_leaf_id > 0)
    Z = t.colour_depth[yy, xx]
    X, Y = cm.backproject(xx, yy, Z)
    u, v = tm.project(X, Y, Z)
    ui = np.clip(np.round(u).astype(int), 0, tm.width - 1)
    vi = np.clip(np.round(v).astype(int), 0, tm.valid_rows - 1)
    tid = t.tof_leaf_id[: tm.valid_rows]
    pure = minimum_filter(tid, 3, mode="nearest") == maximum_filter(tid, 3, mode="nearest")
    ok = (tid[vi, ui] == t.colour_leaf_id[yy, xx]) & pure[vi, ui]
    m = np.zeros(t.colour_leaf_id.shape, bool)
    m[yy[ok], xx[ok]] = True
    return m & p["rng"].valid


def test_true_disparity_inside_tof_range(pair):
    rng, d = pair["rng"], pair["d_true"]
    cov = _clean_tof_coverage(pair)
    assert cov.sum() > 2000
    inside = (d[cov] >= rng.d_min[cov]) & (d[cov] <= rng.d_max[cov])
    assert inside.mean() >= 0.95, inside.mean()
    # The range is narrow where the ToF sees a leaf cleanly (that is its point).
    assert np.median(rng.d_max[cov] - rng.d_min[cov]) < 12


def test_tof_splat_matches_true_depth(pair):
    z, t = pair["rng"].z_tof, pair["t"]
    m = (t.colour_leaf_id > 0) & np.isfinite(z)
    assert np.median(np.abs(z[m] - t.colour_depth[m])) < 1.5  # cm: alignment of eqs. 7-8 and 1-2


def test_stereo_disparity_error_on_leaves(pair):
    rng = pair["rng"]
    disp = match(pair["ref"], pair["partner"], rng, sign=1)
    leaf = (pair["t"].colour_leaf_id > 0) & rng.valid
    err = np.abs(disp[leaf] - pair["d_true"][leaf])
    assert np.isfinite(err).all()
    assert np.median(err) < 0.5, np.median(err)
    # Depth through eq. 5 agrees too (cm).
    z = depth_from_disparity(disp, pair["cm"].f, pair["tp"].baseline_cm)
    assert np.median(np.abs(z[leaf] - pair["t"].colour_depth[leaf])) < 1.0
    assert np.isnan(disp[~rng.valid]).all()


def test_stereo_backward_pair_matches_forward(pair):
    # Reference = later image, partner = earlier one (sign -1): the same disparities.
    tp, cm, tm = pair["tp"], pair["cm"], pair["tm"]
    scene = Scene.generate(1, tp, n_plants=3)
    r1 = render_trigger(scene, 4, depthcam=False, rigs=[RIG])
    name = tp.rigs[RIG].name
    rng1 = disparity_range(r1.rigs[name].tof_distance, cm, tm, tp.baseline_cm)
    disp = match(r1.rigs[name].colour, pair["ref"], rng1, sign=-1)
    t1 = r1.truth.rigs[name]
    leaf = (t1.colour_leaf_id > 0) & rng1.valid
    d_true = tp.baseline_cm * cm.f / t1.colour_depth[leaf]
    assert np.median(np.abs(disp[leaf] - d_true)) < 0.5
