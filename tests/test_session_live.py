"""Across processes: a live SWMR reader while the writer runs, and a writer killed with SIGKILL."""

from __future__ import annotations

import os
import select
import shutil
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord, open_session

SHAPE = (4, 8, 3)

# Frame content is a function of (trigger, rig): any process can recompute it.
PATTERN = textwrap.dedent("""
    import numpy as np
    SHAPE = (4, 8, 3)
    def colour_of(i, k):
        return ((np.arange(96).reshape(SHAPE) + 11 * i + 37 * k) % 256).astype(np.uint8)
    def dist_of(i, k):
        return np.full((50, 64), 0.5 + i * 0.001 + k, dtype=np.float32)
""")
ns: dict = {}
exec(PATTERN, ns)
colour_of, dist_of = ns["colour_of"], ns["dist_of"]


def _readline(proc, timeout=30.0) -> str:
    r, _, _ = select.select([proc.stdout], [], [], timeout)
    assert r, "child process did not answer in time"
    line = proc.stdout.readline()
    assert line, f"child exited: {proc.stderr.read() if proc.poll() is not None else ''}"
    return line.strip()


def _frames(i):
    return {f"rig{k}": RigFrame(colour=colour_of(i, k), tof_distance=dist_of(i, k), t_ns=i) for k in range(2)}


def _spec():
    return SessionSpec(row_id="LIVE", rigs=[RigSpec(name=f"rig{k}", colour_shape=SHAPE) for k in range(2)])


READER = PATTERN + textwrap.dedent("""
    import sys
    from rigd.session import open_session
    r = open_session(sys.argv[1])
    print("opened", r.n_triggers, flush=True)
    for line in sys.stdin:
        want = int(line)
        n = r.refresh()
        ok = n >= want and all(
            (r.rig(f"rig{k}").colour(i) == colour_of(i, k)).all() and
            (r.rig(f"rig{k}").tof_distance(i) == dist_of(i, k)).all()
            for i in range(n) for k in range(2))
        print("seen", n, "ok" if ok else "BAD", r.triggers["index"].tolist(), flush=True)
""")


def test_live_reader_in_another_process(tmp_path):
    w = SessionWriter(tmp_path, _spec(), min_free_mb=0)
    partial = w.start()
    w.submit(TriggerRecord(0, 0, 0), _frames(0))
    assert w.wait_committed(1, 10)
    proc = subprocess.Popen([sys.executable, "-c", READER, str(partial)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _readline(proc).startswith("opened ")
        for upto in (3, 7):
            for i in range(w.stats()["written"], upto):
                assert w.submit(TriggerRecord(i, i, i), _frames(i))
            assert w.wait_committed(upto, 10)
            proc.stdin.write(f"{upto}\n")
            proc.stdin.flush()
            line = _readline(proc)
            assert line.startswith(f"seen {upto} ok"), line
            assert line.endswith(str(list(range(upto))))
        assert w.running  # all of the above happened while the file was being written
    finally:
        w.close()
        proc.stdin.close()
        proc.wait(10)
    assert proc.returncode == 0, proc.stderr.read()


WRITER = PATTERN + textwrap.dedent("""
    import sys
    from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord
    spec = SessionSpec(row_id="KILL", rigs=[RigSpec(name=f"rig{k}", colour_shape=SHAPE) for k in range(2)])
    w = SessionWriter(sys.argv[1], spec, min_free_mb=0, queue_size=8,
                      on_commit=lambda n: print("committed", n, flush=True))
    print("path", w.start(), flush=True)
    w.event("info", "test", "started")
    i = 0
    while True:   # until killed; never drop: wait for room
        fr = {f"rig{k}": RigFrame(colour=colour_of(i, k), tof_distance=dist_of(i, k), t_ns=i) for k in range(2)}
        if w.stats()["queue_depth"] >= 6:
            w.wait_committed(w.stats()["committed"] + 1, 10)
        w.submit(TriggerRecord(i, i, 1_700_000_000_000_000_000 + i, position_mm=50.0 * i), fr)
        i += 1
""")


def _check_frames(r, n):
    for i in range(n):
        for k in range(2):
            np.testing.assert_array_equal(r.rig(f"rig{k}").colour(i), colour_of(i, k))
            np.testing.assert_array_equal(r.rig(f"rig{k}").tof_distance(i), dist_of(i, k))
    assert list(r.triggers["index"]) == list(range(n))


def test_sigkill_then_recover(tmp_path, cli):
    K = 12
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        first = _readline(proc)
        assert first.startswith("path ")
        partial = first.split(" ", 1)[1]
        flushed = 0
        while flushed < K:
            line = _readline(proc)
            if line.startswith("committed"):
                flushed = int(line.split()[1])
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert partial.endswith(".h5.partial")

    with pytest.raises(OSError):  # what a crash leaves: plain h5py refuses
        h5py.File(partial, "r")
    with open_session(partial) as r:
        assert r.n_triggers >= flushed
        n_live = r.n_triggers
        _check_frames(r, n_live)

    chk = cli("session", "check", partial)
    assert chk.returncode == 1 and "crashed, not recovered" in chk.stderr, chk.stderr

    res = cli("session", "recover", partial)
    assert res.returncode == 0, res.stderr
    final = partial[: -len(".partial")]
    assert f"recovered {n_live} intact triggers" in res.stdout
    assert os.path.exists(final) and not os.path.exists(partial)

    with h5py.File(final, "r") as f:  # plain h5py, no SWMR, no rigd
        assert f.attrs["recovered"] == 1
        assert f.attrs["n_triggers"] == n_live
        assert f["rigs/rig1/colour"].shape[0] == n_live
        np.testing.assert_array_equal(f["rigs/rig1/colour"][n_live - 1], colour_of(n_live - 1, 1))
    with open_session(final) as r:
        assert r.info.recovered and r.n_triggers == n_live
        _check_frames(r, n_live)
        assert [e["message"] for e in r.event_list()][:1] == ["started"]
    assert shutil.which("h5dump"), "hdf5-tools (h5dump, h5clear) must be installed"
    d = subprocess.run(["h5dump", "-H", final], capture_output=True, text=True, timeout=60)
    assert d.returncode == 0, d.stderr
    assert f"DATASPACE  SIMPLE {{ ( {n_live}, 4, 8, 3 )" in d.stdout
    assert cli("session", "check", final).returncode == 0
