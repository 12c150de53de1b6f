"""Issue 11: leaf area and pose robust to what stereo delivers on a leaf — half its pixels without a
depth, many of the rest matched to the background far behind, noise on the others — against the
known area of a drawn leaf and, on a small simulated greenhouse scene, the simulator's truth."""

import cv2
import numpy as np
import pytest

from calibration.models import ColourModel
from processing.measure.area import leaf_surface
from processing.measure.pose import leaf_pose
from processing.measure.quadric import ransac_plane

CM = ColourModel(1100.0)


def _leaf(noise_cm=0.0, missing=0.0, wrong=0.0, seed=0):
    """A 160 x 120 px leaf on a plane tilted 35 degrees about the vertical axis at ~80 cm: (z, mask,
    true area cm², exact z). ``missing``: share of pixels without a depth; ``wrong``: share of the
    others at a depth anywhere from 100 to 600 cm (matched to the background). The noise is
    correlated over ~3 px, as matching windows make it."""
    h, w = 480, 1280
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    t = np.tan(np.radians(35))
    exact = 80.0 / (1 - t * (xx - CM.xm) / CM.f)  # Z = 80 + t X, X = (x - xm) Z / f
    mask = (xx >= 560) & (xx < 720) & (yy >= 180) & (yy < 300)
    # True area: width along the plane between the outline's pixel corners times the height,
    # which grows with Z along the leaf.
    zs = [80.0 / (1 - t * (xs - CM.xm) / CM.f) for xs in (559.5, 719.5)]
    width = np.hypot(*((559.5 - CM.xm) * zs[0] / CM.f - (719.5 - CM.xm) * zs[1] / CM.f, zs[1] - zs[0]))
    s = np.linspace(0, 1, 2001)
    true = float(np.trapezoid(120 * (zs[0] + s * (zs[1] - zs[0])) / CM.f, s) * width)
    rng = np.random.default_rng(seed)
    z = exact.copy()
    if noise_cm:
        n = cv2.GaussianBlur(rng.normal(0, 1, z.shape).astype(np.float32), (0, 0), 3)
        z += n * (noise_cm / n[mask].std())
    bad = rng.random(z.shape) < wrong
    z[bad] = rng.uniform(100, 600, int(bad.sum()))
    z[rng.random(z.shape) < missing] = np.nan
    return z.astype(np.float32), mask, true, exact


def test_ransac_plane_finds_the_surface_most_wrong_depths_miss():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 100, 2000), rng.uniform(0, 80, 2000)
    z = 75 + 0.1 * x - 0.05 * y
    bad = rng.random(2000) < 0.6  # most depths wrong: their median is not on the leaf
    z = np.where(bad, rng.uniform(90, 400, 2000), z)
    inl = ransac_plane(x, y, z, 1.0)
    assert inl[~bad].all() and inl[bad].mean() < 0.02
    assert (ransac_plane(x, y, z, 1.0) == inl).all()  # seeded: the same answer every time


def test_area_of_a_leaf_with_stereo_like_depth_is_right_and_raw_is_far_off():
    z, mask, true, _ = _leaf(noise_cm=0.3, missing=0.5, wrong=0.35)
    new = leaf_surface(z, mask, CM, with_raw=True, surface_tol_cm=1.5, noise_cm=0.1)
    assert new["area_cm2"] == pytest.approx(true, rel=0.06)
    assert abs(new["area_raw_cm2"] - true) > 10 * abs(new["area_cm2"] - true)
    # The quadric seeded at the median depth (the previous step) keeps wrong depths in the fit.
    old = leaf_surface(z, mask, CM, surface_tol_cm=0.0, noise_cm=0.0)
    assert abs(old["area_cm2"] - true) > 3 * abs(new["area_cm2"] - true)


def test_noisy_depth_grows_the_span_instead_of_inflating_the_area():
    z, mask, true, _ = _leaf(noise_cm=0.4)
    grown = leaf_surface(z, mask, CM, surface_tol_cm=1.5, noise_cm=0.1)
    least = leaf_surface(z, mask, CM, surface_tol_cm=1.5, noise_cm=0.0)
    assert grown["area_cm2"] == pytest.approx(true, rel=0.03)
    assert grown["span"] > least["span"]
    assert least["area_cm2"] > 1.05 * true  # the smallest span follows the noise: every slope steeper
    # Exact depth: nothing to average, the least smoothing stays.
    ze, mask, true, _ = _leaf()
    exact = leaf_surface(ze, mask, CM, surface_tol_cm=1.5, noise_cm=0.1)
    assert exact["span"] == least["span"] and exact["area_cm2"] == pytest.approx(true, rel=0.01)


def test_pose_from_the_fitted_surface_is_the_leafs_own():
    z, mask, _, exact = _leaf(noise_cm=0.3, missing=0.5, wrong=0.35)
    srf = leaf_surface(z, mask, CM, surface_tol_cm=1.5, noise_cm=0.1, with_surface=True)
    ys, xs = np.nonzero(mask)
    X, Y = CM.backproject(xs, ys, exact[ys, xs])
    truth = np.median(np.stack([X, Y, exact[ys, xs]], 1), 0)
    got = leaf_pose(z, mask, CM, surface=srf["surface"])
    assert np.abs(np.array([got["cx_cm"], got["cy_cm"], got["cz_cm"]]) - truth).max() < 0.5
    assert got["facing"] == pytest.approx(np.cos(np.radians(35)), abs=0.03)


def test_greenhouse_leaves_on_the_pipelines_stereo_depth_against_the_simulators_truth():
    # The simulator's leaf masks on the depth the pipeline computes (greenhouse preset: about half
    # of a leaf's pixels without a depth, many of the rest matched far behind): every complete
    # view's smoothed area against the leaf's true area, raw beside it. ~15 s: the one test of the
    # area on real stereo output (before the robust surface: RMSE 180 % of the mean on these views).
    from processing.depth.pipeline import depth_image
    from processing.measure.leaves import labelled_leaves, measure_leaves
    from processing.params import Params
    from rigd.sim.params import TrolleyParams
    from rigd.sim.presets import make_scene
    from rigd.sim.render import render_trigger

    tp, p = TrolleyParams(), Params()
    scene = make_scene(1, "greenhouse", tp, n_plants=2)
    true = {lf.id: lf.area_cm2 for lf in scene.leaves}
    rig = tp.rigs[1]
    cm, tm = ColourModel(rig.camera.f), rig.camera.tof_model()
    frames = {t: render_trigger(scene, t, depthcam=False, rigs=[1]) for t in range(2, 7)}
    got, raw, want = [], [], []
    for t in range(2, 6):
        f0, f1, tr = frames[t].rigs[rig.name], frames[t + 1].rigs[rig.name], frames[t].truth.rigs[rig.name]
        z = depth_image(f0.colour, f1.colour, f0.tof_distance, cm, tm, tp.baseline_cm, p).z_cm
        labels, leaves = labelled_leaves(tr.colour_leaf_id, p.min_px)
        for row in measure_leaves(z, labels, leaves, cm, p):
            if tr.leaves[row["leaf"]].complete:
                got.append(row["area_cm2"]), raw.append(row["area_raw_cm2"]), want.append(true[row["leaf"]])
    got, raw, want = map(np.array, (got, raw, want))
    assert len(want) >= 15
    rmse = np.sqrt(np.mean((got - want) ** 2))
    assert rmse <= 0.20 * want.mean()
    assert np.corrcoef(got, want)[0, 1] >= 0.75
    assert np.sqrt(np.mean((raw - want) ** 2)) > 10 * rmse  # the unsmoothed 'terrace' is far worse
