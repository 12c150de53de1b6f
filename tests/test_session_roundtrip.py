"""Session writer -> reader round trips with real files (values checked, not just shapes)."""

from __future__ import annotations

import json
import threading
import time

import h5py
import numpy as np
import pytest

from rigd.session import (
    FORMAT_VERSION,
    STATUS_CODES,
    DepthRecord,
    RigFrame,
    RigSpec,
    SessionError,
    SessionSpec,
    SessionWriter,
    TriggerRecord,
    open_session,
)
import rigd.session

COLOUR = (6, 10, 3)  # small frames: the point here is values, not size
RIGS = [f"rig{k}" for k in range(4)]


def colour_of(i: int, k: int) -> np.ndarray:
    base = np.arange(np.prod(COLOUR), dtype=np.int64).reshape(COLOUR)
    return ((base * 3 + i * 7 + k * 31) % 256).astype(np.uint8)


def tof_of(i: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    grid = np.arange(50 * 64, dtype=np.float32).reshape(50, 64) / 1000.0
    dist = (0.5 + i * 0.01 + k * 0.1 + grid).astype(np.float32)
    amp = (100.0 * (k + 1) + i + grid).astype(np.float32)
    head = np.full(94, i * 10 + k, dtype=np.float32)
    return dist, amp, head


def trig(i: int) -> TriggerRecord:
    return TriggerRecord(index=i, t_monotonic_ns=1_000_000 * i + 5, t_utc_ns=1_700_000_000_000_000_000 + i,
                         controller_t_us=20_000 * i, position_mm=50.0 * i, ticks=100 * i, skew_us=1.5 * i,
                         late_ms=0.25 * i)


def frames(i: int, status: dict[str, str] | None = None) -> dict[str, RigFrame]:
    out = {}
    for k, name in enumerate(RIGS):
        st = (status or {}).get(name, "ok")
        if st == "absent":
            continue
        if st == "missing":
            out[name] = RigFrame(status="missing", t_ns=0)
            continue
        d, a, h = tof_of(i, k)
        out[name] = RigFrame(status=st, colour=colour_of(i, k), tof_distance=d, tof_amplitude=a, tof_header=h,
                             t_ns=1_000_000 * i + 100 + k, flash_fired=(i + k) % 2 == 0)
    return out


def spec(**kw) -> SessionSpec:
    base = dict(row_id="R12", operator="ana", note="round trip", config_json=json.dumps({"k": 1}),
                calibration_json=json.dumps({"f": 1234.5}), calibration_id="cal-7",
                calibration_date="2026-12-01",
                trigger_mode="distance", interval=50.0,
                rigs=[RigSpec(name=n, height_cm=35.0 * (k + 1), colour_shape=COLOUR,
                              identities_json=json.dumps({"tof": f"sn{k}"}), modulation_frequency=k % 3)
                      for k, n in enumerate(RIGS)])
    base.update(kw)
    return SessionSpec(**base)


def writer(tmp_path, **kw) -> SessionWriter:
    kw.setdefault("min_free_mb", 0)
    return SessionWriter(tmp_path, kw.pop("spec", None) or spec(), **kw)


def test_round_trip_four_rigs(tmp_path):
    statuses = {1: {"rig1": "late"}, 2: {"rig2": "missing", "rig3": "absent"}}
    w = writer(tmp_path)
    partial = w.start()
    assert partial.name.endswith(".h5.partial") and partial.exists()
    assert (tmp_path / f"{w.session_id}.lock").exists()
    for i in range(6):
        assert w.submit(trig(i), frames(i, statuses.get(i)))
    w.event("warning", "rig2.tof", "reconnect after timeout")
    w.set_plant(0, "NL-0001", "rig0", 1, 3, 4, 0.75)
    w.set_plant(2, "NL-0002", "rig1", 4, 5, 2, 0.5)
    w.set_plant(0, "NL-0001", "rig0", 1, 4, 5, 0.8)  # updated in place
    path = w.close()
    assert path == tmp_path / f"{w.session_id}.h5" and path.exists() and not partial.exists()
    assert not (tmp_path / f"{w.session_id}.lock").exists()
    assert w.session_id.endswith("Z_R12") and w.session_id[8] == "T"

    with open_session(path) as r:
        assert r.n_triggers == 6
        i = r.info
        assert (i.format_version, i.row_id, i.operator, i.note) == (FORMAT_VERSION, "R12", "ana", "round trip")
        assert i.config == {"k": 1} and i.trigger_mode == "distance" and i.interval == 50.0
        assert i.stopped_utc and i.stopped_reason == "closed" and not i.recovered
        assert r.calibration["f"] == 1234.5
        assert r.file["calibration"].attrs["id"] == "cal-7"
        t = r.triggers
        for k in ("index", "t_monotonic_ns", "t_utc_ns", "controller_t_us", "position_mm", "ticks",
                  "skew_us", "late_ms"):
            assert list(t[k]) == [getattr(trig(n), k) for n in range(6)], k
        assert (t["write_latency_ms"] >= 0).all() and (t["dropped"] == 0).all()
        for k, name in enumerate(RIGS):
            rig = r.rig(name)
            assert rig.height_cm == 35.0 * (k + 1) and rig.identities == {"tof": f"sn{k}"}
            assert rig.modulation_frequency == k % 3
            for n in range(6):
                st = statuses.get(n, {}).get(name, "ok")
                want = {"absent": "missing"}.get(st, st)
                assert rig.status_names[n] == want
                if st in ("missing", "absent"):
                    assert not rig.colour(n).any()  # zeros, index not skipped
                    assert np.isnan(rig.tof_distance(n)).all()
                    continue
                d, a, h = tof_of(n, k)
                np.testing.assert_array_equal(rig.colour(n), colour_of(n, k))
                np.testing.assert_array_equal(rig.tof_distance(n), d)
                np.testing.assert_array_equal(rig.tof_amplitude(n), a)
                np.testing.assert_array_equal(rig.tof_header(n), h)
                assert rig.t_ns[n] == 1_000_000 * n + 100 + k
                assert bool(rig.flash_fired[n]) == ((n + k) % 2 == 0)
        assert r.rig("rig1").counts()["late"] == 1 and r.rig("rig2").counts()["missing"] == 1
        ev = r.event_list()
        assert [(e["level"], e["source"], e["message"]) for e in ev] == \
            [("warning", "rig2.tof", "reconnect after timeout")]
        p = r.plants
        assert list(p["slot"]) == [0, 2]
        assert list(p["plant_id"]) == [b"NL-0001", b"NL-0002"]
        assert list(p["last_trigger"]) == [4, 5] and list(p["decode_count"]) == [5, 2]
        assert p["quality"][0] == pytest.approx(0.8)
        tel = r.telemetry
        assert list(tel["index"]) == list(range(6)) and (tel["write_ms"] > 0).all()
    # the spelling, and plain h5py without rigd
    with rigd.session.open(path) as r2:
        assert r2.n_triggers == 6
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "rigd-session"
        assert f["rigs/rig0/colour"].shape == (6, *COLOUR)
        assert f["rigs/rig0/colour"].chunks == (1, *COLOUR)
        assert h5py.check_enum_dtype(f["rigs/rig0/status"].dtype) == STATUS_CODES


def test_wrong_shape_is_corrupt_and_logged(tmp_path):
    w = writer(tmp_path)
    w.start()
    fr = frames(0)
    fr["rig0"].colour = np.zeros((2, 2, 3), np.uint8)
    w.submit(trig(0), fr)
    path = w.close()
    with open_session(path) as r:
        assert r.rig("rig0").status_names == ["corrupt"]
        assert r.rig("rig1").status_names == ["ok"]
        assert any("colour has shape (2, 2, 3)" in e["message"] for e in r.event_list())


def test_depthcam_round_trip(tmp_path):
    s = spec(depthcam=True, depth_rgb_shape=(4, 6, 3), depth_shape=(3, 5))
    w = writer(tmp_path, spec=s)
    w.start()
    rgb = np.arange(72, dtype=np.uint8).reshape(4, 6, 3)
    lev = np.arange(15, dtype=np.uint8).reshape(3, 5)
    mm = 600.0 + lev.astype(np.float32) * 0.78125
    w.submit(trig(0), frames(0), depth=DepthRecord(rgb=rgb, levels=lev, depth_mm=mm, frame_id=9, t_ns=3))
    w.submit(trig(1), frames(1), depth=None)
    path = w.close()
    with open_session(path) as r:
        d = r.depthcam
        assert list(d.status) == [STATUS_CODES["ok"], STATUS_CODES["missing"]]
        np.testing.assert_array_equal(d.rgb(0), rgb)
        np.testing.assert_array_equal(d.levels(0), lev)
        np.testing.assert_array_equal(d.depth_mm(0), mm)
        assert np.isnan(d.depth_mm(1)).all() and list(d.frame_id) == [9, 0]


def test_queue_overflow_counted_and_rows_kept(tmp_path):
    gate = threading.Event()
    entered = threading.Event()

    def before_write(t):
        entered.set()
        assert gate.wait(30), "test never opened the gate"

    w = writer(tmp_path, queue_size=2, before_write=before_write)
    w.start()
    assert w.submit(trig(0), frames(0))
    assert entered.wait(10)  # writer holds trigger 0 inside before_write
    assert w.submit(trig(1), frames(1)) and w.submit(trig(2), frames(2))  # fills the queue
    t0 = time.monotonic()
    assert not w.submit(trig(3), frames(3))  # full: refused at once
    assert not w.submit(trig(4), frames(4))
    assert time.monotonic() - t0 < 1.0
    assert w.stats()["dropped"] == 2
    gate.set()
    assert w.wait_committed(3, 10)
    assert w.submit(trig(5), frames(5))
    path = w.close()
    with open_session(path) as r:
        assert list(r.triggers["index"]) == [0, 1, 2, 3, 4, 5]  # dropped triggers keep their row
        assert list(r.triggers["dropped"]) == [0, 0, 0, 1, 1, 0]
        assert r.rig("rig0").status_names[3:5] == ["dropped", "dropped"]
        np.testing.assert_array_equal(r.rig("rig2").colour(5), colour_of(5, 2))
        assert r.status["dropped"] == 2
        drops = [e for e in r.event_list() if "dropped" in e["message"]]
        assert len(drops) == 2 and "trigger 3" in drops[0]["message"]
        assert r.telemetry["dropped_total"][-1] == 2


def test_event_buffer_overflow_counted(tmp_path):
    gate = threading.Event()
    entered = threading.Event()

    def before_write(t):
        entered.set()
        assert gate.wait(30)

    w = writer(tmp_path, event_buffer=3, before_write=before_write)
    w.start()
    w.submit(trig(0), frames(0))
    assert entered.wait(10)
    results = [w.event("info", "test", f"e{n}") for n in range(5)]
    assert results == [True, True, True, False, False]
    gate.set()
    path = w.close()
    with open_session(path) as r:
        assert [e["message"] for e in r.event_list()] == ["e0", "e1", "e2"]
        assert r.status["events_lost"] == 2


def test_second_writer_same_session_refused(tmp_path):
    w = writer(tmp_path, session_id="20261213T130501Z_R12")
    w.start()
    w2 = writer(tmp_path, session_id="20261213T130501Z_R12")
    with pytest.raises(SessionError, match=r"already being written by pid \d+"):
        w2.start()
    path = w.close()
    with pytest.raises(SessionError, match="already exists"):
        writer(tmp_path, session_id="20261213T130501Z_R12").start()
    assert path.exists()


def test_session_ids_unique(tmp_path):
    ws = [writer(tmp_path) for _ in range(3)]
    for w in ws:
        w.start()
    ids = {w.session_id for w in ws}
    assert len(ids) == 3
    for w in ws:
        w.close()


def test_disk_floor_at_start(tmp_path):
    w = writer(tmp_path, min_free_mb=500, free_bytes=lambda d: 100_000_000)
    with pytest.raises(SessionError) as ei:
        w.start()
    msg = str(ei.value)
    assert str(tmp_path) in msg and "100 MB free" in msg and "500 MB" in msg
    assert not list(tmp_path.iterdir())


def test_disk_floor_while_running(tmp_path):
    free = {"mb": 1000}
    w = writer(tmp_path, min_free_mb=500, disk_check_every=1, free_bytes=lambda d: free["mb"] * 1_000_000)
    w.start()
    for i in range(3):
        assert w.submit(trig(i), frames(i))
    assert w.wait_committed(3, 10)
    free["mb"] = 400  # the disk "fills"
    w.submit(trig(3), frames(3))
    assert w._done.wait(10)
    assert w.stopped_reason == "disk-low"
    assert not w.submit(trig(4), frames(4))
    path = w.close()
    assert path.name.endswith(".h5") and path.exists()
    with h5py.File(path, "r") as f:  # a valid, closed file
        assert f.attrs["stopped_reason"].rstrip(b"\0") == b"disk-low"
    with open_session(path) as r:
        assert r.n_triggers == 3 and r.info.stopped_reason == "disk-low"
        msgs = [e["message"] for e in r.event_list()]
        assert any("disk low: 400 MB free < floor 500 MB" in m for m in msgs)
        assert r.status["dropped"] == 1


def test_unknown_rig_rejected(tmp_path):
    w = writer(tmp_path)
    w.start()
    with pytest.raises(ValueError, match="unknown rig 'rig9'"):
        w.submit(trig(0), {"rig9": RigFrame()})
    w.close()


def test_flush_every_and_fsync(tmp_path):
    commits = []
    gate = threading.Event()
    w = writer(tmp_path, flush_every=3, fsync_every=3, on_commit=commits.append,
               before_write=lambda t: gate.wait(30))
    w.start()
    for i in range(6):
        assert w.submit(trig(i), frames(i))
    gate.set()  # everything is queued: the writer now runs without idle commits
    assert w.wait_committed(6, 10)
    path = w.close()
    assert commits[:2] == [3, 6] and set(commits) == {3, 6}
    with open_session(path) as r:
        assert r.n_triggers == 6


def test_rig_frame_from_driver_frames(tmp_path):
    from drivers.frames import ColourFrame, ToFFrame

    from rigd.session import rig_frame

    d, a, h = tof_of(0, 0)
    full = rig_frame(ColourFrame(colour_of(0, 0), t_host_ns=10), ToFFrame(d, a, h, t_host_ns=12), flash_fired=True)
    only_tof = rig_frame(None, ToFFrame(d, a, h, t_host_ns=7))
    assert (full.status, full.t_ns, only_tof.status, only_tof.t_ns) == ("ok", 12, "missing", 7)
    w = writer(tmp_path)
    w.start()
    w.submit(trig(0), {"rig0": full, "rig1": only_tof})
    path = w.close()
    with open_session(path) as r:
        np.testing.assert_array_equal(r.rig("rig0").colour(0), colour_of(0, 0))
        np.testing.assert_array_equal(r.rig("rig1").tof_amplitude(0), a)
        assert not r.rig("rig1").colour(0).any() and r.rig("rig1").status_names == ["missing"]
        assert bool(r.rig("rig0").flash_fired[0])


def test_writer_error_is_kept_and_file_recoverable(tmp_path, cli):
    def before_write(t):
        if t.index == 2:
            raise OSError(5, "Input/output error")

    w = writer(tmp_path, before_write=before_write)
    partial = w.start()
    for i in range(2):
        w.submit(trig(i), frames(i))
    assert w.wait_committed(2, 10)
    w.submit(trig(2), frames(2))
    assert w._done.wait(10)
    assert w.stopped_reason == "write-error" and isinstance(w.error, OSError)
    assert not w.submit(trig(3), frames(3))
    assert w.close() == partial and partial.exists()  # not renamed: not a complete session
    res = cli("session", "recover", str(partial))
    assert res.returncode == 0 and "recovered 2 intact triggers" in res.stdout, res.stderr
    with open_session(tmp_path / f"{w.session_id}.h5") as r:
        np.testing.assert_array_equal(r.rig("rig3").colour(1), colour_of(1, 3))


def test_long_utf8_text_cut_at_character_boundary(tmp_path):
    from rigd.session.layout import MESSAGE_LEN, fixed_bytes

    msg = "é" * 200  # 400 bytes of UTF-8
    cut = fixed_bytes(msg, MESSAGE_LEN)
    assert len(cut) <= MESSAGE_LEN and cut.decode("utf-8") == "é" * (MESSAGE_LEN // 2)
    w = writer(tmp_path)
    w.start()
    w.event("error", "rig0.colour", msg)
    path = w.close()
    with open_session(path) as r:
        assert r.event_list()[0]["message"] == "é" * (MESSAGE_LEN // 2)
