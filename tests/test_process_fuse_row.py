"""Issue 11, surface + area + fusion + plants on the simulator's truth leaf masks and exact depth:
the errors of this part alone (detection and stereo depth are checked elsewhere), on a small row."""

import numpy as np
import pytest

from calibration.models import ColourModel
from processing.fuse import row_results
from processing.fuse.ends import leaf_ends
from processing.measure.leaves import labelled_leaves, measure_leaves
from processing.params import Params
from rigd.sim.params import TrolleyParams
from rigd.sim.presets import make_scene
from rigd.sim.render import render_trigger


@pytest.fixture(scope="module")
def row():
    tp, p = TrolleyParams(), Params()
    scene = make_scene(3, "greenhouse", tp, n_plants=2)
    rig = 1
    name, cm = tp.rigs[rig].name, ColourModel(tp.rigs[rig].camera.f)
    dets, complete = [], set()
    for t in range(12):
        tr = render_trigger(scene, t, depthcam=False, noise=False, rigs=[rig]).truth.rigs[name]
        labels, leaves = labelled_leaves(tr.colour_leaf_id, p.min_px)
        rows = leaf_ends(labels, measure_leaves(tr.colour_depth, labels, leaves, cm, p), cm)
        dets += [dict(r, rig=name, trigger=t) for r in rows]
        complete |= {i for i, s in tr.leaves.items() if s.complete}
    pos = np.array([scene.shift_cm(t) for t in range(13)])
    # /plants as the daemon writes it: the trigger each label is first wholly in the lowest rig's view.
    cml = ColourModel(tp.rigs[0].camera.f)
    plants = []
    for pl in scene.plants:
        for t in range(12):
            cx, cy, _ = scene.colour_centre(0, t)
            c = pl.label_corners()
            u, v = cml.project(c[:, 0] - cx, c[:, 1] - cy, c[:, 2])
            if (u >= 0).all() and (u <= 2 * cml.xm).all() and (v >= 0).all() and (v <= 2 * cml.ym).all():
                plants.append(dict(plant_id=pl.id, first_trigger=t))
                break
    placed, phys, plant_rows = row_results(dets, pos, plants, cml.xm * p.label_z_cm / cml.f, p)
    return scene, placed, phys, plant_rows, complete


def test_each_complete_leaf_is_one_physical_leaf_with_its_true_area(row):
    scene, placed, phys, _, complete = row
    true = {lf.id: lf.area_cm2 for lf in scene.leaves}
    tracks = {}
    for d in placed:
        tracks.setdefault(d["leaf"], set()).add(d["physical"])  # label = truth id here
    assert len(complete) >= 5
    assert all(len(tracks[i]) == 1 for i in complete)
    fused = {pl["leaf_id"]: pl for pl in phys}
    m = np.array([fused[next(iter(tracks[i]))]["area_cm2"] for i in sorted(complete)])
    t = np.array([true[i] for i in sorted(complete)])
    assert np.corrcoef(m, t)[0, 1] >= 0.98
    assert np.sqrt(np.mean((m - t) ** 2)) <= 0.08 * t.mean()


def test_plant_totals_over_complete_leaves_are_within_ten_percent(row):
    scene, placed, phys, plant_rows, complete = row
    true = {lf.id: lf.area_cm2 for lf in scene.leaves}
    plant_of = {lf.id: scene.plants[lf.plant_index].id for lf in scene.leaves}
    of_track = {d["physical"]: d["leaf"] for d in placed}
    assert {r["plant_id"] for r in plant_rows} == {pl.id for pl in scene.plants}
    for pid in {plant_of[i] for i in complete}:
        mine = [pl for pl in phys if pl["plant_id"] == pid and of_track[pl["leaf_id"]] in complete]
        want = sum(true[i] for i in complete if plant_of[i] == pid)
        assert sum(pl["area_cm2"] for pl in mine) == pytest.approx(want, rel=0.10)
