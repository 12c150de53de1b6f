"""`rigd calibrate capture`: the guided workflow over the simulated source, scripted and via stdin."""

import io

import numpy as np
import pytest

from calibration.board import BoardGeometry
from calibration.captures import CaptureWriter, load_captures
from calibration.detect import load_classifier
from calibration.errors import CalibrationError
from calibration.workflow import run_capture
from rigd.sim.board import SimBoardSource
from test_calib_errors import run_cli


def test_capture_sim_yes_writes_a_solvable_capture(tmp_path):
    out = tmp_path / "C"
    p = run_cli("calibrate", "capture", "--sim", "--seed", "3", "--yes", "--rig", "rig2", "--z", "50:90:20",
                "--out", str(out))
    assert p.returncode == 0, p.stderr
    cs = load_captures(out)
    assert cs.manifest.source == "sim" and [q.z_cm for q in cs.positions("rig2")] == [50, 70, 90]
    p = run_cli("calibrate", "solve", str(out), "-o", str(tmp_path / "c.json"), "--json")
    assert p.returncode == 0, p.stderr
    assert '"rig2"' in p.stdout


def test_capture_prompts_read_stdin_and_redo(tmp_path, monkeypatch):
    # answers: place, moved, keep? -> 'r' (redo), place, moved, keep -> '', then the next position
    answers = "\n\nr\n\n\n\n\n\n\n"
    monkeypatch.setattr("sys.stdin", io.StringIO(answers))
    out = tmp_path / "C"
    p = run_cli("calibrate", "capture", "--sim", "--rig", "rig0", "--z", "60,80", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert p.stderr.count("place the board") == 3  # 60 twice (redo), 80 once
    assert p.stderr.count("keep this position") == 3
    assert [q.z_cm for q in load_captures(out).positions("rig0")] == [60, 80]


def test_capture_stdin_ends_early_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO("\n"))
    p = run_cli("calibrate", "capture", "--sim", "--rig", "rig0", "--z", "60", "--out", str(tmp_path / "C"))
    assert p.returncode == 2 and "input ended" in p.stderr


class _BlindSource:
    """The board is not in front of the rig: a plain grey wall."""

    def capture(self, rig, z_cm, shot):
        return (np.full((480, 1280, 3), 150, np.uint8), np.full((50, 64), z_cm / 100, np.float32),
                np.full((50, 64), 500, np.float32))


def test_live_check_asks_for_redo_and_gives_up_naming_the_position(tmp_path):
    said = []
    w = CaptureWriter(tmp_path / "C", BoardGeometry(), 5.0, "live", [60.0])
    with pytest.raises(CalibrationError, match="rig0 Z=60 cm: no usable capture after 2 tries"):
        run_capture(_BlindSource(), ["rig0"], [60.0], w, load_classifier(), ask=lambda q: "", say=said.append,
                    auto=True, max_tries=2)
    assert sum("no squares found" in m and "redo" in m for m in said) == 2


def test_sim_source_keeps_the_board_still_between_shots():
    src = SimBoardSource(seed=1)
    c0, _, _ = src.capture("rig1", 70.0, 0)
    c1, _, _ = src.capture("rig1", 70.0, 1)
    from calibration.detect import detect_colour

    clf = load_classifier()
    b0 = sorted((b.y, b.x) for b in detect_colour(c0, clf) if b.layer == "front")
    b1 = sorted((b.y, b.x) for b in detect_colour(c1, clf) if b.layer == "front")
    d = 5.0 * 1100.0 / 70.0
    # every shot-1 tile sits d to the left of a shot-0 tile
    assert b1 and all(min(abs(x0 - x1 - d) + abs(y0 - y1) for y0, x0 in b0) < 0.3 for y1, x1 in b1)


def test_live_source_over_the_driver_fakes(tmp_path):
    """LiveBoardSource drives the real drivers; the fakes serve the simulated board on their wire protocols."""
    from calibration.workflow import LiveBoardSource
    from drivers.colour import ColourCamera
    from drivers.colour.fake import FakeCaptureFactory
    from drivers.o3d201 import O3D201Camera
    from drivers.o3d201.fake import FakeO3D201

    sim = SimBoardSource(seed=4)
    scene = {}
    fake_tof = FakeO3D201(source=lambda i: (scene["shot"][1], scene["shot"][2])).start()
    colour = ColourCamera(0, capture_factory=FakeCaptureFactory(source=lambda i: scene["shot"][0]), name="c")
    tof = O3D201Camera("127.0.0.1", xmlrpc_port=fake_tof.xmlrpc_port, data_port=fake_tof.data_port, name="t")
    try:
        colour.open()
        tof.open()
        tof.configure(trigger_mode="software")
        colour.arm()
        tof.arm()
        live = LiveBoardSource({"rig0": (colour, tof)})

        class BoardInFrontOfFakes:
            def capture(self, rig, z_cm, shot):
                scene["shot"] = sim.capture(rig, z_cm, shot)  # what the cameras would see now
                got = live.capture(rig, z_cm, shot)
                assert np.array_equal(got[1][:48], scene["shot"][1][:48])  # ToF distances intact on the wire
                return got

        w = CaptureWriter(tmp_path / "L", BoardGeometry(), 5.0, "live", [50.0, 75.0, 100.0])
        run_capture(BoardInFrontOfFakes(), ["rig0"], [50.0, 75.0, 100.0], w, load_classifier(),
                    ask=lambda q: "", say=lambda m: None, auto=True)
    finally:
        tof.close()
        colour.close()
        fake_tof.stop()
    p = run_cli("calibrate", "solve", str(tmp_path / "L"), "-o", str(tmp_path / "c.json"), "--json")
    assert p.returncode == 0, p.stderr
    import json

    r = json.loads(p.stdout)["rigs"]["rig0"]
    assert abs(r["f"] / 1100.0 - 1) < 0.005 and abs(r["x0_cm"] - 2.0) < 0.5
