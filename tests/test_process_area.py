"""Leaf area from a depth map (seed 000 section 6) against the simulator's mesh truth."""

import numpy as np
import pytest

from calibration.models import ColourModel
from processing.measure.area import leaf_area_cm2, smooth_depth
from processing.params import Params
from processing.runner import process_image
from rigd.sim.params import TrolleyParams
from rigd.sim.render import render_trigger
from rigd.sim.scene import Scene

RIG = 1


def _pair(scene, i, rig=RIG):
    a = render_trigger(scene, i, depthcam=False, rigs=[rig])
    b = render_trigger(scene, i + 1, depthcam=False, rigs=[rig])
    return a, b


def test_flat_square_leaf_true_depth_is_exact():
    tp = TrolleyParams()
    cm = ColourModel(tp.rigs[RIG].camera.f)
    for size, z in ((8.0, 80.0), (5.0, 65.0)):
        sc = Scene.empty(tp)
        sc.add_square_leaf((20.0, -tp.rigs[RIG].height_cm, z), size)
        t = render_trigger(sc, 4, depthcam=False, rigs=[RIG]).truth.rigs[tp.rigs[RIG].name]
        m = t.colour_leaf_id > 0
        area = leaf_area_cm2(t.colour_depth, m, cm)
        # Fronto-parallel: exactly pixel count x footprint (Z/f)^2 ...
        assert area == pytest.approx(m.sum() * (z / cm.f) ** 2, rel=1e-6)
        # ... which is the true area up to the rasterisation of the outline (+-1 px per side).
        side_px = size * cm.f / z
        assert area == pytest.approx(size * size, rel=2.0 / side_px)


def test_flat_square_leaf_from_stereo_depth():
    # A textured square in an empty scene, measured end to end from its two images and ToF frame.
    tp = TrolleyParams()
    cp = tp.rigs[RIG].camera
    cm = ColourModel(cp.f)
    sc = Scene.empty(tp)
    sc.add_square_leaf((22.0, -tp.rigs[RIG].height_cm + 2.0, 75.0), 9.0)
    a, b = _pair(sc, 4)
    n = tp.rigs[RIG].name
    dep, labels, rows, _ = process_image(a.rigs[n].colour, b.rigs[n].colour, a.rigs[n].tof_distance,
                                         cm, cp.tof_model(), tp.baseline_cm, Params(method="guided"))
    z = dep.z_cm
    m = a.truth.rigs[n].colour_leaf_id > 0
    assert leaf_area_cm2(z, m, cm) == pytest.approx(81.0, rel=0.05)
    # The detector finds it as one leaf with about the right area too.
    assert len(rows) >= 1
    big = max(rows, key=lambda r: r["pixels"])
    assert big["area_cm2"] == pytest.approx(81.0, rel=0.10)
    assert big["mean_z_cm"] == pytest.approx(75.0, abs=1.0)


def test_smoothing_keeps_a_tilted_plane():
    yy, xx = np.mgrid[0:60, 0:80].astype(np.float32)
    z = 70 + 0.3 * xx + 0.1 * yy
    mask = (xx - 40) ** 2 / 30 ** 2 + (yy - 30) ** 2 / 20 ** 2 < 1
    s = smooth_depth(z, mask, 8.0)
    assert np.nanmax(np.abs(s[mask] - z[mask])) < 1e-3
    assert np.isnan(s[~mask]).all()


def test_fully_visible_leaves_of_a_generated_scene():
    tp = TrolleyParams()
    scene = Scene.generate(1, tp, n_plants=3)
    true_area = {lf.id: lf.area_cm2 for lf in scene.leaves}
    measured, truth = [], []
    for rig, i in ((1, 3), (2, 3)):
        a, b = _pair(scene, i, rig)
        n = tp.rigs[rig].name
        cp = tp.rigs[rig].camera
        cm = ColourModel(cp.f)
        # The guided-filter matcher: the default SGM on the paper's eq. 9 weights flattens the
        # dark, tilted simulated leaves (areas ~30 % low, docs/processing.md "Known limits").
        dep, *_ = process_image(a.rigs[n].colour, b.rigs[n].colour, a.rigs[n].tof_distance, cm,
                                cp.tof_model(), tp.baseline_cm, Params(method="guided"))
        disp, z = dep.disparity, dep.z_cm
        t = a.truth.rigs[n]
        for lid, s in t.leaves.items():
            m = t.colour_leaf_id == lid
            # Leaves the ToF range covers (outside it the full-range fallback is coarser).
            if s.complete and dep.match.has_range[m].mean() >= 0.95:
                measured.append(leaf_area_cm2(z, m, cm))
                truth.append(true_area[lid])
    measured, truth = np.array(measured), np.array(truth)
    assert truth.size >= 5
    rel = measured / truth - 1
    # Stereo noise on tilted, cupped leaves: median within 15 %, no systematic bias beyond 10 %.
    assert np.median(np.abs(rel)) <= 0.15, rel
    assert abs(np.median(rel)) <= 0.10, rel
    assert np.corrcoef(measured, truth)[0, 1] > 0.85
