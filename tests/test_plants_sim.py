"""End to end on the scene simulator: rig0 frames -> rigd.qr -> PlantTracker -> one row per plant, in order."""

import pytest

from rigd.plants import PlantTracker
from rigd.daemon.labels import Reading
from rigd.qr import pot_band
from tests.qr_unloaded import decode_report

sim_render = pytest.importorskip("rigd.sim.render")
sim_scene = pytest.importorskip("rigd.sim.scene")


def test_simulated_scan_gives_each_plant_its_triggers():
    scene = sim_scene.Scene.generate(11, n_plants=2)
    tracker = PlantTracker()
    visible: dict[str, list[int]] = {}
    events = []
    n_triggers = 22
    for t in range(n_triggers):
        r = sim_render.render_trigger(scene, t, depthcam=False, rigs=[0])
        frame = r.rigs["rig0"].colour
        rep = decode_report(frame, roi=pot_band(frame.shape), budget_ms=150)
        for lab in r.truth.rigs["rig0"].labels:
            if lab.in_frame and lab.fraction > 0.95:
                visible.setdefault(lab.plant_id, []).append(t)
        events += tracker.observe(Reading.of(rep).for_trigger(t, "rig0"))
    ids = [p.id for p in sorted(scene.plants, key=lambda p: p.x_cm)]
    assert set(visible) == set(ids), "the scan must pass both labels fully"
    rows = tracker.rows()
    assert [r.plant_id for r in rows] == ids
    # Every fully visible label was read on every trigger it was in view...
    for r in rows:
        assert r.decode_count >= len(visible[r.plant_id]), (r, visible[r.plant_id])
    # ...the rows tile the scan, and the second plant starts no later than its label is fully in view.
    assert rows[0].first_trigger == 0 and rows[-1].last_trigger == n_triggers - 1
    assert rows[1].first_trigger == rows[0].last_trigger + 1
    assert rows[1].first_trigger <= visible[ids[1]][0]
    assert not [e for e in events if e[0] != "info"]
