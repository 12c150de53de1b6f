"""End to end: the daemon over its control socket, real drivers over real transports to the fakes.

Every wait is on the daemon's status or the file, with a timeout; nothing sleeps to synchronise.
"""

import threading
import time

import numpy as np
import pytest

from daemon_trolley import TICKS_PER_MM, build, wait_until
from drivers import tagging
from rigd.daemon.client import Client, ClientError
from rigd.session import open_session

RIGS = ["rig0", "rig1", "rig2", "rig3"]


@pytest.fixture
def make(tmp_path):
    made = []

    def _make(daemon_kw=None, **trolley_kw):
        tr = build(tmp_path, **trolley_kw)
        kw = {"qr": False, **(daemon_kw or {})}  # the QR worker process only where a test looks at plants
        d = tr.daemon(**kw)
        made.append((tr, d))
        d.start()
        return tr, d, Client(tr.cfg.control.socket, timeout_s=30)

    yield _make
    for tr, d in made:
        d.stop(timeout_s=20)
        tr.stop()


def _status(c):
    return c.call("status")


def test_scan_records_every_trigger_on_every_rig(make):
    # 0.2 s leaves each camera's grab thread headroom when the test machine is shared (at 0.1 s a
    # loaded machine's grab threads fell behind their 4-deep queues and frames went missing).
    tr, d, c = make(daemon_kw={"qr": True}, depthcam=True, interval_s=0.2, frame_deadline_s=3.0)
    started = c.call("scan.start", row="R12", operator="ana", note="e2e")
    assert started["row"] == "R12" and started["session"].endswith(".h5.partial")
    wait_until(lambda: _status(c)["triggers"] >= 8, 30, "8 triggers")
    done = c.call("scan.stop")
    n = done["triggers"]
    assert n >= 8 and done["written"] == n and done["dropped"] == 0
    assert _status(c)["state"] == "idle"

    with open_session(done["session"]) as s:
        assert s.info.row_id == "R12" and s.info.operator == "ana" and s.info.trigger_mode == "time"
        assert s.n_triggers == n
        trig = s.triggers
        assert list(trig["index"]) == list(range(n))
        assert np.all(np.diff(trig["t_monotonic_ns"]) > 0) and np.all(np.diff(trig["t_utc_ns"]) > 0)
        # Time mode at 0.2 s: host trigger times sit on the grid (within scheduling noise).
        assert abs(np.median(np.diff(trig["t_monotonic_ns"])) / 1e6 - 200) < 15
        # Positions against the fake controller's encoder truth, trigger by trigger.
        truth = tr.controller.sent_events
        assert len(truth) == n
        for row, ev in zip(trig, truth):
            assert row["controller_t_us"] == ev.t_us and row["ticks"] == ev.ticks
            assert row["ticks"] == tr.controller.ticks_at_us(ev.t_us)
            assert row["position_mm"] == pytest.approx(ev.ticks / TICKS_PER_MM)
        assert trig["position_mm"][-1] > trig["position_mm"][0]  # the trolley moved (500 mm/s)
        for r, name in enumerate(RIGS):
            rig = s.rig(name)
            assert set(rig.status_names) <= {"ok", "late"}
            assert np.all(rig.flash_fired)
            for i in range(n):
                # The trigger index each fake stamped into its frame is the trigger it was filed under.
                assert tagging.decode_u8(rig.colour(i)) == (i, r), (name, i)
                assert tagging.decode_tof(rig.tof_amplitude(i)) == (i, r), (name, i)
        ev = {e["source"]: e["message"] for e in s.event_list() if e["message"].startswith("identity:")}
        assert "RTC-4-FAKE" in ev["controller"] and "O3D201" in ev["rig3.tof"] and "depthcam" in ev
        assert set(s.depthcam.status) <= {0, 1}  # ok / late
        assert len(s.depthcam.frame_id) == n


