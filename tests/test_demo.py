"""The embedded default: `rigd demo` scans a simulated row through the real daemon and drivers."""

import json
from pathlib import Path

import numpy as np
import pytest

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
    # The demo ends with the processed row: rig1's leaves per plant, each beside the truth.
    pr = out["processed"]
    assert pr["rig"] == "rig1" and pr["images"] == 3 and pr["physical_leaves"] >= 1
    decoded = {p["plant_id"] for p in out["plants"]}
    assert {p["plant_id"] for p in pr["plants"]} <= decoded | {""}
    assert sum(p["n_leaves"] for p in pr["plants"]) == pr["physical_leaves"]
    assert pr["n_matched"] >= 1 and all(p["right_plant"] <= p["truth_leaves"] for p in pr["plants"])


def test_calibration_in_force_is_copied_into_the_session_and_a_bad_one_refused(tmp_path):
    from rigd.daemon.client import Client, ClientError
    from rigd.demo.bank import FrameBank
    from rigd.demo.trolley import FakeTrolley

    bank = FrameBank(4, 2, depthcam=False, n_plants=1)
    trolley = FakeTrolley(bank, tmp_path, depthcam=False).start()
    try:
        d = trolley.daemon(qr=False)
        d.start()
        c = Client(trolley.cfg.control.socket, timeout_s=30)
        c.call("scan.start", row="CAL", max_triggers=2)
        assert d.sm.wait_for({d.sm.state.__class__.IDLE}, 30)
        session = d.status()["last_scan"]["session"]
        with open_session(session) as r:
            cal = r.calibration
        truth = bank.trolley.rigs[2].camera
        assert cal["rigs"]["rig2"]["f"] == truth.f and cal["rigs"]["rig2"]["x0_cm"] == truth.x0
        # A corrupt calibration file refuses the scan with a message naming it; nothing is scanned.
        bad = tmp_path / "bad.json"
        bad.write_text("{not json")
        d.cfg.calibration = bad
        try:
            c.call("scan.start", row="CAL2")
            raise AssertionError("scan start with a corrupt calibration must be refused")
        except ClientError as exc:
            assert "bad.json" in str(exc) and "not valid JSON" in str(exc)
        d.stop()
    finally:
        trolley.stop()


@pytest.mark.slow  # two short demo runs (~10 s each): the default and --keep, as an operator runs them
def test_demo_says_where_it_wrote_and_removes_its_temporary_directory(cli, tmp_path):
    env = {"TMPDIR": str(tmp_path)}
    r = cli("demo", "--triggers", "2", "--no-depthcam", "--no-process", "--json", env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    session = Path(json.loads(r.stdout)["session"])
    assert session.parent.parent.parent == tmp_path.resolve() and session.parent.parent.name.startswith("rigd-demo-")
    assert f"to {session.parent.parent} and removed it" in r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing left behind
    r = cli("demo", "--triggers", "2", "--no-depthcam", "--no-process", "--json", "--keep", env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    session = Path(json.loads(r.stdout)["session"])
    assert session.is_file() and f"are in {session.parent.parent}" in r.stderr


def test_summary_names_a_plant_that_owns_no_trigger(tmp_path):
    """A label read only beside a newer one owns no trigger (first = last = -1): say so, no '-1– -1'."""
    from rigd.demo.run import DemoSummary

    plants = [{"plant_id": "P-0001", "first_trigger": 0, "last_trigger": 7, "decode_count": 5},
              {"plant_id": "P-0002", "first_trigger": -1, "last_trigger": -1, "decode_count": 1}]
    s = DemoSummary(session=tmp_path / "s.h5", triggers=8, rigs={}, depthcam=None, plants=plants,
                    plants_truth=["P-0001", "P-0002"], events={}, positions_mm=[], scan_s=1.0, render_s=0.1)
    lines = s.text().splitlines()
    first = next(ln for ln in lines if "P-0001" in ln)
    second = next(ln for ln in lines if "P-0002" in ln)
    assert "triggers   0–  7" in first
    assert "no trigger of its own" in second and "-1" not in second
