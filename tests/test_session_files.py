"""Bad files give one clear message; `rigd session info/check/recover/preview` on real files."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import cv2
import h5py
import numpy as np
import pytest

from rigd.session import RigFrame, RigSpec, SessionError, SessionSpec, SessionWriter, TriggerRecord, open_session

SHAPE = (12, 20, 3)


def make_session(tmp_path, n=5) -> str:
    spec = SessionSpec(row_id="R3", operator="bo", rigs=[RigSpec(name=f"rig{k}", colour_shape=SHAPE)
                                                         for k in range(2)])
    w = SessionWriter(tmp_path, spec, min_free_mb=0)
    w.start()
    yy, xx = np.mgrid[0:50, 0:64]
    for i in range(n):
        fr = {}
        for k in range(2):
            col = np.zeros(SHAPE, np.uint8)
            col[..., k] = 40 * i + 20
            dist = (0.6 + 0.01 * xx + 0.001 * yy * (i + 1)).astype(np.float32)
            st = "missing" if (i, k) == (1, 1) else ("late" if (i, k) == (2, 0) else "ok")
            fr[f"rig{k}"] = RigFrame(status=st, colour=None if st == "missing" else col,
                                     tof_distance=None if st == "missing" else dist)
        w.submit(TriggerRecord(i, i, i, position_mm=50.0 * i), fr)
    w.event("error", "rig1.colour", "timeout")
    w.set_plant(0, "P-9", "rig0", 0, 2, 3, 1.0)
    return str(w.close())


def _one_line_error(res, code, text):
    assert res.returncode == code, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr
    assert text in res.stderr, res.stderr
    assert res.stderr.strip().startswith("rigd: error:") or res.stderr.count("\n") <= 2


def test_not_hdf5(tmp_path, cli):
    p = tmp_path / "notes.h5"
    p.write_text("hello, not HDF5\n")
    with pytest.raises(SessionError, match="not an HDF5 file"):
        open_session(p)
    _one_line_error(cli("session", "info", str(p)), 2, "not an HDF5 file")
    e = tmp_path / "empty.h5"
    e.write_bytes(b"")
    with pytest.raises(SessionError, match="not an HDF5 file"):
        open_session(e)
    with pytest.raises(SessionError, match="no such file"):
        open_session(tmp_path / "nope.h5")


def test_not_a_rigd_session(tmp_path, cli):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(SessionError, match="not a rigd session \\(no 'format' attribute"):
        open_session(p)
    q = tmp_path / "other2.h5"
    with h5py.File(q, "w") as f:
        f.attrs["format"] = "nexus"
    with pytest.raises(SessionError, match="format is 'nexus'"):
        open_session(q)
    _one_line_error(cli("session", "check", str(q)), 2, "not a rigd session")


def test_newer_format_version(tmp_path, cli):
    p = make_session(tmp_path)
    with h5py.File(p, "r+") as f:
        f.attrs.modify("format_version", np.int64(7))
    with pytest.raises(SessionError, match=r"format_version 7 is newer than this rigd reads \(format_version 1\)"):
        open_session(p)
    _one_line_error(cli("session", "info", p), 2, "format_version 7 is newer")


def test_truncated(tmp_path, cli):
    p = make_session(tmp_path)
    data = open(p, "rb").read()
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SessionError, match="truncated file"):
        open_session(cut)
    _one_line_error(cli("session", "check", str(cut)), 1, "truncated file")


def test_info_json_and_human(tmp_path, cli):
    p = make_session(tmp_path)
    res = cli("session", "info", p, "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["format_version"] == 1 and s["row_id"] == "R3" and s["n_triggers"] == 5
    assert s["session_id"].endswith("_R3")
    assert s["rigs"]["rig1"]["frames"] == 5 and s["rigs"]["rig1"]["missing"] == 1 and s["rigs"]["rig1"]["ok"] == 4
    assert s["rigs"]["rig0"]["late"] == 1 and s["rigs"]["rig0"]["corrupt"] == 0
    assert s["plants"] == 1 and s["events"] == 1 and s["events_by_level"] == {"error": 1}
    human = cli("session", "info", p)
    assert human.returncode == 0 and "rig1: 5 frames, ok 4, late 0, missing 1" in human.stdout
    assert "rig1.colour: timeout" in human.stdout


def test_check_intact_and_inconsistent(tmp_path, cli):
    p = make_session(tmp_path)
    ok = cli("session", "check", p)
    assert ok.returncode == 0 and "intact, 5 triggers" in ok.stdout, ok.stderr
    nothing = cli("session", "recover", p)
    assert nothing.returncode == 0 and "nothing to recover" in nothing.stdout
    with h5py.File(p, "r") as f:
        assert f.attrs["recovered"] == 0
    with h5py.File(p, "r+") as f:
        f["rigs/rig1/tof/amplitude"].resize(3, axis=0)
    bad = cli("session", "check", p)
    assert bad.returncode == 1 and "counts inconsistent" in bad.stderr and "amplitude" in bad.stderr


def test_preview_png(tmp_path, cli):
    p = make_session(tmp_path)
    out = tmp_path / "sheet.png"
    res = cli("session", "preview", p, "-o", str(out), "--triggers", "3")
    assert res.returncode == 0, res.stderr
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 400
    # the sheet shows the frames: pure green (rig1 colour channel 1) and red (rig0) both appear
    rgb = img[..., ::-1].astype(int)
    assert ((rgb[..., 1] > 150) & (rgb[..., 0] < 60) & (rgb[..., 2] < 60)).sum() > 50
    assert ((rgb[..., 0] > 150) & (rgb[..., 1] < 60) & (rgb[..., 2] < 60)).sum() > 50


CRASH = textwrap.dedent("""
    import os, sys
    import numpy as np
    from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord
    w = SessionWriter(sys.argv[1], SessionSpec(row_id="C1", rigs=[RigSpec(name="rig0", colour_shape=(2, 2, 3))]),
                      min_free_mb=0)
    w.start()
    for i in range(3):
        w.submit(TriggerRecord(i, i, i), {"rig0": RigFrame(colour=np.full((2, 2, 3), i, np.uint8))})
    assert w.wait_committed(3, 20)
    print(w.path, flush=True)
    os._exit(0)   # dies without closing: the file stays open-for-write
