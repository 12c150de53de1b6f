"""End to end through the real CLI: rigd sim board -> rigd calibrate solve -> load_calibration -> report."""

import json
import struct

import numpy as np
import pytest

from calibration.calib import load_calibration
from rigd.sim.params import CameraParams

TRUTH = dict(f=1200.0, tof_f=85.0, x0=4.0, y0=-2.5)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    from conftest import run_cli

    d = tmp_path_factory.mktemp("calcli")
    board, cal = d / "B", d / "c.json"
    p = run_cli("sim", "board", "--out", str(board), "--seed", "5", "--f", "1200", "--tof-f", "85",
                "--x0", "4.0", "--y0", "-2.5", "--rig", "rig0")
    assert p.returncode == 0, p.stderr
    p = run_cli("calibrate", "solve", str(board), "-o", str(cal), "--json")
    assert p.returncode == 0, p.stderr
    return board, cal, p


def test_solve_recovers_cli_parameters(solved):
    _, cal, p = solved
    out = json.loads(p.stdout)  # stdout is exactly the JSON document
    assert set(out) == {"rigs"} and set(out["rigs"]) == {"rig0"}
    r = out["rigs"]["rig0"]
    assert set(r) == {"f", "f_tof", "x0_cm", "y0_cm", "tof_gain", "tof_offset_cm", "rms_px"}
    assert abs(r["f"] / TRUTH["f"] - 1) < 0.005
    assert abs(r["f_tof"] / TRUTH["tof_f"] - 1) < 0.01
    assert abs(r["x0_cm"] - TRUTH["x0"]) < 0.3 and abs(r["y0_cm"] - TRUTH["y0"]) < 0.3
    truth_cam = CameraParams(**TRUTH)
    assert abs(r["tof_gain"] / truth_cam.tof_gain - 1) < 0.01


def test_calibration_file_gives_models_that_project_like_truth(solved):
    board, cal_path, _ = solved
    cal = load_calibration(cal_path)
    assert cal.format_version == 1 and cal.provenance.captures and cal.provenance.software.startswith("rigd")
    truth = json.loads((board / "truth.json").read_text())
    cam = CameraParams(**truth["rigs"]["rig0"]["camera"])
    rig = cal.rig("rig0")
    cm, tm = rig.colour_model(), rig.tof_model()
    rng = np.random.default_rng(0)
    X, Y, Z = rng.uniform(-30, 30, 100), rng.uniform(-20, 20, 100), rng.uniform(55, 120, 100)
    for shift in (0.0, 5.0):
        x, y = cm.project(X, Y, Z, shift)
        xt, yt = cam.colour_model().project(X, Y, Z, shift)
        assert np.max(np.hypot(x - xt, y - yt)) < 0.005 * 700  # f within 0.5 % over |x - xm| < 700 px
        xp, yp = tm.project(X, Y, Z, shift)
        xpt, ypt = cam.tof_model().project(X, Y, Z, shift)
        assert np.max(np.hypot(xp - xpt, yp - ypt)) < 0.5  # ToF px
    zm = cam.tof_model().tof_from_z(Z)
    assert np.max(np.abs(tm.z_from_tof(zm) - Z)) < 1.0  # cm
    # the per-position residuals of the file match what truth.json says was rendered
    zs = [p["z_cm"] for p in truth["rigs"]["rig0"]["positions"]]
    assert [p.z_cm for p in rig.residuals] == zs


def test_report_png(solved, tmp_path):
    from conftest import run_cli

    board, cal, _ = solved
    png = tmp_path / "fit.png"
    p = run_cli("calibrate", "report", str(cal), "-o", str(png))
    assert p.returncode == 0, p.stderr
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    w, h = struct.unpack(">II", data[16:24])
    assert 1000 <= w <= 3000 and 250 <= h <= 2000 and len(data) > 20_000


def test_truth_has_square_centres_per_image(solved):
    board, _, _ = solved
    truth = json.loads((board / "truth.json").read_text())
    pos = truth["rigs"]["rig0"]["positions"][0]
    cam = CameraParams(**truth["rigs"]["rig0"]["camera"])
    s = truth["baseline_cm"]
    c0, c1 = (np.array(pos["shots"][i]["colour_front"]) for i in (0, 1))
    # eq. 5 holds for the truth centres
    assert np.allclose(c0[:, 0] - c1[:, 0], s * cam.f / pos["z_cm"], atol=1e-3)