def test_distance_mode_positions_follow_encoder(make):
    tr, d, c = make(mode="distance", interval_mm=25.0, speed_mm_s=125.0, frame_deadline_s=3.0)  # 0.2 s apart
    c.call("scan.start", row="R3")
    wait_until(lambda: _status(c)["triggers"] >= 6, 30, "6 distance triggers")
    done = c.call("scan.stop")
    with open_session(done["session"]) as s:
        trig = s.triggers
        assert s.info.trigger_mode == "distance" and len(trig) == done["triggers"] >= 6
        # The controller fired every 25 mm x 4 ticks/mm = 100 ticks: exact encoder spacing.
        assert set(np.diff(trig["ticks"])) == {100}
        assert np.allclose(np.diff(trig["position_mm"]), 25.0)
        sent = tr.controller.sent_events[: len(trig)]
        assert [e.ticks for e in sent] == list(trig["ticks"])
        for r, name in enumerate(RIGS):
            for i in range(len(trig)):
                assert tagging.decode_tof(s.rig(name).tof_amplitude(i)) == (i, r)


def test_time_mode_on_the_controllers_timer(make):
    tr, d, c = make(interval_s=0.2, time_clock="controller", frame_deadline_s=3.0)
    c.call("scan.start", row="R2")
    wait_until(lambda: _status(c)["triggers"] >= 6, 30, "6 controller-timed triggers")
    done = c.call("scan.stop")
    with open_session(done["session"]) as s:
        trig = s.triggers
        assert s.info.trigger_mode == "time" and len(trig) == done["triggers"]
        assert set(np.diff(trig["controller_t_us"])) == {200_000}  # the controller's timer: µs-exact
        assert np.all(trig["late_ms"] == 0)
        sent = tr.controller.sent_events[: len(trig)]
        assert [e.ticks for e in sent] == list(trig["ticks"])
        for r, name in enumerate(RIGS):
            assert [tagging.decode_tof(s.rig(name).tof_amplitude(i)) for i in range(len(trig))] == \
                [(i, r) for i in range(len(trig))]


def test_tof_camera_and_depth_camera_drop_out_and_come_back(make):
    tr, d, c = make(depthcam=True, interval_s=0.2, frame_deadline_s=2.0)
    c.call("scan.start", row="R5")
    wait_until(lambda: _status(c)["triggers"] >= 3, 30, "3 triggers")
    tr.tofs[2].stop()  # camera off the network: connection reset, port closed
    tr.depth.unplug()  # USB cable pulled
    for role in ("rig2.tof", "depthcam"):
        wait_until(lambda: _status(c)["devices"][role]["frames"]["missing"] >= 2, 30, f"{role} missing frames")
    st = _status(c)
    assert st["state"] == "scanning"
    assert st["devices"]["rig2.tof"]["state"] == "reconnecting"
    tr.tofs[2].start()  # back on the same ports
    tr.depth.replug()
    for role in ("rig2.tof", "depthcam"):
        wait_until(lambda: _status(c)["devices"][role]["reconnects"] >= 1, 30, f"{role} reconnect")
        ok_then = _status(c)["devices"][role]["frames"]["ok"]
        wait_until(lambda: _status(c)["devices"][role]["frames"]["ok"] >= ok_then + 2, 30, f"{role} ok again")
    done = c.call("scan.stop")
    with open_session(done["session"]) as s:
        st2 = s.rig("rig2").status_names
        first_missing = st2.index("missing")
        assert "ok" in st2[:first_missing] and "ok" in st2[first_missing:]  # ok, then missing, then ok again
        assert set(s.rig("rig0").status_names) <= {"ok", "late"}  # the scan went on for everyone else
        assert list(s.triggers["index"]) == list(range(done["triggers"]))
        msgs = [e["message"] for e in s.event_list() if e["source"] == "rig2.tof"]
        assert any("missing" in m or "Disconnected" in m or "reconnecting" in m for m in msgs)
        assert any(m.startswith("reconnected") for m in msgs)
        dst = [int(x) for x in s.depthcam.status]  # 0 ok, 2 missing
        first = dst.index(2)
        assert 0 in dst[:first] and 0 in dst[first:]
        assert any(e["source"] == "depthcam" and e["message"].startswith("reconnected") for e in s.event_list())


