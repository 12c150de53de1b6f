"""`rigd sim scene` end to end in a subprocess: viewable PNGs, lossless arrays, truth.json, errors."""

import json

import numpy as np


def test_sim_scene_writes_viewable_outputs(cli, tmp_path):
    import cv2

    out = tmp_path / "x"
    p = cli("sim", "scene", "--out", str(out), "--seed", "1", "--triggers", "3", timeout=110)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().endswith("truth.json")
    doc = json.loads((out / "truth.json").read_text())
    assert doc["format"] == "rigd-sim-scene" and doc["seed"] == 1
    assert [t["trigger"] for t in doc["triggers"]] == [0, 1, 2]
    assert doc["trolley"]["baseline_cm"] == 5.0 and len(doc["trolley"]["rigs"]) == 4
    assert doc["plants"] and doc["leaves"]
    for i in range(3):
        d = out / f"t{i:04d}"
        for r in range(4):
            img = cv2.imread(str(d / f"rig{r}_colour.png"))
            assert img.shape == (480, 1280, 3) and img.std() > 3  # not blank
            dist = np.load(d / f"rig{r}_tof_distance.npy")
            assert dist.shape == (50, 64) and dist.dtype == np.float32
            assert cv2.imread(str(d / f"rig{r}_tof.png")).shape == (400, 1024, 3)
        assert cv2.imread(str(d / "depthcam_rgb.png")).shape == (960, 1280, 3)
        lv = cv2.imread(str(d / "depthcam_levels.png"), cv2.IMREAD_UNCHANGED)
        assert lv.shape == (235, 237) and lv.dtype == np.uint8
        with np.load(d / "truth.npz") as z:
            assert z["rig0_colour_leaf_id"].shape == (480, 1280)
    # the truth summary names the labels rig0 sees, with boxes inside the image
    labels = [s for t in doc["triggers"] for s in t["rigs"]["rig0"]["labels"]]
    assert labels and all(0 <= s["bbox"][0] <= s["bbox"][2] < 1280 for s in labels)

    # same seed, other run, fewer outputs: the per-rig files are byte-identical
    out2 = tmp_path / "y"
    p = cli("sim", "scene", "--out", str(out2), "--seed", "1", "--triggers", "1", "--no-depthcam", timeout=110)
    assert p.returncode == 0, p.stderr
    for name in ("rig0_colour.png", "rig2_colour.png", "rig1_tof_distance.npy", "rig3_tof_amplitude.npy"):
        assert (out / "t0000" / name).read_bytes() == (out2 / "t0000" / name).read_bytes()


def test_sim_scene_bad_values_exit_2_with_one_message(cli, tmp_path):
    p = cli("sim", "scene", "--out", str(tmp_path / "a"), "--f", "-5", "--triggers", "1")
    assert p.returncode == 2
    assert "--f" in p.stderr and "Traceback" not in p.stderr
    blocker = tmp_path / "file"
    blocker.write_text("x")
    p = cli("sim", "scene", "--out", str(blocker / "sub"), "--triggers", "1")
    assert p.returncode == 2
    assert "--out" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_sim_scene_preset_is_recorded_and_reproducible(cli, tmp_path):
    docs = {}
    for preset in ("greenhouse", "greenhouse", "clean"):
        out = tmp_path / f"{preset}{len(docs)}"
        p = cli("sim", "scene", "--out", str(out), "--seed", "3", "--triggers", "1", "--plants", "2",
                "--no-depthcam", "--preset", preset, timeout=110)
        assert p.returncode == 0, p.stderr
        docs[out] = json.loads((out / "truth.json").read_text())
    (g1, d1), (g2, d2), (c, dc) = docs.items()
    assert d1["preset"] == "greenhouse" and d1["greenhouse"]["stems_max"] == 3 and d1["scene"]["n_plants"] == 2
    assert dc["preset"] == "clean" and dc["greenhouse"] is None
    assert d1 == d2
    for name in ("rig1_colour.png", "truth.npz", "rig2_tof_distance.npy"):
        assert (g1 / "t0000" / name).read_bytes() == (g2 / "t0000" / name).read_bytes()
    assert (g1 / "t0000" / "rig1_colour.png").read_bytes() != (c / "t0000" / "rig1_colour.png").read_bytes()
