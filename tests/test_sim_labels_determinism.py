"""QR labels are readable and where the truth says; same seed -> same bytes."""

import numpy as np
import pytest

from calibration.models import ColourModel
from rigd.sim.params import TrolleyParams
from rigd.sim.presets import PRESETS
from rigd.sim.render import render_colour, render_trigger
from rigd.sim.scene import Scene
from rigd.sim.truth import label_sightings

TROLLEY = TrolleyParams()


@pytest.fixture(scope="module")
def scene():
    return Scene.generate(1, TROLLEY, n_plants=4)


def test_plant_ids_look_like_labels(scene):
    ids = [p.id for p in scene.plants]
    assert len(set(ids)) == 4
    for k, pid in enumerate(ids):
        assert pid.startswith("SPICY-G") and pid.endswith(f"-P{k + 1:02d}")


def test_visible_labels_match_projection_of_pot_positions(scene):
    """Which labels are fully in view at each trigger follows from the plants' label corners and eqs. 1-2."""
    model = ColourModel(f=TROLLEY.rigs[0].camera.f)
    h0 = TROLLEY.rigs[0].height_cm
    seen_any = False
    for i in range(0, 41, 5):
        shift = scene.shift_cm(i)
        expected = {}
        for p in scene.plants:
            c = p.label_corners()
            x, y = model.project(c[:, 0], c[:, 1] + h0, c[:, 2], shift_cm=shift)
            if (x >= -0.5).all() and (x <= 1279.5).all() and (y >= -0.5).all() and (y <= 479.5).all():
                expected[p.id] = (x.min(), y.min(), x.max(), y.max())
        _, sf = render_colour(scene, 0, i, noise=False)
        from rigd.sim.render import colour_camera

        got = {s.plant_id: s for s in label_sightings(scene, colour_camera(scene, 0, i), sf.kind, sf.obj) if s.in_frame}
        assert set(got) == set(expected), i
        for pid, (x0, y0, x1, y1) in expected.items():
            bx0, by0, bx1, by1 = got[pid].bbox
            assert abs(bx0 - x0) <= 1 and abs(bx1 - x1) <= 1 and abs(by0 - y0) <= 1 and abs(by1 - y1) <= 1
            assert got[pid].fraction == pytest.approx(1.0, abs=0.03)  # nothing hangs in front of labels
            seen_any = True
    assert seen_any


def test_labels_decode_with_plain_pyzbar(scene):
    from pyzbar import pyzbar

    decoded_any = 0
    for i in (0, 8, 16):
        r = render_trigger(scene, i, depthcam=False, rigs=[0])
        img = r.rigs["rig0"].colour
        want = {s.plant_id for s in r.truth.rigs["rig0"].labels if s.in_frame}
        seen = {s.plant_id for s in r.truth.rigs["rig0"].labels}
        got = {d.data.decode() for d in pyzbar.decode(np.ascontiguousarray(img[..., 1]))}
        # every whole card decodes; a card cut at the image edge may still decode if its code is inside
        assert want <= got <= seen, i
        decoded_any += len(want)
    assert decoded_any >= 2


def test_only_the_lowest_rig_sees_labels(scene):
    r = render_trigger(scene, 4, depthcam=True, noise=False)
    assert r.truth.rigs["rig0"].labels
    assert not any(r.truth.rigs[n].labels for n in ("rig1", "rig2", "rig3"))
    assert r.truth.depthcam.labels  # the depth camera sits at the lowest rig's height


def _render_bytes(seed, preset="clean"):
    s = Scene.generate(seed, TROLLEY, n_plants=2, preset=preset)
    r = render_trigger(s, 2)
    parts = [r.depth_rgb.tobytes(), r.depth_levels.tobytes()]
    for im in r.rigs.values():
        parts += [im.colour.tobytes(), im.tof_distance.tobytes(), im.tof_amplitude.tobytes()]
    parts += [a.tobytes() for _, a in sorted(r.truth.arrays().items())]
    return parts, s


@pytest.mark.parametrize("preset", PRESETS)
def test_same_seed_same_bytes_different_seed_different_scene(preset):
    a, sa = _render_bytes(7, preset)
    b, sb = _render_bytes(7, preset)
    assert a == b
    assert sa.truth_summary() == sb.truth_summary()
    sc = Scene.generate(8, TROLLEY, n_plants=2, preset=preset)
    c = render_trigger(sc, 2, depthcam=False, rigs=[0]).rigs["rig0"].colour
    assert a[2] != c.tobytes()  # rig0 colour differs
    assert [p.x_cm for p in sa.plants] != [p.x_cm for p in sc.plants]
    assert [lf.area_cm2 for lf in sa.leaves] != [lf.area_cm2 for lf in sc.leaves]
