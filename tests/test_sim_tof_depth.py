"""ToF distance/amplitude and depth-camera levels against the parameters they were rendered with."""

import numpy as np
import pytest

from calibration.models import TOF_VALID_ROWS
from rigd.sim.params import CameraParams, RigParams, TrolleyParams
from rigd.sim.render import TOF_INVALID_M, render_depthcam, render_tof, render_trigger
from rigd.sim.scene import Scene

CAM = CameraParams(tof_gain=1.03, tof_offset_cm=2.5)
TROLLEY = TrolleyParams(rigs=[RigParams(name=f"rig{i}", height_cm=h, camera=CAM)
                              for i, h in enumerate((35.0, 110.0, 185.0, 260.0))])


def _flat(Z, size=80.0):
    scene = Scene.empty(TROLLEY, seed=3)
    leaf = scene.add_square_leaf((0.0, -110.0, Z), size)
    dist, amp, sf = render_tof(scene, 1, 0)
    return scene, leaf, dist, amp, sf


@pytest.mark.parametrize("Z", [60.0, 100.0])
def test_tof_distance_of_flat_surface_follows_gain_and_offset(Z):
    _, leaf, dist, amp, sf = _flat(Z)
    on = (sf.obj == leaf.id) & (dist[:TOF_VALID_ROWS] > 0)
    assert on.sum() > 1000  # the leaf fills most of the 64 x 48 view
    d = dist[:TOF_VALID_ROWS][on]
    expected = (Z - CAM.tof_offset_cm) / CAM.tof_gain / 100.0
    sigma = CAM.tof_noise_m * expected**2 * np.sqrt(CAM.tof_amp_ref / amp[:TOF_VALID_ROWS][on])
    assert abs(d.mean() - expected) < 4 * sigma.mean() / np.sqrt(len(d))
    z = (d - expected) / sigma  # standardised residuals: the documented noise model
    assert 0.8 < z.std() < 1.2
    assert abs(z.mean()) < 0.1


def test_tof_noise_grows_with_distance():
    stds = []
    for Z in (60.0, 110.0):
        _, leaf, dist, _, sf = _flat(Z)
        on = (sf.obj == leaf.id) & (dist[:TOF_VALID_ROWS] > 0)
        stds.append((dist[:TOF_VALID_ROWS][on] - (Z - CAM.tof_offset_cm) / CAM.tof_gain / 100.0).std())
    assert stds[1] > 2.0 * stds[0]


def test_tof_invalid_pixels_and_raw_rows():
    _, leaf, dist, amp, sf = _flat(90.0, size=20.0)
    valid_rows = slice(0, TOF_VALID_ROWS)
    low = amp[valid_rows] < CAM.tof_min_amplitude
    assert low.any() and (~low).any()
    assert (dist[valid_rows][low] == TOF_INVALID_M).all()
    assert (dist[valid_rows][~low] > 0).all()
    assert (sf.obj[low] != leaf.id).all()  # the far background is what is too dark
    assert (dist[TOF_VALID_ROWS:] == TOF_INVALID_M).all() and (amp[TOF_VALID_ROWS:] == 0).all()
    assert dist.dtype == np.float32 and dist.shape == (50, 64) and amp.shape == (50, 64)


def test_amplitude_falls_with_distance_squared():
    a60 = np.median(_flat(60.0)[3][10:38, 10:54])
    a120 = np.median(_flat(120.0)[3][10:38, 10:54])
    assert a60 / a120 == pytest.approx(4.0, rel=0.08)


def test_depth_camera_levels():
    d = TROLLEY.depthcam
    scene = Scene.empty(TROLLEY, seed=1)
    scene.add_square_leaf((0.0, -35.0, 72.0), 30.0)
    rgb, levels, _, sf_d = render_depthcam(scene, 0)
    assert rgb.shape == (960, 1280, 3) and rgb.dtype == np.uint8
    assert levels.shape == (235, 237) and levels.dtype == np.uint8
    centre = levels[100:135, 100:137].astype(float)
    assert centre.mean() == pytest.approx((720.0 - d.depth_offset_mm) / d.depth_mm_per_level, abs=0.3)
    assert (levels[sf_d.Z > 80.0] == 0).all()  # background at 2.5 m is out of the 600-800 mm range
    assert (levels[0:5, 0:5] == 0).all()


def test_trigger_render_api_shapes():
    scene = Scene.generate(2, TROLLEY, n_plants=2)
    r = render_trigger(scene, 1)
    assert set(r.rigs) == {"rig0", "rig1", "rig2", "rig3"}
    for name, im in r.rigs.items():
        assert im.colour.shape == (480, 1280, 3) and im.colour.dtype == np.uint8
        assert im.tof_distance.shape == (50, 64) and im.tof_amplitude.dtype == np.float32
        t = r.truth.rigs[name]
        assert t.colour_depth.shape == (480, 1280) and t.colour_leaf_id.shape == (480, 1280)
        assert t.tof_depth.shape == (50, 64) and t.tof_leaf_id.shape == (50, 64)
    assert r.depth_rgb.shape == (960, 1280, 3) and r.depth_levels.shape == (235, 237)
    assert r.shift_cm == pytest.approx(TROLLEY.baseline_cm)


def test_tof_edge_pixels_mix_near_and_far_like_a_real_camera():
    from rigd.sim.params import SceneParams

    def edge_distances(k):
        scene = Scene.empty(TROLLEY, SceneParams(n_plants=0, tof_supersample=k))
        scene.add_square_leaf((0.0, -110.0, 100.0), 80.0)  # far wall of leaf
        scene.add_square_leaf((-20.0, -110.0, 60.0), 30.0)  # nearer leaf in front, its right edge mid-image
        dist, _, _ = render_tof(scene, 1, 0, noise=False)
        d = dist[:TOF_VALID_ROWS]
        near = (60.0 - CAM.tof_offset_cm) / CAM.tof_gain / 100
        far = (100.0 - CAM.tof_offset_cm) / CAM.tof_gain / 100
        return d, near, far

    d1, near, far = edge_distances(1)
    mixed1 = (d1 > near + 0.02) & (d1 < far - 0.02)
    assert not mixed1.any()  # point sampling: every pixel is one surface
    d3, _, _ = edge_distances(3)
    mixed3 = (d3 > near + 0.02) & (d3 < far - 0.02)
    # the seam of the point-sampled image: pixels with a neighbour on the other surface
    is_near = d1 < (near + far) / 2
    p = np.pad(is_near, 1, mode="edge")
    seam = np.zeros_like(is_near)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            seam |= p[1 + dy : 1 + dy + is_near.shape[0], 1 + dx : 1 + dx + is_near.shape[1]] != is_near
    assert mixed3.sum() >= 20  # the near leaf's edges in view: ~90 px of seam
    # mixing happens on the seam and nowhere else (the image border has no outer neighbour to compare)
    assert not (mixed3 & ~seam)[1:-1, 1:-1].any()
