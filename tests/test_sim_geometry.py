"""Simulator geometry against the paper's camera models (eqs. 1-2, 5, 7-8) and mesh truth, on both presets."""

import numpy as np
import pytest

from calibration.models import ColourModel, ToFModel
from rigd.sim.mesh import Kind, triangle_areas
from rigd.sim.params import CameraParams, RigParams, TrolleyParams
from rigd.sim.presets import PRESETS
from rigd.sim.render import colour_camera, render_colour, render_rig, render_tof, surface
from rigd.sim.scene import Scene

# non-default truth so a renderer that ignores a parameter fails
CAM = CameraParams(f=1050.0, tof_f=91.0, x0=3.0, y0=-2.5, tof_gain=1.02, tof_offset_cm=2.0)
TROLLEY = TrolleyParams(baseline_cm=4.0, rigs=[RigParams(name=f"rig{i}", height_cm=h, camera=CAM)
                                              for i, h in enumerate((35.0, 110.0, 185.0, 260.0))])


def _centroid(mask):
    ys, xs = np.nonzero(mask)
    assert len(xs) > 0, "marker not rendered"
    return xs.mean(), ys.mean()


def _marker_points(n, rng, rig_h, shift, cam_half_w, cam_half_h, f, zs=(55.0, 120.0)):
    pts = []
    for _ in range(n):
        Z = rng.uniform(*zs)
        X = shift + rng.uniform(-0.7, 0.7) * cam_half_w * Z / f
        Y = -rig_h + rng.uniform(-0.7, 0.7) * cam_half_h * Z / f
        pts.append((X, Y, Z))
    return pts


@pytest.mark.parametrize("preset", PRESETS)
def test_colour_marker_lands_where_eqs_1_2_say(preset):
    rng = np.random.default_rng(5)
    model = ColourModel(f=CAM.f)
    errs = []
    for rig, trig in [(0, 0), (1, 3), (3, 7), (2, 1)]:
        h = TROLLEY.rigs[rig].height_cm
        shift = TROLLEY.baseline_cm * trig
        for X, Y, Z in _marker_points(5, rng, h, shift, 640, 240, CAM.f):
            scene = Scene.empty(TROLLEY, preset=preset)
            scene.add_marker((X, Y, Z), size_cm=0.8)
            sf = surface(scene, colour_camera(scene, rig, trig))  # geometry only, no shading
            cx, cy = _centroid(sf.kind == Kind.MARKER)
            ex, ey = model.project(X, Y + h, Z, shift_cm=shift)  # camera-local Y = Y - (-h)
            errs.append((cx - ex, cy - ey))
    errs = np.array(errs)
    assert np.abs(errs).max() < 0.5
    assert np.abs(errs.mean(0)).max() < 0.15  # no systematic half-pixel offset


@pytest.mark.parametrize("preset", PRESETS)
def test_tof_marker_lands_where_eqs_7_8_say(preset):
    rng = np.random.default_rng(6)
    model = ToFModel(f=CAM.tof_f, x0_cm=CAM.x0, y0_cm=CAM.y0)
    errs = []
    for rig, trig in [(0, 0), (1, 2), (2, 5), (3, 9)]:
        h = TROLLEY.rigs[rig].height_cm
        shift = TROLLEY.baseline_cm * trig
        for X, Y, Z in _marker_points(5, rng, h, shift, 32, 24, CAM.tof_f):
            scene = Scene.empty(TROLLEY, preset=preset)
            scene.add_marker((X, Y, Z), size_cm=7.0)
            _, _, sf = render_tof(scene, rig, trig, noise=False)
            cx, cy = _centroid(sf.kind == Kind.MARKER)
            ex, ey = model.project(X, Y + h, Z, shift_cm=shift)
            errs.append((cx - ex, cy - ey))
            assert np.allclose(sf.Z[sf.kind == Kind.MARKER], Z, rtol=1e-5)
    errs = np.array(errs)
    assert np.abs(errs).max() < 0.5
    assert np.abs(errs.mean(0)).max() < 0.2


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("Z", [58.0, 85.0, 118.0])
def test_colour_disparity_is_s_f_over_Z(Z, preset):
    """Shift of a textured leaf between images i and i+1 (phase correlation on the pixels) = s f / Z."""
    import cv2

    scene = Scene.empty(TROLLEY, preset=preset)
    if scene.look is not None:
        # Geometry, not light: the greenhouse's sun flecks move between the two images (on purpose: stereo
        # is not brightness-consistent), a flat waxy leaf squarely facing the flash is one clipped
        # highlight, and its smooth texture under the sensor noise leaves phase correlation +-1.5 px to
        # go on. Those would decide the peak here; the camera effects (defocus, motion blur,
        # vignetting, flash shadows, Bayer noise) stay on.
        scene.look = scene.look.model_copy(update={"specular": 0.0, "sun": 0.0, "leaf_texture": 1.0})
    scene.add_square_leaf((10.0, -110.0, Z), 40.0)
    a, _ = render_colour(scene, 1, 2)
    b, _ = render_colour(scene, 1, 3)
    rows, cols = slice(140, 340), slice(440, 840)  # inside the leaf in both images
    # the channel with the most texture that is not clipped (a near green leaf saturates under greenhouse light)
    ch = max(range(3), key=lambda c: a[rows, cols, c].std() if a[rows, cols, c].max() < 255 else -1.0)
    ga = a[..., ch].astype(np.float32)
    gb = b[..., ch].astype(np.float32)
    (dx, dy), _ = cv2.phaseCorrelate(ga[rows, cols], gb[rows, cols])
    expected = TROLLEY.baseline_cm * CAM.f / Z  # the camera moves +X, so the scene moves left
    assert abs(-dx - expected) < 0.25, (dx, expected)
    assert abs(dy) < 0.25


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("Z,size", [(60.0, 8.0), (95.0, 14.0), (120.0, 5.0)])
def test_flat_square_leaf_area_from_masks_and_depth(Z, size, preset):
    scene = Scene.empty(TROLLEY, preset=preset)
    leaf = scene.add_square_leaf((1.3, -35.7, Z), size)
    assert leaf.area_cm2 == pytest.approx(size * size)
    _, truth = render_rig(scene, 0, 0, noise=False)
    m = truth.colour_leaf_id == leaf.id
    est = float(((truth.colour_depth[m] / CAM.f) ** 2).sum())
    side_px = size * CAM.f / Z
    # a side of side_px pixels covers floor or ceil of it: at most ~2/side_px relative error
    assert est == pytest.approx(size * size, rel=2.5 / side_px)
    seen = truth.leaves[leaf.id]
    assert seen.in_frame and seen.complete
    assert seen.projected_px == pytest.approx((size * CAM.f / Z) ** 2, rel=1e-6)


