"""Issue 11: a tilted leaf's area from stereo-flattened depth, fixed by the ToF frame of the same
trigger (processing.measure.tof_tilt), against the simulator's truth; and the ToF left alone where
it disagrees with the stereo (a second ToF on its channel)."""

import numpy as np
import pytest

from calibration.models import ColourModel
from processing.measure.area import mesh_area
from processing.measure.leaves import labelled_leaves, measure_leaves
from processing.measure.tof_tilt import tof_samples
from processing.params import Params
from rigd.sim.params import TrolleyParams
from rigd.sim.presets import make_scene
from rigd.sim.render import render_trigger

# Stereo's plane on the simulator's leaves has 0.80-0.92 of the true slope (truth masks, greenhouse
# seeds 1-3 and clean seed 1): the depth below is the truth flattened as much about its mean.
FLATTEN = 0.8


@pytest.fixture(scope="module")
def tilted_view():
    """Clean seed 1, one plant, rig 2 at trigger 5: the largest complete leaf (tilted: |n_z| ~ 0.25),
    its truth depth flattened, the frame's ToF distances, the label map and the true area."""
    tp = TrolleyParams()
    scene = make_scene(1, "clean", tp, n_plants=1)
    fr = render_trigger(scene, 5, depthcam=False, rigs=[2])
    tr, im = fr.truth.rigs["rig2"], fr.rigs["rig2"]
    cp = tp.rigs[2].camera
    cm, tm = ColourModel(cp.f), cp.tof_model()
    p = Params()
    labels, leaves = labelled_leaves(tr.colour_leaf_id, p.min_px)
    leaf = max((lf for lf in leaves if tr.leaves[lf.label].complete), key=lambda lf: lf.pixels)
    z = tr.colour_depth.astype(np.float32)
    true = mesh_area(np.where(leaf.mask, z, np.nan).astype(np.float32), leaf.mask, cm, 0, 0)
    my, mx = np.nonzero(leaf.mask)
    flat = z.copy()
    flat[my, mx] = z[my, mx].mean() + FLATTEN * (z[my, mx] - z[my, mx].mean())
    return dict(flat=flat, labels=labels, leaves=leaves, leaf=leaf, true=true, dist=im.tof_distance, cm=cm, tm=tm, p=p)


def _rows(v, p, dist=None):
    """Every leaf of the frame measured (the ToF's agreement is the image's); the tilted leaf's row first."""
    tof = tof_samples(dist, v["cm"], v["tm"], p.z_near_cm) if dist is not None else None
    rows = measure_leaves(v["flat"], v["labels"], v["leaves"], v["cm"], p, tof=tof)
    return sorted(rows, key=lambda r: r["leaf"] != v["leaf"].label)


def _area(v, p, dist=None):
    return _rows(v, p, dist)[0]


def test_tof_restores_the_tilt_stereo_flattened(tilted_view):
    v = tilted_view
    assert v["true"] > 50 and v["leaf"].pixels > 5000  # a big leaf, well inside the ToF's view
    without = _area(v, v["p"])
    with_tof = _area(v, v["p"], v["dist"])
    # Flattened, the surface is a tenth or more too small; the ToF's tilt brings it within 4 %.
    assert without["area_cm2"] < 0.9 * v["true"]
    assert with_tof["tof_tilt"]
    assert abs(with_tof["area_cm2"] / v["true"] - 1) < 0.04
    # The pose follows the corrected surface: the leaf faces the camera less than flattened.
    assert with_tof["facing"] < without["facing"]
    # Switched off, the ToF is not used.
    off = _area(v, v["p"].model_copy(update={"tof_tilt": False}), v["dist"])
    assert off["area_cm2"] == pytest.approx(without["area_cm2"])


def test_tof_disagreeing_with_stereo_is_not_used(tilted_view):
    """A smooth wave of a few cm across the ToF frame (what a second ToF on the same modulation
    channel adds) tilts every leaf at random: the image's ToF - surface spread says so and no
    leaf takes the ToF's tilt."""
    v = tilted_view
    d = v["dist"].astype(float).copy()
    yy, xx = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    wave = 0.05 * np.sin(2 * np.pi * (0.07 * xx + 0.03 * yy))  # m
    d = np.where(d > 0, d + wave, d).astype(np.float32)
    rows = _rows(v, v["p"], d)
    assert len(rows) >= 5 and not any(r["tof_tilt"] for r in rows)
    assert rows[0]["area_cm2"] == pytest.approx(_area(v, v["p"])["area_cm2"])
    # ... which a looser agreement bar would have let through, tilting the leaf wrongly.
    loose = _area(v, v["p"].model_copy(update={"tof_agree_cm": 10.0}), d)
    assert loose["tof_tilt"]
