"""Issue 11 detection on a small simulated greenhouse scene, through the real per-image pipeline
(stereo depth, then the default ``watershed`` detection), scored against the simulator's truth.

Rule as in bench/leaf_area.py: a leaf complete (whole, unoccluded) in at least one of the views is
detected when a detection in such a view has IoU >= 0.5 with it. Two images (seed 2, rigs 1 and 2,
trigger 2; kept small for CI, each image's stereo takes seconds): the first version of the watershed
found 3 of the 7 complete leaves here, this one 4. A single view is the hard case (a leaf hidden or
cut in one view is usually whole in the next); the row figures over several seeds, where a leaf
counts as found in any of its complete views, are in docs/processing.md."""

import numpy as np
import pytest

from calibration.models import ColourModel
from processing.params import Params
from processing.runner import process_image
from rigd.sim.params import TrolleyParams
from rigd.sim.presets import make_scene
from rigd.sim.render import render_trigger


@pytest.fixture(scope="module")
def greenhouse_views():
    tp = TrolleyParams()
    scene = make_scene(2, "greenhouse", tp, n_plants=2)
    rigs = [1, 2]
    out = []
    for t in (2,):
        f0, f1 = (render_trigger(scene, k, depthcam=False, rigs=rigs) for k in (t, t + 1))
        for ri in rigs:
            name, cp = tp.rigs[ri].name, tp.rigs[ri].camera
            a, b = f0.rigs[name], f1.rigs[name]
            _, labels, rows, _ = process_image(a.colour, b.colour, a.tof_distance, ColourModel(cp.f), cp.tof_model(),
                                               tp.baseline_cm, Params())
            out.append((labels, [r["leaf"] for r in rows], f0.truth.rigs[name]))
    return out


def test_detects_the_complete_greenhouse_leaves(greenhouse_views):
    complete, found = set(), set()
    on_leaf = []
    for labels, leaf_ids, truth in greenhouse_views:
        tid = truth.colour_leaf_id
        for k in leaf_ids:
            lm = labels == k
            ids, cnt = np.unique(tid[lm], return_counts=True)
            on_leaf.append(ids[np.argmax(cnt)] != 0)
            for lid, c in zip(ids, cnt):
                if lid and truth.leaves[int(lid)].complete and c / (lm | (tid == lid)).sum() >= 0.5:
                    found.add(int(lid))
        complete |= {lid for lid, s in truth.leaves.items() if s.complete}
    assert len(complete) == 7
    assert len(found & complete) >= 4, (sorted(found), sorted(complete))
    # Most detections lie on a leaf, not on the green wall / next row behind (which passes the colour test).
    assert np.mean(on_leaf) >= 0.7, np.mean(on_leaf)