@pytest.mark.parametrize("preset", PRESETS)
def test_tof_square_leaf_area(preset):
    scene = Scene.empty(TROLLEY, preset=preset)
    leaf = scene.add_square_leaf((2.0, -112.0, 100.0), 30.0)
    _, truth = render_rig(scene, 1, 0, noise=False)
    m = truth.tof_leaf_id == leaf.id
    est = float(((truth.tof_depth[m] / CAM.tof_f) ** 2).sum())
    assert est == pytest.approx(900.0, rel=2.5 / (30.0 * CAM.tof_f / 100.0))


@pytest.mark.parametrize("preset", PRESETS)
def test_occlusion_nearer_leaf_wins(preset):
    scene = Scene.empty(TROLLEY, preset=preset)
    far = scene.add_square_leaf((0.0, -35.0, 110.0), 20.0)
    near = scene.add_square_leaf((0.0, -35.0, 60.0), 5.0)
    _, truth = render_rig(scene, 0, 0, noise=False)
    c = truth.colour_leaf_id[239:241, 639:641]
    assert (c == near.id).all()
    assert truth.colour_depth[240, 640] == pytest.approx(60.0, rel=1e-5)
    # the truth reports how much of the far leaf is hidden: its projection minus the near one's
    far_side, near_side = 20.0 * CAM.f / 110.0, 5.0 * CAM.f / 60.0  # px
    far_px, near_px = far_side**2, near_side**2
    # pixel quantisation: each side may round by one pixel
    assert truth.leaves[far.id].visible_px == pytest.approx(far_px - near_px, abs=2.5 * (far_side + near_side))
    assert truth.leaves[far.id].fraction == pytest.approx(1 - near_px / far_px, abs=0.02)
    assert not truth.leaves[far.id].complete and truth.leaves[near.id].complete


@pytest.mark.parametrize("preset", PRESETS)
def test_generated_leaves_have_their_stated_area_and_lie_in_range(preset):
    scene = Scene.generate(11, TROLLEY, n_plants=3, preset=preset)
    assert len(scene.leaves) > 60
    z_lo, z_hi = ((scene.params.leaf_z_min_cm, scene.params.leaf_z_max_cm) if scene.look is None
                  else (scene.look.leaf_z_min_cm, scene.look.leaf_z_max_cm))
    for lf in scene.leaves:
        v = lf.mesh.vertices
        assert 20.0 - 1e-6 <= lf.area_cm2 <= 200.0 + 1e-6
        assert float(triangle_areas(v[lf.mesh.faces]).sum()) == pytest.approx(lf.area_cm2)
        assert z_lo <= v[:, 2].min() and v[:, 2].max() <= z_hi
        assert lf.length_cm > np.sqrt(lf.area_cm2)  # elongated blades
        assert lf.chord_cm <= lf.length_cm + 1e-9  # a bent midrib is longer than its chord


@pytest.mark.parametrize("preset", PRESETS)
def test_plant_tops_appear_in_the_upper_rig(preset):
    scene = Scene.generate(2, TROLLEY, n_plants=4, preset=preset)
    top = scene.plants[0]
    # leaves high on the plant are seen by rig3 (260 cm), not rig0 (35 cm)
    from rigd.sim.render import render_trigger

    r = render_trigger(scene, 2, depthcam=False, noise=False)
    seen = {name: set(t.leaf_pixels()) for name, t in r.truth.rigs.items()}
    heights = {lf.id: -lf.centroid[1] for lf in scene.leaves}
    assert seen["rig3"] and seen["rig0"]
    assert np.median([heights[i] for i in seen["rig3"]]) > 200
    assert np.median([heights[i] for i in seen["rig0"]]) < 90
    assert top.id.startswith("SPICY-G")