@pytest.mark.parametrize("mode", ["time", "distance"])
def test_controller_stall_faults_without_hanging(make, mode):
    tr, d, c = make(mode=mode, interval_s=0.05, interval_mm=12.5, frame_deadline_s=0.5)
    tr.controller.faults.stall_after_events = 4  # then it stops answering (until the knob is cleared)
    c.call("scan.start", row="R7")
    wait_until(lambda: _status(c)["state"] == "fault", 30, "fault state")
    st = _status(c)
    assert "controller not answering" in st["reason"]
    assert st["last_scan"]["triggers"] == 4 and st["last_scan"]["session"].endswith(".h5")
    with open_session(st["last_scan"]["session"]) as s:
        assert s.n_triggers == 4
        assert any(e["source"] == "controller" and e["level"] == "error" for e in s.event_list())
    # From fault, scan start re-checks the devices: still stalled -> refused, still fault.
    with pytest.raises(ClientError, match="controller"):
        c.call("scan.start", row="R7b")
    assert _status(c)["state"] == "fault"
    tr.controller.faults.stall_after_events = None
    c.call("scan.start", row="R7c")
    wait_until(lambda: _status(c)["triggers"] >= 2, 30, "triggers after recovery")
    assert c.call("scan.stop")["triggers"] >= 2


def test_slow_writer_overflows_queue_but_trigger_loop_keeps_schedule(make):
    slow = threading.Event()

    def before_write(trig):
        if slow.is_set():
            time.sleep(0.25)  # fault injection: a disk that takes 250 ms per trigger

    tr, d, c = make(daemon_kw={"writer_kwargs": {"before_write": before_write}}, interval_s=0.05,
                    frame_deadline_s=0.5, queue_size=2)
    slow.set()
    c.call("scan.start", row="R9")
    wait_until(lambda: _status(c)["dropped"] >= 5, 30, "writer drops")
    st = _status(c)
    t0, n0 = time.monotonic(), st["triggers"]
    wait_until(lambda: _status(c)["triggers"] >= n0 + 10, 30, "10 more triggers")
    elapsed = time.monotonic() - t0
    jit = c.call("jitter")
    slow.clear()
    done = c.call("scan.stop")
    # The trigger loop did not slow down with the writer: ~20 Hz while the writer managed ~4 Hz.
    assert elapsed < 10 * 0.05 * 3
    assert jit["trigger_interval_ms"]["p50"] == pytest.approx(50, abs=10)
    with open_session(done["session"]) as s:
        trig = s.triggers
        assert len(trig) == done["triggers"]  # dropped triggers keep their record row (dropped = 1)
        assert int(trig["dropped"].sum()) == done["dropped"] >= 5
        assert s.status["dropped"] == done["dropped"]
        assert any("dropped" in e["message"] for e in s.event_list())


def test_disk_full_stops_scan_with_closed_valid_file(make):
    full = threading.Event()
    tr, d, c = make(daemon_kw={"free_bytes": lambda p: 0 if full.is_set() else 10**12,
                               "writer_kwargs": {"disk_check_every": 1}},
                    interval_s=0.05, frame_deadline_s=0.5)
    c.call("scan.start", row="R10")
    wait_until(lambda: _status(c)["writer"]["committed"] >= 3, 30, "3 triggers in the file")
    full.set()
    wait_until(lambda: _status(c)["state"] in ("fault", "idle"), 30, "scan stopped on a full disk")
    st = _status(c)
    assert "disk" in st["reason"] and st["last_scan"]["session"].endswith(".h5")
    with open_session(st["last_scan"]["session"]) as s:
        assert s.info.stopped_reason == "disk-low" and s.info.stopped_utc
        assert s.n_triggers >= 3
        assert any("disk low" in e["message"] for e in s.event_list())
    with pytest.raises(ClientError, match="MB free"):
        c.call("scan.start", row="R11")  # refused while the disk is still full


