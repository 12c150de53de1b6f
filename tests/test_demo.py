"""The embedded default: `rigd demo` scans a simulated row through the real daemon and drivers."""

import json

import numpy as np

from rigd.demo.run import run_demo
from rigd.session import open_session


def test_demo_scan_matches_the_simulator_truth(tmp_path):
    s = run_demo(tmp_path, triggers=6, seed=3, quiet=True, preview=False)
    assert s.problems == []
    assert s.triggers == 6
    for name, counts in s.rigs.items():
        assert counts["ok"] == 6, (name, counts)
    assert s.depthcam is not None and s.depthcam["ok"] == 6
    assert s.plants_truth, "the simulated row should put at least one label in view"
    assert sorted(s.plant_ids) == sorted(s.plants_truth)
    # Distance mode: one trigger every 50 mm of encoder travel, exactly.
    assert np.allclose(np.diff(s.positions_mm), 50.0)
    with open_session(s.session) as r:
        assert r.n_triggers == 6
        # Each rig's frame k was served by the fakes for trigger k (tag stamped into the pixels).
        from drivers.tagging import decode_tof, decode_u8

        for i, name in enumerate(r.rigs):
            for k in range(6):
                assert decode_u8(r.rig(name).colour(k)) == (k, i)
                assert decode_tof(r.rig(name).tof_amplitude(k)) == (k, i)


def test_demo_cli_json(cli, tmp_path):
    r = cli("demo", "--triggers", "3", "--no-depthcam", "--seed", "2", "--out", str(tmp_path), "--json",
            timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["triggers"] == 3 and out["depthcam"] is None
    assert all(c["ok"] == 3 for c in out["rigs"].values())
    assert (tmp_path / "preview.png").stat().st_size > 10_000
    assert "Traceback" not in r.stderr
