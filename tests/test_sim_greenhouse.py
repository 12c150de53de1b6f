"""The greenhouse preset: plants as specified, exact truth, artefacts where (and only where) they should be."""

import numpy as np
import pytest

from rigd.sim.mesh import Kind
from rigd.sim.params import TrolleyParams
from rigd.sim.presets import GREENHOUSE, GreenhouseParams, make_scene
from rigd.sim.render import render_tof, render_trigger

TROLLEY = TrolleyParams()


@pytest.fixture(scope="module")
def scene():
    return make_scene(5, GREENHOUSE, TROLLEY, n_plants=5)


@pytest.fixture(scope="module")
def trigger(scene):
    return render_trigger(scene, 3, depthcam=False)


def test_plants_have_pepper_like_leaf_counts_and_areas(scene):
    gh = scene.look
    counts = [len(p.leaf_ids) for p in scene.plants]
    assert all(n <= gh.leaves_max for n in counts)
    assert np.mean(counts) >= gh.leaves_min  # a leaf whose pose never fits the volume is dropped, rarely
    areas = np.array([lf.area_cm2 for lf in scene.leaves])
    assert areas.min() >= 20.0 - 1e-6 and areas.max() <= 200.0 + 1e-6
    assert abs(areas.mean() - gh.leaf_area_mean_cm2) < 12.0  # ~300 leaves, sd ~38 cm2: se ~2 cm2
    assert {Kind.FRUIT, Kind.FLOWER, Kind.POST, Kind.FLOOR, Kind.TAG, Kind.BACK_ROW} <= set(m.kind for m in scene.meshes)


def test_leaf_truth_midrib_length_and_normal_from_the_mesh(scene):
    for lf in scene.leaves[:40]:
        grid = lf.mesh.vertices.reshape(9, 5, 3)  # LEAF_NU x LEAF_NV, midrib = middle column
        mid = grid[:, 2]
        assert lf.length_cm == pytest.approx(float(np.linalg.norm(np.diff(mid, axis=0), axis=1).sum()))
        assert lf.chord_cm == pytest.approx(float(np.linalg.norm(mid[-1] - mid[0])))
        n = np.array(lf.normal)
        assert np.linalg.norm(n) == pytest.approx(1.0) and n[2] <= 0  # unit, towards the cameras
        tris = lf.mesh.vertices[lf.mesh.faces]
        cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        assert abs(float(np.dot(cross.sum(0), n))) == pytest.approx(float(np.linalg.norm(cross.sum(0))))


def test_masks_are_exact_and_the_canopy_is_dense(scene, trigger):
    shown = []
    for name, t in trigger.truth.rigs.items():
        # the per-leaf counts agree with the mask, leaf ids only on leaf pixels
        assert t.leaf_pixels() == {i: s.visible_px for i, s in t.leaves.items()}
        assert ((t.colour_leaf_id > 0) == (t.colour_kind == Kind.LEAF)).all()
        assert t.colour_specular is not None and t.colour_specular.dtype == bool
        assert "_".join([name, "colour_specular"]) in trigger.truth.arrays()
        if name != "rig0":  # rig0 looks at the pots and their labels
            shown.append(sum(s.visible_px >= 200 for s in t.leaves.values()))
    assert min(shown) >= 10
    kinds = set(np.unique(np.concatenate([t.colour_kind.ravel() for t in trigger.truth.rigs.values()])))
    assert {Kind.LEAF, Kind.STEM, Kind.BACK_ROW} <= kinds


def test_sunlight_changes_between_triggers(scene):
    from rigd.sim.render import colour_camera, surface

    st = scene.effects
    sf = surface(scene, colour_camera(scene, 2, 3))
    a, b = st.sun_strength(sf, 3), st.sun_strength(sf, 4)  # same surface points, next trigger
    lit = (a > 0) | (b > 0)
    assert lit.mean() > 0.1
    assert np.abs(a - b)[lit].mean() > 0.2 * scene.look.sun * 0.5
    assert np.array_equal(st.sun_strength(sf, 3), a)  # seeded: asking again gives the same light


def test_tof_interference_only_for_rigs_sharing_frequency_and_slot(scene):
    assert scene.look.tof_channels[1] == scene.look.tof_channels[3] != scene.look.tof_channels[0]
    apart = make_scene(5, GREENHOUSE, TROLLEY, n_plants=5)
    apart.look = apart.look.model_copy(update={"tof_channels": [(0, 0), (1, 0), (2, 0), (1, 1)]})
    for rig, shares in ((0, False), (1, True), (3, True), (2, False)):
        d_shared, _, _ = render_tof(scene, rig, 3, noise=False)
        d_apart, _, _ = render_tof(apart, rig, 3, noise=False)
        valid = (d_shared > 0) & (d_apart > 0)
        diff = np.abs(d_shared - d_apart)[valid]
        if shares:
            assert diff.mean() > 0.002  # metres: the beat of the foreign light
        else:
            assert diff.max() == 0.0


def test_params_are_recorded_and_validated():
    gh = GreenhouseParams()
    assert GreenhouseParams.model_validate(gh.model_dump(mode="json")) == gh
    with pytest.raises(ValueError):
        GreenhouseParams(sun=-1)
    with pytest.raises(ValueError):
        make_scene(1, "jungle")
