"""Bad board captures give one clear message naming the capture, exit code 2, no traceback.

These run the real entry point ``rigd.cli.main`` in-process (fast); test_calib_cli.py covers the
subprocess path.
"""

import json
import shutil
import subprocess

import numpy as np
import pytest

from rigd.cli import main


def run_cli(*args):
    """rigd.cli.main(args) -> CompletedProcess-like (returncode, stdout, stderr); user errors never raise."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    d = tmp_path_factory.mktemp("calerr") / "B"
    p = run_cli("sim", "board", "--out", str(d), "--seed", "2", "--z", "40:80:20", "--rig", "rig1")
    assert p.returncode == 0, p.stderr
    return d


@pytest.fixture
def board(small, tmp_path):
    d = tmp_path / "B"
    shutil.copytree(small, d)
    return d


def _solve_fails(board, tmp_path, *names):
    p = run_cli("calibrate", "solve", str(board), "-o", str(tmp_path / "c.json"))
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    assert p.stderr.startswith("rigd: error: ")
    for n in names:
        assert n in p.stderr, p.stderr
    assert not (tmp_path / "c.json").exists()
    return p.stderr


def test_small_capture_solves_and_prints_table(board, tmp_path):
    p = run_cli("calibrate", "solve", str(board), "-o", str(tmp_path / "c.json"))
    assert p.returncode == 0, p.stderr
    head, _rule, row = p.stdout.strip().splitlines()
    assert head.split()[:3] == ["rig", "f", "px"] and row.split()[0] == "rig1"
    assert abs(float(row.split()[1]) / 1100 - 1) < 0.005  # the default f of the simulator


def test_missing_position_named(board, tmp_path):
    man = json.loads((board / "captures.json").read_text())
    man["rigs"]["rig1"] = [q for q in man["rigs"]["rig1"] if q["z_cm"] != 60.0]
    (board / "captures.json").write_text(json.dumps(man))
    err = _solve_fails(board, tmp_path, str(board), "rig1", "60 cm")
    assert "missing board positions" in err


def test_missing_file_named(board, tmp_path):
    (board / "rig1" / "z080.0" / "shot1_tof_distance.npy").unlink()
    _solve_fails(board, tmp_path, "rig1/z080.0/shot1_tof_distance.npy", "Z=80")


def test_position_without_squares_named(board, tmp_path):
    import cv2

    blank = np.full((480, 1280, 3), 170, np.uint8)
    cv2.imwrite(str(board / "rig1" / "z060.0" / "shot0_colour.png"), blank)
    err = _solve_fails(board, tmp_path, str(board), "rig1 Z=60 cm", "shot 0")
    assert "no squares" in err


def test_wrong_resolution_named(board, tmp_path):
    import cv2

    path = board / "rig1" / "z040.0" / "shot1_colour.png"
    img = cv2.imread(str(path))
    cv2.imwrite(str(path), cv2.resize(img, (640, 480)))
    err = _solve_fails(board, tmp_path, str(path), "640x480")
    assert "wrong resolution" in err


def test_wrong_tof_resolution_named(board, tmp_path):
    path = board / "rig1" / "z040.0" / "shot0_tof_amplitude.npy"
    np.save(path, np.zeros((48, 64), np.float32))
    _solve_fails(board, tmp_path, str(path), "(48, 64)")


@pytest.mark.parametrize("text,what", [("{ not json", "corrupt manifest"),
                                        ('{"format": "rigd-board-captures", "format_version": 1}', "field"),
                                        ('{"format": "something else"}', "not a rigd-board-captures")])
def test_corrupt_manifest_named(board, tmp_path, text, what):
    (board / "captures.json").write_text(text)
    _solve_fails(board, tmp_path, str(board / "captures.json"), what)


def test_corrupt_png_named(board, tmp_path):
    path = board / "rig1" / "z080.0" / "shot0_colour.png"
    path.write_bytes(path.read_bytes()[:500])
    _solve_fails(board, tmp_path, str(path))


def test_inconsistent_z_named(board, tmp_path):
    man = json.loads((board / "captures.json").read_text())
    man["rigs"]["rig1"][1]["z_cm"] = 70.0  # the board really stood at 60 cm
    man["planned_z_cm"] = [40.0, 70.0, 80.0]
    (board / "captures.json").write_text(json.dumps(man))
    err = _solve_fails(board, tmp_path, "rig1 Z=70 cm")
    assert "inconsistent Z" in err or "no square" in err


def test_too_few_positions(board, tmp_path):
    man = json.loads((board / "captures.json").read_text())
    man["rigs"]["rig1"] = man["rigs"]["rig1"][:2]
    man["planned_z_cm"] = []
    (board / "captures.json").write_text(json.dumps(man))
    err = _solve_fails(board, tmp_path, "rig1", "need at least 3")


def test_not_a_capture_directory(tmp_path):
    p = run_cli("calibrate", "solve", str(tmp_path), "-o", str(tmp_path / "c.json"))
    assert p.returncode == 2 and "no captures.json" in p.stderr and "Traceback" not in p.stderr


def test_bad_calibration_file_for_report(tmp_path):
    bad = tmp_path / "c.json"
    bad.write_text('{"format": "rigd-calibration", "format_version": 99}')
    p = run_cli("calibrate", "report", str(bad), "-o", str(tmp_path / "f.png"))
    assert p.returncode == 2 and str(bad) in p.stderr and "format_version 99" in p.stderr
    p = run_cli("calibrate", "report", str(tmp_path / "nope.json"), "-o", str(tmp_path / "f.png"))
    assert p.returncode == 2 and "does not exist" in p.stderr


def test_bad_z_range_for_sim(tmp_path):
    p = run_cli("sim", "board", "--out", str(tmp_path / "x"), "--z", "120:40:5")
    assert p.returncode == 2 and "--z" in p.stderr and "Traceback" not in p.stderr


def test_custom_labels_dir_is_used_and_checked(board, tmp_path):
    import cv2

    from rigd.sim.board import write_label_pairs

    labels = tmp_path / "labels"
    write_label_pairs(labels, seed=9, png_compression=1)  # a technician's own two labelled board images
    p = run_cli("calibrate", "solve", str(board), "-o", str(tmp_path / "c.json"), "--labels", str(labels))
    assert p.returncode == 0, p.stderr
    assert json.loads((tmp_path / "c.json").read_text())["provenance"]["labels"] == str(labels)
    mask = next(labels.glob("*.mask.png"))
    cv2.imwrite(str(mask), np.full((480, 1280), 7, np.uint8))
    p = run_cli("calibrate", "solve", str(board), "-o", str(tmp_path / "c2.json"), "--labels", str(labels))
    assert p.returncode == 2 and str(mask) in p.stderr and "[7]" in p.stderr
    p = run_cli("calibrate", "solve", str(board), "-o", str(tmp_path / "c3.json"), "--labels", str(tmp_path / "no"))
    assert p.returncode == 2 and "does not exist" in p.stderr
