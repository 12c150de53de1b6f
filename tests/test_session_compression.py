"""storage.compression: every codec is lossless, smaller on image-like frames, and readable by
rigd's reader, by plain h5py after ``import hdf5plugin`` and by h5dump with HDF5_PLUGIN_PATH."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord, open_session
from rigd.session.codecs import CODECS, NAMES


def _frames(i: int):
    rng = np.random.default_rng(i)
    y, x = np.mgrid[0:480, 0:1280]
    colour = np.stack([(x // 5 + i) % 256, (y // 3) % 256, ((x + y) // 7) % 256], axis=-1).astype(np.uint8)
    colour[100:140, 200:260] = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)  # some texture
    dist = (0.8 + 0.001 * np.arange(50 * 64, dtype=np.float32).reshape(50, 64)).astype(np.float32)
    dist[3, 5] = np.nan
    amp = rng.random((50, 64), dtype=np.float32) * 1000
    return colour, dist, amp, np.arange(94, dtype=np.float32)


def _write(directory, compression: str, n: int = 3):
    spec = SessionSpec(row_id="Z1", compression=compression, rigs=[RigSpec(name="rig0"), RigSpec(name="rig1")])
    w = SessionWriter(directory, spec, min_free_mb=0)
    w.start()
    for i in range(n):
        c, d, a, h = _frames(i)
        frames = {"rig0": RigFrame(colour=c, tof_distance=d, tof_amplitude=a, tof_header=h, t_ns=i + 1),
                  "rig1": RigFrame(status="missing")}  # nothing written: reads back as fill values
        assert w.submit(TriggerRecord(i, 10 + i, 20 + i), frames)
    return w.close()


@pytest.mark.parametrize("name", NAMES)
def test_every_codec_reads_back_exactly(tmp_path, name):
    path = _write(tmp_path, name)
    with open_session(path) as r:
        assert r.n_triggers == 3 and r.info.compression == name
        for i in range(3):
            c, d, a, h = _frames(i)
            rig = r.rig("rig0")
            np.testing.assert_array_equal(rig.colour(i), c)
            np.testing.assert_array_equal(rig.tof_distance(i), d)  # NaN where NaN, bit-exact elsewhere
            np.testing.assert_array_equal(rig.tof_amplitude(i), a)
            assert not r.rig("rig1").colour(i).any() and np.isnan(r.rig("rig1").tof_distance(i)).all()
    import h5py

    with h5py.File(path, "r") as f:
        assert f.attrs["compression"] == name
        colour = f["rigs/rig0/colour"]
        assert (colour.id.get_create_plist().get_nfilters() > 0) == (name != "none")
        assert f["rigs/rig0/tof/header"].id.get_create_plist().get_nfilters() == 0  # not an image


def test_compression_makes_image_frames_smaller(tmp_path):
    sizes = {}
    for name in NAMES:
        d = tmp_path / name
        sizes[name] = os.path.getsize(_write(d, name))
    for name in NAMES:
        if name != "none":
            assert sizes[name] < 0.7 * sizes["none"], (name, sizes)


def test_plain_h5py_and_h5dump_read_a_plugin_codec(tmp_path):
    import hdf5plugin

    path = _write(tmp_path, "blosc-lz4", n=1)
    c, *_ = _frames(0)
    code = ("import sys, h5py, hdf5plugin; f = h5py.File(sys.argv[1], 'r'); "
            "print(int(f['rigs/rig0/colour'][0].astype('i8').sum()))")
    out = subprocess.run([sys.executable, "-c", code, str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) == int(c.astype(np.int64).sum())
    h5dump = shutil.which("h5dump")
    if h5dump is None:
        pytest.skip("h5dump not installed (make sysdeps installs hdf5-tools)")
    env = {**os.environ, "HDF5_PLUGIN_PATH": hdf5plugin.PLUGIN_PATH}
    out = subprocess.run([h5dump, "-y", "-d", "/rigs/rig0/colour", "-s", "0,0,0,0", "-c", "1,1,4,3", str(path)],
                         capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    data = out.stdout.split("DATA {", 1)[1].split("}", 1)[0]
    assert [int(v) for v in re.findall(r"\d+", data)] == c[0, :4].ravel().tolist(), out.stdout


def test_blosc_chunks_are_what_blosc_compress_makes():
    import blosc

    from rigd.session.codecs import codec

    c, d, *_ = _frames(3)
    for name, cname, clevel in (("blosc-lz4", "lz4", 5), ("blosc-zstd", "zstd", 3)):
        for a in (c, d):
            enc = codec(name).encoder(a.dtype.itemsize)
            assert enc(a) == blosc.compress(a, typesize=a.dtype.itemsize, clevel=clevel,
                                            shuffle=blosc.BITSHUFFLE, cname=cname)


@pytest.mark.parametrize("threads", [0, 2])
def test_frames_compressed_ahead_land_in_their_own_rows(tmp_path, threads):
    """Triggers queued behind a busy writer compress ahead of their turn (encode.py): each still
    lands in its row, a malformed frame is still stored as corrupt, a missing one as missing."""
    import threading

    gate, entered = threading.Event(), threading.Event()

    def before_write(t):
        if t.index == 0:
            entered.set()
            assert gate.wait(30), "test never opened the gate"

    spec = SessionSpec(row_id="Z2", compression="blosc-lz4", rigs=[RigSpec(name="rig0"), RigSpec(name="rig1")])
    w = SessionWriter(tmp_path, spec, min_free_mb=0, before_write=before_write, encode_threads=threads)
    w.start()
    n = 8

    def frames(i):
        c, d, a, h = _frames(i)
        other = RigFrame(colour=c[:, ::-1], tof_distance=d + 1, tof_amplitude=a, tof_header=h, t_ns=i)
        if i == 4:
            other = RigFrame(colour=c[:100], tof_distance=d, tof_amplitude=a, tof_header=h, t_ns=i)  # wrong shape
        return {"rig0": RigFrame(colour=c, tof_distance=d, tof_amplitude=a, tof_header=h, t_ns=i),
                **({} if i == 5 else {"rig1": other})}

    assert w.submit(TriggerRecord(0, 0, 0), frames(0)) and entered.wait(10)
    for i in range(1, n):  # all queued while trigger 0 is held
        assert w.submit(TriggerRecord(i, i, i), frames(i))
    assert w.stats()["queue_depth"] == n - 1
    gate.set()
    path = w.close()
    with open_session(path) as r:
        assert r.n_triggers == n and list(r.triggers["index"]) == list(range(n))
        assert r.rig("rig1").status_names[4:6] == ["corrupt", "missing"]
        assert r.rig("rig0").status_names == ["ok"] * n
        for i in range(n):
            c, d, a, _ = _frames(i)
            np.testing.assert_array_equal(r.rig("rig0").colour(i), c)
            np.testing.assert_array_equal(r.rig("rig0").tof_amplitude(i), a)
            if i not in (4, 5):
                np.testing.assert_array_equal(r.rig("rig1").colour(i), c[:, ::-1])
                np.testing.assert_array_equal(r.rig("rig1").tof_distance(i), d + 1)
        assert not r.rig("rig1").colour(4).any() and not r.rig("rig1").colour(5).any()
        assert any("trigger 4: colour has shape (100, 1280, 3)" in e["message"] for e in r.event_list())
