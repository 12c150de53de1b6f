"""The real daemon on the fake trolley across a 15 s idle gap (issue 14, item 3), and the calibration
id every session carries (item 14).

The four fake O3D201s and their drivers share a virtual clock: the cameras drop a synchronous
request after 10 s and a silent heartbeat client after 10 s, as the real ones do; 15 s of
camera time pass between two scans in well under a second of real time.
"""

import json

from daemon_trolley import build

from drivers.clock import VirtualClock
from rigd.daemon.client import Client
from rigd.daemon.state import State
from rigd.session import open_session

S = 1_000_000_000


def _scan(d, c, row, n):
    c.call("scan.start", row=row, max_triggers=n)
    assert d.sm.wait_for({State.IDLE}, 30)
    return d.status()["last_scan"]


def test_first_trigger_of_a_row_after_15_s_idle_is_ok_on_every_camera(tmp_path):
    clock = VirtualClock(start_ns=1000 * S)
    tr = build(tmp_path, mode="time", interval_s=0.1, frame_deadline_s=1.0)
    cams = []

    def factory(spec):
        dev = tr.factory(spec)
        if spec.kind == "tof":
            dev.clock = clock
            cams.append(dev)
        return dev

    for f in tr.tofs:
        f.clock, f.heartbeat_timeout_s, f.sync_wait_s = clock, 10.0, 10.0
    from rigd.daemon.service import Daemon

    d = Daemon(tr.cfg, device_factory=factory, qr=False)
    d.start()
    try:
        c = Client(tr.cfg.control.socket, timeout_s=30)
        first = _scan(d, c, "IDLE1", 3)
        assert len(cams) == 4
        # 15 s of camera time, in steps; each heartbeat the drivers owe reaches its camera first
        for step in range(30):
            before = [f.heartbeats for f in tr.tofs]
            clock.advance(S // 2)
            if (step + 1) % 10 == 0:  # every 5 s of camera time
                for f, b in zip(tr.tofs, before):
                    assert f.wait_heartbeats(b + 1, 10.0)
        for f in tr.tofs:  # every camera gave up on the request posted after the last trigger
            with f._cond:
                assert f._cond.wait_for(lambda f=f: f.sync_expired >= 1, 10.0)
            assert not f.client_dropped.is_set()
        second = _scan(d, c, "IDLE2", 3)
        for last in (first, second):
            with open_session(last["session"]) as r:
                # what status reported is what the file holds
                assert r.n_triggers == last["triggers"] == 3
                for name in r.rigs:
                    counts = r.rig(name).counts()
                    assert counts["ok"] == 3 and counts["missing"] == 0, (name, counts, r.event_list()[-5:])
        assert sum(cam.reposts for cam in cams) >= 4  # each camera's stale request was replaced
    finally:
        d.stop()
        tr.stop()


def test_session_carries_the_calibration_id_and_date(tmp_path, cli):
    from calibration.calib import load_calibration

    tr = build(tmp_path, mode="time", interval_s=0.1)
    tr.cfg.calibration = tr.calibration = _truth_calibration(tr, tmp_path)
    d = tr.daemon(qr=False)
    d.start()
    try:
        last = _scan(d, Client(tr.cfg.control.socket, timeout_s=30), "CALID", 2)
    finally:
        d.stop()
        tr.stop()
    cal = load_calibration(tr.cfg.calibration)
    with open_session(last["session"]) as r:
        attrs = r.file["calibration"].attrs
        assert attrs["id"] == cal.id and len(cal.id) == 16
        assert attrs["date"] == cal.provenance.created_utc
    info = cli("session", "info", last["session"], "--json")
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["calibration"] == cal.id


def _truth_calibration(tr, tmp_path):
    from rigd.demo.trolley import truth_calibration
    from rigd.sim.params import TrolleyParams

    return truth_calibration(TrolleyParams()).save(tmp_path / "calibration.json")
