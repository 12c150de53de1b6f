"""`rigd qr decode` as a user runs it: subprocess, real files, JSON lines on stdout."""

import json

import cv2
import numpy as np

from rigd.qr import order_corners
from rigd.qr.synth import LabelScene, render


def _png(path, scene):
    frame, corners = render(scene)
    cv2.imwrite(str(path), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    return order_corners(corners)


def test_json_output_gives_text_and_corners_near_the_truth(tmp_path, cli):
    a = _png(tmp_path / "a.png", LabelScene(text="R12-P0001", distance_cm=70, yaw_deg=20, roll_deg=-6, seed=1))
    b = _png(tmp_path / "b.png", LabelScene(text="R12-P0002", distance_cm=110, pitch_deg=10, seed=2))
    res = cli("qr", "decode", "--json", str(tmp_path / "a.png"), str(tmp_path / "b.png"))
    assert res.returncode == 0, res.stderr
    lines = [json.loads(line) for line in res.stdout.splitlines()]
    assert [d["image"] for d in lines] == [str(tmp_path / "a.png"), str(tmp_path / "b.png")]
    for d, text, truth in zip(lines, ["R12-P0001", "R12-P0002"], [a, b]):
        assert [c["text"] for c in d["codes"]] == [text]
        assert np.abs(np.array(d["codes"][0]["corners"]) - truth).max() < 3.0
        assert d["ms"] > 0


def test_unreadable_file_is_named_on_stderr_others_still_decode_exit_2(tmp_path, cli):
    _png(tmp_path / "ok.png", LabelScene(text="R12-P0003", distance_cm=60, y_cm=3, seed=3))
    (tmp_path / "broken.png").write_bytes(b"not a png")
    res = cli("qr", "decode", "--json", str(tmp_path / "broken.png"), str(tmp_path / "missing.png"),
              str(tmp_path / "ok.png"))
    assert res.returncode == 2  # an unreadable image is bad input
    lines = [json.loads(line) for line in res.stdout.splitlines()]
    assert len(lines) == 1 and lines[0]["codes"][0]["text"] == "R12-P0003"
    err = res.stderr.splitlines()
    assert any("broken.png" in e and "not an image" in e for e in err)
    assert any("missing.png" in e and "no such file" in e for e in err)
    assert "Traceback" not in res.stderr


def test_human_output_and_bad_roi(tmp_path, cli):
    _png(tmp_path / "x.png", LabelScene(text="R12-P0004", distance_cm=60, y_cm=3, seed=4))
    res = cli("qr", "decode", str(tmp_path / "x.png"))
    assert res.returncode == 0 and "1 code(s)" in res.stdout and "'R12-P0004'" in res.stdout
    res = cli("qr", "decode", "--roi", "1,2,3", str(tmp_path / "x.png"))
    assert res.returncode == 2 and "--roi" in res.stderr and "Traceback" not in res.stderr
