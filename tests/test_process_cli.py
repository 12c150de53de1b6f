"""`rigd process` end to end on a small demo session: results file, overlays, bad input."""

import json
import shutil

import h5py
import numpy as np
import pytest

from rigd.demo.run import run_demo
from processing.results import FORMAT_VERSION, read_results
from rigd.session import open_session


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("procdemo")
    s = run_demo(out, triggers=3, quiet=True, preview=False, depthcam=False)
    return out, s.session if hasattr(s, "session") else next((out / "sessions").glob("*.h5"))


def _one_line_error(r):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    return r.stderr


def test_process_writes_results_and_overlays(cli, demo, tmp_path):
    _, session = demo
    res, ov = tmp_path / "res.h5", tmp_path / "ov"
    r = cli("process", str(session), "-o", str(res), "--rig", "rig1", "--triggers", "1:3",
            "--overlay", str(ov), "--json", timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    got = read_results(res)
    assert got["attrs"]["format_version"] == FORMAT_VERSION == 6
    im = got["images"]
    assert [int(x) for x in im["trigger"]] == [1, 2] and (im["status"] == b"ok").all()
    # Baselines are the measured travel: trigger 2 is the last, matched backwards with 1.
    with open_session(session) as rd:
        pos = rd.triggers["position_mm"].astype(float)
    assert im["baseline_cm"][0] == pytest.approx((pos[2] - pos[1]) / 10, abs=1e-4)
    assert im["baseline_cm"][1] == pytest.approx((pos[1] - pos[2]) / 10, abs=1e-4)
    lv = got["leaves"]
    assert len(lv) == s["leaves"] == s["rigs"]["rig1"]["leaves"] > 0
    assert (lv["rig"] == b"rig1").all() and (lv["area_cm2"] > 0).all()
    # Each leaf's long-axis ends (which plant it grows from, v6): the higher end is above the lower.
    ok = np.isfinite(lv["cz_cm"])
    assert ok.any() and np.isfinite(lv["top_x_cm"][ok]).all() and (lv["top_y_cm"][ok] <= lv["bottom_y_cm"][ok]).all()
    # Every leaf of the simulated row lies at Z = 55-120 cm.
    assert np.median(lv["mean_z_cm"]) == pytest.approx(87, abs=33)
    assert s["total_area_cm2"] == pytest.approx(float(lv["area_cm2"].sum()), abs=0.01)
    pngs = sorted(p.name for p in ov.glob("*.png"))
    assert pngs == ["rig1_t0001.png", "rig1_t0002.png"]
    assert (ov / pngs[0]).stat().st_size > 10_000


def test_bad_inputs_exit_2(cli, demo, tmp_path):
    out, session = demo
    res = str(tmp_path / "r.h5")
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    assert "session" in _one_line_error(cli("process", str(junk), "-o", res))
    assert "no such file" in _one_line_error(cli("process", str(tmp_path / "nope.h5"), "-o", res))
    err = _one_line_error(cli("process", str(session), "-o", res, "--triggers", "2:9"))
    assert "out of range" in err and "0..2" in err
    assert "rig7" in _one_line_error(cli("process", str(session), "-o", res, "--rig", "rig7"))
    # A session without calibration: say how to give one; --calibration FILE then works.
    nocal = tmp_path / "nocal.h5"
    shutil.copy(session, nocal)
    with h5py.File(nocal, "r+") as f:
        f["calibration"].attrs["present"] = 0
    err = _one_line_error(cli("process", str(nocal), "-o", res, "--rig", "rig0", "--triggers", "0"))
    assert "--calibration" in err and "calibration" in err
    r = cli("process", str(nocal), "-o", res, "--rig", "rig0", "--triggers", "0",
            "--calibration", str(out / "calibration.json"), timeout=120)
    assert r.returncode == 0, r.stderr
    assert "rig0" in r.stdout and "leaves" in r.stdout
    assert not (tmp_path / "r.h5.tmp").exists()


@pytest.mark.slow  # ~20 s: five depth runs of a 1280 x 480 pair (tuning), then one processing run
def test_tune_on_truth_labels_then_process_with_the_params(cli, demo, tmp_path):
    import cv2

    from rigd.sim.params import TrolleyParams
    from rigd.sim.render import render_trigger
    from rigd.sim.scene import Scene

    _, session = demo
    # The demo's row is seed 1; the simulator's truth leaf ids are the label mask.
    truth = render_trigger(Scene.generate(1, TrolleyParams()), 1, depthcam=False, rigs=[1]).truth.rigs["rig1"]
    labels = tmp_path / "labels"
    labels.mkdir()
    assert cv2.imwrite(str(labels / "rig1_t0001.png"), truth.colour_leaf_id.astype(np.uint16))
    tuned = tmp_path / "tuned.json"
    r = cli("process", "tune", str(session), "--labels", str(labels), "-o", str(tuned), "--only", "alpha_v",
            "--iterations", "1", timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["images"] == 1 and s["score_tuned"] >= s["score_start"] > 0
    doc = json.loads(tuned.read_text())
    assert doc["alpha_v"] in (1.0, 2.0, 4.0, 8.0) and doc["T_d"] == 20.0
    res = tmp_path / "res.h5"
    r = cli("process", str(session), "-o", str(res), "--rig", "rig1", "--triggers", "1", "--params", str(tuned),
            timeout=120)
    assert r.returncode == 0, r.stderr
    stored = json.loads(read_results(res)["attrs"]["params"])
    assert stored["alpha_v"] == doc["alpha_v"] and stored["T_k"] == 6
    # Bad labelled sets: one line, exit 2.
    (labels / "rig9_t0001.png").write_bytes((labels / "rig1_t0001.png").read_bytes())
    assert "rig9" in _one_line_error(cli("process", "tune", str(session), "--labels", str(labels), "-o",
                                         str(tuned)))
    assert "cannot tune" in _one_line_error(cli("process", "tune", str(session), "--labels", str(labels),
                                                "-o", str(tuned), "--only", "gamma"))


def test_csv_plots_and_truth(cli, demo, tmp_path):
    out, session = demo
    res, csvd, plots = tmp_path / "res.h5", tmp_path / "csv", tmp_path / "plots"
    r = cli("process", str(session), "-o", str(res), "--rig", "rig1", "--csv", str(csvd), "--plots", str(plots),
            "--truth", str(out / "truth.json"), "--json", timeout=180)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    got = read_results(res)
    phys, plants = got["physical_leaves"], got["plants"]
    assert len(phys) == s["physical_leaves"] >= 1
    # Every detection belongs to one physical leaf; each physical leaf's views are its detections.
    assert sorted(set(got["leaves"]["physical"].tolist())) == sorted(phys["leaf_id"].tolist())
    for p in phys:
        assert p["n_views"] == int((got["leaves"]["physical"] == p["leaf_id"]).sum())
    with open_session(session) as rd:
        decoded = {p["plant_id"] for p in rd.plant_list()}
    assert {x.decode() for x in plants["plant_id"]} <= decoded | {""}
    assert int(plants["n_leaves"].sum()) == len(phys)
    assert float(plants["total_area_cm2"].sum()) == pytest.approx(float(phys["area_cm2"].sum()), rel=1e-4)
    lines = (csvd / "leaves.csv").read_text().splitlines()
    assert lines[0].startswith("leaf_id,plant_id") and len(lines) == len(phys) + 1
    assert len((csvd / "plants.csv").read_text().splitlines()) == len(plants) + 1
    assert (plots / "plants.png").stat().st_size > 5_000 and (plots / "truth_scatter.png").stat().st_size > 5_000
    # Matched against the simulator's leaves by position: most whole physical leaves find theirs.
    assert s["truth"]["n"] >= 0.5 * int(phys["whole"].sum()) >= 1


def test_bad_truth_labels_and_calibration(cli, demo, tmp_path):
    out, session = demo
    res = str(tmp_path / "r.h5")
    truth = json.loads((out / "truth.json").read_text())
    for p in truth["plants"]:
        p["id"] = "OTHER-" + p["id"]
    other = tmp_path / "other_truth.json"
    other.write_text(json.dumps(truth))
    err = _one_line_error(cli("process", str(session), "-o", res, "--rig", "rig1", "--triggers", "0:2",
                              "--truth", str(other), timeout=120))
    assert "another scene" in err
    (tmp_path / "bad.json").write_text("{")
    assert "not JSON" in _one_line_error(cli("process", str(session), "-o", res, "--truth",
                                             str(tmp_path / "bad.json")))
    # A calibration of other rigs than the session's: named, exit 2.
    cal = json.loads((out / "calibration.json").read_text())
    cal["rigs"] = {"x" + k: dict(v, name="x" + k) for k, v in cal["rigs"].items()}
    calf = tmp_path / "cal.json"
    calf.write_text(json.dumps(cal))
    err = _one_line_error(cli("process", str(session), "-o", res, "--calibration", str(calf), "--triggers", "0:2"))
    assert "rig0" in err and "calibration" in err
    # No readable labels: the session's unknown-N plant is kept and marked, never a guessed id.
    unk = tmp_path / "unknown.h5"
    shutil.copy(session, unk)
    with h5py.File(unk, "r+") as f:
        rows = f["plants"][()]
        used = np.flatnonzero(rows["plant_id"] != b"")
        rows["plant_id"][used] = b""
        rows["plant_id"][used[0]] = b"unknown-1"
        rows["first_trigger"][used[0]] = 0
        f["plants"][...] = rows
    r = cli("process", str(unk), "-o", str(tmp_path / "u.h5"), "--rig", "rig1", "--triggers", "0:2", "--json",
            timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert [p["plant_id"] for p in s["plants"]] == ["unknown-1"] and s["plants"][0]["known"] is False
    assert "unknown" in cli("process", str(unk), "-o", str(tmp_path / "u2.h5"), "--rig", "rig1", "--triggers", "0:2",
                            timeout=120).stdout
