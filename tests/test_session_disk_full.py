"""A disk that fills up (issue 14, item 2) on a real 30 MB tmpfs: the scan ends with a valid, closed
file holding every trigger that was reported, and a one-line reason.

Needs `mount -t tmpfs` (root); CI runs as root. Nothing is simulated: the writer sees the
file system's own free space and its own ENOSPC.
"""

import os
import subprocess

import numpy as np
import pytest

from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord, open_session
from rigd.session.recover import check


@pytest.fixture
def small_fs(tmp_path):
    mnt = tmp_path / "fs30"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=30m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()}): run as root")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _frames(i: int, n_rigs: int) -> dict:
    rng = np.random.default_rng(i)  # random pixels: no compression helps, every byte lands on disk
    return {f"rig{k}": RigFrame(colour=rng.integers(0, 255, (480, 1280, 3), dtype=np.uint8),
                                tof_distance=np.full((50, 64), 0.8 + 0.01 * i, np.float32),
                                tof_amplitude=np.full((50, 64), 900.0, np.float32)) for k in range(n_rigs)}


def _spec(n_rigs: int) -> SessionSpec:
    return SessionSpec(row_id="FULL", rigs=[RigSpec(name=f"rig{k}") for k in range(n_rigs)])


def _only_closed_session_left(directory):
    names = sorted(os.listdir(directory))
    assert [n for n in names if n.endswith(".h5")] and not [n for n in names if not n.endswith((".h5", ".lock"))], \
        names  # no .partial, no reserve file left behind


def test_disk_check_follows_the_bytes_a_trigger_takes(small_fs):
    committed = []
    w = SessionWriter(small_fs, _spec(4), min_free_mb=1, disk_check_every=10, on_commit=committed.append)
    w.start()
    for i in range(40):  # ~7.4 MB a trigger: far more than 30 MB
        if not w.submit(TriggerRecord(i, i, i), _frames(i, 4)):
            break
        w.wait_committed(i + 1, 30)
        if not w.running:
            break
    path = w.close()
    assert w.stopped_reason == "disk-low" and w.error is None
    assert str(path).endswith(".h5")
    rep = check(path)
    assert rep.ok, rep.problems
    with open_session(path) as r:
        assert r.n_triggers == committed[-1] >= 1
        assert r.info.stopped_reason == "disk-low"
        assert r.rig("rig3").counts()["ok"] == r.n_triggers
        assert float(r.file["rigs/rig2/tof/distance"][r.n_triggers - 1][0, 0]) == pytest.approx(
            0.8 + 0.01 * (r.n_triggers - 1))
    _only_closed_session_left(small_fs)


def test_enospc_between_checks_closes_a_valid_file_with_every_committed_trigger(small_fs):
    committed = []
    filler = small_fs / "someone-else.bin"

    def fill_disk(trig):  # another program fills the disk just before trigger 2 is written
        if trig.index == 2:
            with open(filler, "wb") as f:
                try:
                    while True:
                        f.write(b"\xff" * (1 << 20))
                except OSError:
                    pass

    w = SessionWriter(small_fs, _spec(2), min_free_mb=1, disk_check_every=1000, before_write=fill_disk,
                      on_commit=committed.append)
    w.start()
    for i in range(6):
        w.submit(TriggerRecord(i, i, i), _frames(i, 2))
        w.wait_committed(i + 1, 30)
    path = w.close()
    filler.unlink()
    assert w.stopped_reason == "disk-full" and w.error is None
    assert str(path).endswith(".h5")
    rep = check(path)
    assert rep.ok, rep.problems
    with open_session(path) as r:
        assert r.n_triggers == committed[-1] == 2  # what was reported committed is what the file holds
        assert r.info.stopped_reason == "disk-full"
        msgs = [e["message"] for e in r.event_list() if e["source"] == "session.writer"]
        assert any("disk full" in m and "\n" not in m for m in msgs)
        assert (r.file["rigs/rig1/colour"][1] == _frames(1, 2)["rig1"].colour).all()
    _only_closed_session_left(small_fs)


def test_daemon_scan_on_a_filling_disk_ends_cleanly_status_count_is_file_count(small_fs, tmp_path):
    """The issue's case: 4 rigs at 10 Hz, storage.min_free_mb = 1, sessions on a 30 MB tmpfs."""
    from daemon_trolley import build

    from rigd.daemon.client import Client
    from rigd.daemon.state import State

    tr = build(tmp_path / "trolley", mode="time", interval_s=0.1, frame_deadline_s=1.0)
    tr.cfg.storage.directory = small_fs
    d = tr.daemon(qr=False)
    d.start()
    try:
        Client(tr.cfg.control.socket, timeout_s=30).call("scan.start", row="FULL")
        assert d.sm.wait_for({State.FAULT, State.IDLE}, 60)
        last = d.status()["last_scan"]
    finally:
        d.stop()
        tr.stop()
    reason = last["stopped_reason"]
    assert reason.startswith("storage: disk-") and "\n" not in reason, reason
    path = last["session"]
    assert path.endswith(".h5") and check(path).ok
    with open_session(path) as r:
        assert r.n_triggers == last["triggers"] >= 1
        assert r.info.stopped_reason in ("disk-low", "disk-full")
    _only_closed_session_left(small_fs)


def test_disk_low_counts_triggers_taken_ahead_to_compress(small_fs):
    """With a codec the writer takes the next triggers from its queue early to compress them
    (rigd/session/encode.py); when the disk runs low those are lost like the queued ones, and
    counted: every accepted trigger is either in the closed file or in the dropped count."""
    import threading

    gate, entered = threading.Event(), threading.Event()

    def hold_first(trig):
        if trig.index == 0:
            entered.set()
            assert gate.wait(30), "test never opened the gate"

    spec = SessionSpec(row_id="FULL", compression="blosc-lz4", rigs=[RigSpec(name=f"rig{k}") for k in range(4)])
    w = SessionWriter(small_fs, spec, min_free_mb=1, disk_check_every=1000, before_write=hold_first,
                      encode_threads=2)
    w.start()
    n = 10  # random pixels, ~7.4 MB a trigger even compressed: far more than 30 MB
    assert w.submit(TriggerRecord(0, 0, 0), _frames(0, 4)) and entered.wait(10)
    for i in range(1, n):
        assert w.submit(TriggerRecord(i, i, i), _frames(i, 4))
    gate.set()
    path = w.close()
    assert w.stopped_reason == "disk-low" and w.error is None
    assert check(path).ok
    with open_session(path) as r:
        assert 1 <= r.n_triggers < n
        assert r.n_triggers + w.dropped == n, (r.n_triggers, w.dropped)
        assert r.status["dropped"] == w.dropped
        assert (r.file["rigs/rig3/colour"][r.n_triggers - 1] == _frames(r.n_triggers - 1, 4)["rig3"].colour).all()
    _only_closed_session_left(small_fs)