""")


def test_recover_without_h5clear_and_live_refusal(tmp_path, cli):
    res = subprocess.run([sys.executable, "-c", CRASH, str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    partial = res.stdout.strip()
    empty_bin = tmp_path / "bin"
    empty_bin.mkdir()
    r = cli("session", "recover", partial, env={"PATH": str(empty_bin)})
    _one_line_error(r, 2, "`h5clear` not found")
    assert "hdf5-tools" in r.stderr
    # with the tool it works, and the file is whole
    ok = cli("session", "recover", partial)
    assert ok.returncode == 0 and "recovered 3 intact triggers" in ok.stdout, ok.stderr
    with h5py.File(partial[: -len(".partial")], "r") as f:
        assert f["rigs/rig0/colour"][2].max() == 2 and f.attrs["recovered"] == 1
        assert f.attrs["stopped_reason"].rstrip(b"\0") == b"crashed"
    again = cli("session", "recover", partial[: -len(".partial")])
    assert again.returncode == 0 and "closed cleanly" not in again.stdout  # recovered != closed

    # a session whose writer is alive cannot be recovered under its feet
    w = SessionWriter(tmp_path, SessionSpec(row_id="L1", rigs=[RigSpec(name="rig0", colour_shape=(2, 2, 3))]),
                      min_free_mb=0)
    live = w.start()
    try:
        w.submit(TriggerRecord(0, 0, 0), {"rig0": RigFrame(colour=np.zeros((2, 2, 3), np.uint8))})
        assert w.wait_committed(1, 10)
        _one_line_error(cli("session", "recover", str(live)), 2, "still being written by pid")
        chk = cli("session", "check", str(live))
        assert chk.returncode == 0 and "being written" in chk.stderr
    finally:
        w.close()


def test_check_finds_corrupt_chunk_index(tmp_path, cli):
    w = SessionWriter(tmp_path, SessionSpec(row_id="X1", rigs=[RigSpec(name="rig0", colour_shape=(2, 2, 3))]),
                      min_free_mb=0)
    w.start()
    for i in range(40):  # enough chunks for HDF5 to add extensible-array data blocks ("EADB")
        w.submit(TriggerRecord(i, i, i), {"rig0": RigFrame(colour=np.full((2, 2, 3), i, np.uint8))})
    p = w.close()
    raw = bytearray(p.read_bytes())
    at = raw.find(b"EADB")
    assert at > 0, "layout changed: no extensible-array data block to damage"
    raw[at + 20:at + 28] = b"\xff" * 8  # break the block's checksum
    p.write_bytes(bytes(raw))
    # Bounded: HDF5's default SWMR retry backoff would hang here for hours.
    res = cli("session", "check", str(p), timeout=60)
    assert res.returncode == 1 and "unreadable data in /rigs/rig0/colour" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    pv = cli("session", "preview", str(p), "-o", str(tmp_path / "x.png"), timeout=60)
    _one_line_error(pv, 2, "damaged")


def test_writeback_is_started_on_a_real_file_and_refused_on_a_closed_descriptor(tmp_path):
    import os

    from rigd.session.writeback import start_writeback

    p = tmp_path / "f.bin"
    fd = os.open(p, os.O_WRONLY | os.O_CREAT)
    try:
        os.write(fd, b"\x01" * 65536)
        assert start_writeback(fd) == sys.platform.startswith("linux")
    finally:
        os.close(fd)
    assert start_writeback(fd) is False  # EBADF: reported, not raised
    assert p.read_bytes() == b"\x01" * 65536
