"""`rigd devices probe depthcam` and `rigd fake depthcam` in a subprocess."""

import json

import numpy as np

from drivers.depthcam.fake import planes_truth_mm


def test_probe_fake_json(cli):
    r = cli("devices", "probe", "depthcam", "--fake", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    truth = planes_truth_mm()
    ok = truth[~np.isnan(truth)]
    f = doc["frame"]
    assert doc["identity"]["kind"] == "depthcam" and doc["identity"]["fake"] is True
    assert doc["identity"]["vid"] == "04b4" and doc["identity"]["serial"] == "FM810-SIM-0001"
    assert f["rgb_shape"] == [960, 1280, 3] and f["depth_shape"] == [235, 237]
    assert f["valid_pixels"] == ok.size and f["trigger_tag"] == 0
    assert abs(f["min_mm"] - ok.min()) < 0.4 and abs(f["max_mm"] - ok.max()) < 0.4
    assert abs(f["median_mm"] - float(np.median(ok))) < 0.4


def test_probe_fake_text_and_fixture(cli):
    r = cli("devices", "probe", "depthcam", "--fake", "--fixture", "fixtures/depthcam/planes.npz")
    assert r.returncode == 0, r.stderr
    assert "FM810-HD" in r.stdout and "valid pixels" in r.stdout and "650.0" in r.stdout


def test_probe_errors_are_one_line(cli):
    r = cli("devices", "probe", "depthcam", "--vid", "zz")
    assert r.returncode == 2 and "--vid 'zz'" in r.stderr and "Traceback" not in r.stderr
    r = cli("devices", "probe", "depthcam", "--fake", "--pid", "0x1234")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "no USB device 04b4:1234" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = cli("devices", "probe", "depthcam", "--fake", "--fixture", "nope.npz")
    assert r.returncode == 2 and "nope.npz" in r.stderr


def test_fake_loop_prints_frames(cli):
    r = cli("fake", "depthcam", "--frames", "2", "--interval", "0")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert lines[0]["identity"]["model"] == "FM810-HD (simulated)"
    assert [x["frame_id"] for x in lines[1:]] == [0, 1] and [x["trigger_tag"] for x in lines[1:]] == [0, 1]
    assert "in-process" in r.stderr
