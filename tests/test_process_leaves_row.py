"""Issue 11 on a small simulated scene (clean preset): detection, smoothed vs raw area, linking, plants.

Figures asserted here are what the stage reaches today on this scene (see docs/processing.md,
bench/leaf_area.py for the full row); they are checked against the simulator's truth."""

import numpy as np
import pytest

from calibration.models import ColourModel
from processing.fuse import row_results
from processing.params import Params
from processing.runner import process_image
from rigd.sim.params import TrolleyParams
from rigd.sim.presets import make_scene
from rigd.sim.render import render_trigger


@pytest.fixture(scope="module")
def row():
    tp = TrolleyParams()
    scene = make_scene(1, "clean", tp, n_plants=2)
    rig = 1
    name, cp = tp.rigs[rig].name, tp.rigs[rig].camera
    cm = ColourModel(cp.f)
    frames = {t: render_trigger(scene, t, depthcam=False, rigs=[rig]) for t in (4, 5, 6)}
    dets, truth_of, views = [], [], []
    for t in (4, 5):
        f0, f1 = frames[t].rigs[name], frames[t + 1].rigs[name]
        _, labels, rows, _ = process_image(f0.colour, f1.colour, f0.tof_distance, cm, cp.tof_model(),
                                           tp.baseline_cm, Params())
        tr = frames[t].truth.rigs[name]
        for r in rows:
            lm = labels == r["leaf"]
            ids, cnt = np.unique(tr.colour_leaf_id[lm], return_counts=True)
            best = max(((c / (lm | (tr.colour_leaf_id == i)).sum(), int(i)) for i, c in zip(ids, cnt) if i),
                       default=(0, 0))
            dets.append(dict(r, rig=name, trigger=t))
            truth_of.append(best[1] if best[0] >= 0.5 else 0)
        views.append({i for i, s in tr.leaves.items() if s.complete})
    return scene, tp, cm, dets, truth_of, views


def test_detects_most_complete_leaves_and_smoothing_beats_raw(row):
    scene, _, _, dets, truth_of, views = row
    true = {lf.id: lf.area_cm2 for lf in scene.leaves}
    complete = views[0] | views[1]
    found = {i for d, i in zip(dets, truth_of) if i in complete}
    assert len(complete) >= 3
    assert len(found) / len(complete) >= 0.6
    pairs = [(d["area_cm2"], d["area_raw_cm2"], true[i]) for d, i in zip(dets, truth_of) if i in complete]
    m, raw, t = (np.array(x) for x in zip(*pairs))
    rel = np.abs(m / t - 1)
    assert np.median(rel) < 0.25
    assert np.sqrt(np.mean((m - t) ** 2)) < 0.6 * np.sqrt(np.mean((raw - t) ** 2))


def test_views_of_one_leaf_are_one_physical_leaf_on_its_plant(row):
    scene, tp, cm, dets, truth_of, views = row
    pos = np.array([scene.shift_cm(t) for t in range(8)])
    plants = [dict(plant_id=scene.plants[0].id, first_trigger=0)]
    placed, phys, plant_rows = row_results(dets, pos, plants, cm.xm * Params().label_z_cm / cm.f)
    by_truth = {}
    for d, i in zip(placed, truth_of):
        if i:
            by_truth.setdefault(i, set()).add(d["physical"])
    seen_twice = [i for i in by_truth if sum(1 for j in truth_of if j == i) == 2]
    assert seen_twice and all(len(by_truth[i]) == 1 for i in seen_twice)
    # Its position along the row is the truth leaf's (world X), within a few cm, when a view is
    # whole and the leaf complete in a view (a leaf cut by the frame, or partly hidden behind
    # another, has the centroid of its visible part: leaf 76 here, 20 % hidden, 4.3 cm off).
    cx = {lf.id: lf.centroid[0] for lf in scene.leaves}
    whole = [i for i in seen_twice if phys[next(iter(by_truth[i]))]["whole"] and i in views[0] | views[1]]
    assert len(whole) >= 3
    for i in whole:
        (k,) = by_truth[i]
        assert phys[k]["x_cm"] == pytest.approx(cx[i], abs=3.0)
    assert plant_rows[0]["plant_id"] == scene.plants[0].id and plant_rows[0]["n_leaves"] == len(phys)
