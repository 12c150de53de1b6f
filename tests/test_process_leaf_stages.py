"""ToF-only leaves and RGB-D lengths over a recorded (demo) session: tables, notes, CSV, plots."""

import csv

import numpy as np
import pytest

from processing.leaf_stages import run_leaf_stages
from processing.results import EXTRA_TABLES, read_results, write_results
from processing.execute.run import _write_csvs
from processing.runner import open_reader, session_calibration
from rigd.demo.run import run_demo


def _session(tmp_path_factory, depthcam: bool):
    out = tmp_path_factory.mktemp("leafstages")
    s = run_demo(out, triggers=2, quiet=True, preview=False, depthcam=depthcam)
    return s.session


@pytest.fixture(scope="module")
def with_depthcam(tmp_path_factory):
    return _session(tmp_path_factory, True)


@pytest.fixture(scope="module")
def without_depthcam(tmp_path_factory):
    return _session(tmp_path_factory, False)


def test_both_stages_write_tables_csv_and_plots(with_depthcam, tmp_path):
    with open_reader(with_depthcam) as r:
        cal = session_calibration(r, None)
        res = run_leaf_stages(r, cal, ["rig1"], range(0, 2), plots_dir=tmp_path)
        offset = r.info.config["depthcam"]["depth_offset_mm"]
    t = res["tables"]
    assert res["notes"] == []
    assert t["tof_leaves"] and t["leaf_lengths"]
    for row in t["tof_leaves"]:  # normals are unit vectors towards the camera, targets inside the frame
        assert np.linalg.norm([row["nx"], row["ny"], row["nz"]]) == pytest.approx(1.0) and row["nz"] < 0
        if row["has_target"]:
            assert 0 <= row["tx_px"] < 64 and 0 <= row["ty_px"] < 48
    depths = [x["depth_mm"] for x in t["leaf_lengths"] if np.isfinite(x["depth_mm"])]
    assert depths and all(offset <= z <= offset + 255 * 0.78125 for z in depths)
    files = _write_csvs(tmp_path, t)
    with open(files[0]) as f:
        rows = list(csv.reader(f))
    assert rows[0] == list(EXTRA_TABLES["tof_leaves"].names) and len(rows) == 1 + len(t["tof_leaves"])
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "length_t0000.png", "length_t0001.png", "tof_rig1_t0000.png", "tof_rig1_t0001.png"]
    out = write_results(tmp_path / "r.h5", [], [], attrs=dict(notes=res["notes"]), tables=t)
    back = read_results(out)
    assert len(back["tof_leaves"]) == len(t["tof_leaves"])
    assert back["leaf_lengths"]["rgb_mm"] == pytest.approx([x["rgb_mm"] for x in t["leaf_lengths"]], rel=1e-5)


def test_a_session_without_depth_camera_still_gets_tof_leaves_and_a_note(without_depthcam):
    with open_reader(without_depthcam) as r:
        res = run_leaf_stages(r, session_calibration(r, None), ["rig1"], range(0, 2))
    assert res["tables"]["leaf_lengths"] == [] and res["tables"]["tof_leaves"]
    assert any("no depth-camera frames" in n for n in res["notes"])


def test_tof_frames_without_a_valid_pixel_give_a_note_and_the_other_stages_run(with_depthcam, tmp_path):
    """A copy of the session whose rig1 ToF frames are all invalid (the O3D201's negative distance)."""
    import shutil

    import h5py

    bad = tmp_path / with_depthcam.name
    shutil.copy(with_depthcam, bad)
    with h5py.File(bad, "r+") as f:
        d = f["rigs/rig1/tof/distance"]
        d[...] = np.full(d.shape, -1.0, d.dtype)
    with open_reader(bad) as r:
        res = run_leaf_stages(r, session_calibration(r, None), ["rig1"], range(0, 2))
    assert res["tables"]["tof_leaves"] == []
    assert any(n.startswith("tof rig1: 2 frame(s)") and "no valid ToF pixels" in n for n in res["notes"])
    assert res["tables"]["leaf_lengths"]  # the depth-camera stage is not affected


class _LevelsAllZero:
    """The recorded session as the stage reads it, with every depth frame's levels 0 (nothing in range)."""

    def __init__(self, reader):
        self._r = reader
        dc = reader.depthcam
        self.depthcam = type("DepthFrames", (), {"status": dc.status, "rgb": staticmethod(dc.rgb),
                                                 "levels": staticmethod(lambda i: np.zeros_like(dc.levels(i)))})()

    def __getattr__(self, name):  # everything else (info, rig, triggers, ...) as recorded
        return getattr(self._r, name)


def test_depth_levels_all_zero_give_rgb_only_lengths_and_a_note(with_depthcam):
    with open_reader(with_depthcam) as r:
        res = run_leaf_stages(_LevelsAllZero(r), session_calibration(r, None), ["rig1"], range(0, 2))
    rows = res["tables"]["leaf_lengths"]
    assert rows and res["tables"]["tof_leaves"]
    assert all(np.isfinite(x["rgb_mm"]) and np.isnan(x["midline_mm"]) and np.isnan(x["ac_mm"]) for x in rows)
    assert any("levels all 0" in n and "2 depth-camera frame(s)" in n for n in res["notes"])