def test_second_start_refused_and_bad_row(make):
    tr, d, c = make(interval_s=0.1)
    c.call("scan.start", row="R1")
    with pytest.raises(ClientError) as e:
        c.call("scan.start", row="R2")
    assert "already running (row R1)" in str(e.value) and e.value.code == "illegal_state"
    with pytest.raises(ClientError, match="not paused"):
        c.call("scan.resume")
    assert c.call("scan.pause")["state"] == "paused"
    n = _status(c)["triggers"]
    assert c.call("scan.resume")["state"] == "scanning"
    wait_until(lambda: _status(c)["triggers"] > n, 30, "triggers after resume")
    c.call("scan.stop")
    with pytest.raises(ClientError, match="no scan is running"):
        c.call("scan.stop")
    with pytest.raises(ClientError, match="row: 'R 1; rm -rf' is not a row id") as e:
        c.call("scan.start", row="R 1; rm -rf")
    assert e.value.exit_code == 2  # bad input


def test_slow_camera_frames_late_and_flash_failure_recorded(make):
    from drivers.o3d201.fake import Faults

    tr, d, c = make(interval_s=0.5, frame_deadline_s=0.3)
    tr.tofs[1].faults = Faults(slow_s=0.2)  # trigger call + image answer: ~0.4 s > 0.3 s, < 0.6 s grace
    tr.controller.faults.flash_fail = {2}  # rig2's flash channel senses no current
    c.call("scan.start", row="R4")
    wait_until(lambda: _status(c)["devices"]["rig1.tof"]["frames"]["late"] >= 2, 30, "late rig1.tof frames")
    st = _status(c)
    assert st["rigs"]["rig2"]["flash_missed"] >= 2 and st["rigs"]["rig1"]["flash_missed"] == 0
    assert st["rigs"]["rig1"]["late"] >= 2
    done = c.call("scan.stop")
    with open_session(done["session"]) as s:
        st = s.rig("rig1").status_names
        late = [i for i, x in enumerate(st) if x == "late"]
        assert len(late) >= 2
        for i in late:  # a late frame keeps its data, and it is the frame of that trigger
            assert tagging.decode_tof(s.rig("rig1").tof_amplitude(i)) == (i, 1)
        assert any(e["source"] == "rig1.tof" and "late" in e["message"] for e in s.event_list())
        assert set(s.rig("rig0").status_names) <= {"ok", "late"}
        # Flash confirmation per rig, from the controller's per-channel report.
        assert not s.rig("rig2").flash_fired.any()
        assert s.rig("rig0").flash_fired.all() and s.rig("rig3").flash_fired.all()
        assert any(e["source"] == "rig2" and "flash channel 2" in e["message"] for e in s.event_list())


def test_qr_labels_become_plants_in_the_session(make):
    from rigd.qr.synth import LabelScene, render

    labels = {t: render(LabelScene(text=t, distance_cm=70.0, seed=k))[0] for k, t in enumerate(["P-001", "P-002"])}
    tr, d, c = make(daemon_kw={"qr": True}, interval_s=0.25, frame_deadline_s=1.0)
    tr.colours[0].source = lambda i: labels["P-001" if i < 4 else "P-002"]  # rig0 sees pot 1, then pot 2
    c.call("scan.start", row="R8")
    wait_until(lambda: _status(c)["triggers"] >= 8 and _status(c)["plants_seen"] >= 2, 60, "two plants")
    # Decoding skips frames when it falls behind (a loaded machine): each skipped frame may delay
    # the second plant's first sighting by one trigger; the counts say how many there were.
    qr = _status(c)["qr"]
    done = c.call("scan.stop")
    n = done["triggers"]
    assert done["plants"] == 2
    with open_session(done["session"]) as s:
        rows = {bytes(x["plant_id"]).rstrip(b"\0").decode(): x for x in s.plants}
        assert set(rows) == {"P-001", "P-002"}
        a, b = rows["P-001"], rows["P-002"]
        assert int(a["first_trigger"]) == 0 and int(a["last_trigger"]) + 1 == int(b["first_trigger"])
        # At most one frame missed by the decoder itself, beyond those skipped while it was busy.
        assert 4 <= int(b["first_trigger"]) <= 5 + qr["skipped"] and int(b["last_trigger"]) == n - 1
        assert int(a["decode_count"]) >= 1 and int(b["decode_count"]) >= 1
        assert int(a["decode_count"]) + int(b["decode_count"]) >= qr["done"] - 1  # every decoded frame read its label
