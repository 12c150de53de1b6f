"""Record mode and fixture replay: the replayed controller yields the recorded events, on time."""

import json
from pathlib import Path

import pytest

from drivers.clock import VirtualClock
from drivers.errors import DeviceRefused, ProtocolError
from drivers.trigger import TriggerController
from drivers.trigger import protocol as P
from drivers.trigger.fake import FakeController, Faults
from drivers.trigger.record import Replay, load, record_session

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "trigger"
DIST = FIXTURES / "dist_500mm_s_5s.jsonl"
TIME = FIXTURES / "time_50ms_flash2_fail.jsonl"


def recorded(path):
    """Parse the fixture independently of Replay: the armed TRIGs (after ARM) and the FIRE's TRIG."""
    lines = [json.loads(x) for x in path.read_text().splitlines()[1:]]
    arm_i = next(i for i, r in enumerate(lines) if r["dir"] == "h2d" and " ARM " in r["line"])
    arm_t = lines[arm_i + 1]["t_ns"]  # the ARM's reply
    armed, fired = [], []
    for i, r in enumerate(lines):
        if r["dir"] == "d2h" and " TRIG " in r["line"]:
            m = P.parse_controller_line(r["line"].encode())
            (armed if i > arm_i else fired).append((m, r["t_ns"] - arm_t))
    return armed, fired


@pytest.mark.parametrize("path", [DIST, TIME], ids=["dist", "time"])
def test_replay_gives_the_recorded_events(path):
    armed, fired = recorded(path)
    assert len(armed) >= 15 and len(fired) == 1
    clock = VirtualClock()
    with FakeController(clock=clock, fixture=path) as fake, TriggerController(fake.port_path) as ctl:
        ident = ctl.identity()
        assert ident.model == "RTC-4-FAKE"
        ctl.position()
        for ch in range(4):
            ctl.set_flash(ch, 500)
        ev = ctl.fire()
        assert (ev.seq, ev.t_us, ev.ticks, ev.flashes) == (fired[0][0].trig_seq, fired[0][0].t_us, fired[0][0].ticks,
                                                            fired[0][0].flashes())
        note = load(path)[0]["note"]
        if note.startswith("dist"):
            ctl.set_distance_mode(200)
        else:
            ctl.set_time_mode(50_000)
        ctl.arm()
        t_arm_ns = clock.monotonic_ns()
        # Half way through the recording only the first half of the events have appeared.
        half_ns = armed[len(armed) // 2][1]
        clock.advance(half_ns)
        ctl.ping()  # answered live; orders the due events before its reply
        first = []
        while (e := ctl.next_event(0)) is not None:
            first.append(e)
        assert len(first) == sum(1 for _, t in armed if t // 1000 <= (clock.monotonic_ns() - t_arm_ns) // 1000)
        clock.advance(armed[-1][1] + 1_000_000)
        rest = [ctl.next_event(2.0) for _ in range(len(armed) - len(first))]
        got = first + rest
        assert [(e.seq, e.t_us, e.ticks, e.flashes) for e in got] == [
            (m.trig_seq, m.t_us, m.ticks, m.flashes()) for m, _ in armed]
        ctl.disarm()
        ctl.position()
        with pytest.raises(DeviceRefused):  # not in the recording
            ctl.set_time_mode(12_345)
    if path is TIME:
        assert all(e.flashes == (True, True, False, True) for e in got)


def test_record_then_replay_roundtrip(tmp_path):
    out = tmp_path / "rec.jsonl"
    with FakeController(400, 4.0, faults=Faults(flash_fail={1})) as fake:
        n = record_session(fake.port_path, out, mode="time", interval=20_000, duration_s=0.25, source="fake")
        truth = [e for e in fake.sent_events]
    assert n >= 3
    header, recs = load(out)
    assert header["format"] == "rigd-trigger-log" and {r.dir for r in recs} == {"h2d", "d2h"}
    rp = Replay(header, recs)
    assert [(m.trig_seq, m.t_us, m.ticks, m.flash_mask) for m in rp.trig_events()] == [
        (e.trig_seq, e.t_us, e.ticks, e.flash_mask) for e in truth[1:]]  # truth[0] is the FIRE
    assert n <= len(truth) - 1  # seen during the scan; the rest arrived before DISARM's reply


def test_bad_fixture_is_a_clear_protocol_error(tmp_path):
    p = tmp_path / "bad.jsonl"
    p.write_text('{"format": "rigd-trigger-log", "version": 1}\n{"t_ns": "x", "dir": "d2h"}\n')
    with pytest.raises(ProtocolError, match=r"bad\.jsonl:2"):
        load(p)
    p.write_text('{"format": "other"}\n')
    with pytest.raises(ProtocolError, match="not a rigd-trigger-log"):
        load(p)
