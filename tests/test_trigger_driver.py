"""The real TriggerController over a pty against the fake: identify, modes, events vs the encoder truth."""

import pytest

from drivers.clock import VirtualClock
from drivers.trigger import TriggerController
from drivers.trigger.fake import BOOT_US, FakeController, Faults, Trolley

SPEED_MM_S = 500.0
TICKS_PER_MM = 4.0
RATE_PER_US = SPEED_MM_S * TICKS_PER_MM / 1e6  # ticks per µs from speed × ticks_per_mm


@pytest.fixture
def rig():
    clock = VirtualClock()
    fake = FakeController(SPEED_MM_S, TICKS_PER_MM, clock=clock, faults=Faults())
    fake.start()
    ctl = TriggerController(fake.port_path, timeout_s=2.0)
    ctl.open()
    yield clock, fake, ctl
    ctl.close()
    fake.stop()


def drain(ctl):
    """All events the fake emitted up to now: a PING round trip orders them before its reply."""
    ctl.ping()
    out = []
    while (ev := ctl.next_event(0)) is not None:
        out.append(ev)
    return out


def test_identify(rig):
    _, fake, ctl = rig
    ident = ctl.identity()
    assert (ident.kind, ident.model, ident.serial) == ("trigger", fake.identity.model, "FAKE0001")
    assert ident.extra["ticks_per_mm"] == TICKS_PER_MM and ident.extra["flashes"] == 4
    assert ctl.counters["garbled"] == 0


def test_position_follows_speed_times_time(rig):
    clock, _, ctl = rig
    assert ctl.position() == 0
    clock.advance(1_234_567_000)  # 1.234567 s
    assert ctl.position() == int(1_234_567 * RATE_PER_US)
    assert ctl.ping() == BOOT_US + 1_234_567


def test_distance_mode_events_every_n_ticks(rig):
    clock, fake, ctl = rig
    n = 200  # 5 cm at 4 ticks/mm
    clock.advance(250_000_000)
    t_start_us = ctl.ping() - 250_000  # controller clock when the trolley started rolling
    ctl.set_distance_mode(n)
    ticks_arm = ctl.position()
    assert ticks_arm == 500
    ctl.arm()
    events = []
    for _ in range(4):  # advance in steps; events appear exactly when their tick is reached
        clock.advance(260_000_000)
        events += drain(ctl)
    elapsed_us = 250_000 + 4 * 260_000
    expected_count = (int(elapsed_us * RATE_PER_US) - ticks_arm) // n
    assert len(events) == expected_count == 10
    for k, ev in enumerate(events, start=1):
        assert ev.seq == k - 1
        assert ev.ticks == ticks_arm + k * n
        assert abs(ev.t_us - (t_start_us + ev.ticks / RATE_PER_US)) <= 1
        assert ev.flashes == (True,) * 4
    assert [(e.seq, e.t_us, e.ticks) for e in events] == [(e.trig_seq, e.t_us, e.ticks) for e in fake.sent_events]
    assert ctl.counters["trig_gaps"] == 0 and ctl.counters["line_gaps"] == 0
    ctl.disarm()
    clock.advance(1_000_000_000)
    assert drain(ctl) == []


def test_time_mode_intervals_on_virtual_clock(rig):
    clock, _, ctl = rig
    clock.advance(100_000_000)
    interval = 40_000
    ctl.set_time_mode(interval)
    t_arm = ctl.ping()
    ctl.arm()
    clock.advance(500_000_000)
    events = drain(ctl)
    assert len(events) == 500_000 // interval
    for k, ev in enumerate(events, start=1):
        assert ev.t_us == t_arm + k * interval
        assert ev.ticks == int((ev.t_us - BOOT_US) * RATE_PER_US)


def test_fire_returns_its_event_and_not_in_queue(rig):
    clock, fake, ctl = rig
    clock.advance(300_000_000)
    ev = ctl.fire()
    assert ev.seq == 0 and ev.t_us == BOOT_US + 300_000 and ev.ticks == int(300_000 * RATE_PER_US)
    assert ev.t_host_ns > 0
    assert drain(ctl) == []
    assert ctl.fire().seq == 1 == fake.sent_events[-1].trig_seq


def test_flash_failure_knob_and_disabled_flash(rig):
    _, fake, ctl = rig
    fake.faults.flash_fail = {2}
    assert ctl.fire().flashes == (True, True, False, True)
    ctl.set_flash(0, 0)  # pulse 0 disables channel 0
    assert ctl.fire().flashes == (False, True, False, True)
    ctl.set_flash(0, 800)
    assert fake.pulse_us[0] == 800
    fake.faults.flash_fail = set()
    assert ctl.fire().flashes == (True,) * 4


def test_arm_without_mode_and_mode_while_armed_are_refused(rig):
    from drivers.errors import DeviceRefused

    _, _, ctl = rig
    with pytest.raises(DeviceRefused) as ei:
        ctl.arm()
    assert ei.value.code == 5
    ctl.set_time_mode(10_000)
    ctl.arm()
    with pytest.raises(DeviceRefused):
        ctl.set_distance_mode(10)
    ctl.disarm()
    ctl.set_distance_mode(10)
    ctl.reset()
    assert ctl.fire().seq == 0  # RESET zeroes the trigger counter


def test_host_side_validation_names_the_field(rig):
    _, _, ctl = rig
    with pytest.raises(ValueError, match="interval_us"):
        ctl.set_time_mode(10)
    with pytest.raises(ValueError, match="channel"):
        ctl.set_flash(4, 100)
    with pytest.raises(ValueError, match="interval_ticks"):
        ctl.configure(mode="distance", interval_ticks=0)


def test_trolley_truth_with_stops_and_jitter():
    tr = Trolley(500, 4.0, jitter=0.3, stops=((0.5, 0.2),), seed=3)
    assert tr.ticks_at(520_000) == tr.ticks_at(690_000)  # standing still during the stop
    for k in (1, 77, 1000, 2500, 4000):
        t = tr.time_of_tick(k)
        assert tr.ticks_at(t) >= k > tr.ticks_at(t - 1)
    # Average speed over 1 s without stops stays near nominal (jitter is zero-mean).
    assert abs(Trolley(500, 4.0, jitter=0.3, seed=1).ticks_at(1_000_000) - 2000) < 150


def test_distance_mode_with_stops_matches_fake_truth():
    clock = VirtualClock()
    with FakeController(SPEED_MM_S, TICKS_PER_MM, clock=clock, jitter=0.2, stops=((0.3, 0.4),), seed=7) as fake:
        with TriggerController(fake.port_path, timeout_s=2.0) as ctl:
            ctl.set_distance_mode(100)
            ctl.arm()
            clock.advance(1_500_000_000)
            events = drain(ctl)
    assert len(events) == fake.trolley.ticks_at(1_500_000) // 100
    for k, ev in enumerate(events, start=1):
        assert ev.ticks == 100 * k
        assert ev.t_us == BOOT_US + fake.trolley.time_of_tick(100 * k)
        assert fake.trolley.ticks_at(ev.t_us - BOOT_US - 1) < ev.ticks
    gaps = [b.t_us - a.t_us for a, b in zip(events, events[1:], strict=False)]
    assert max(gaps) > 400_000  # the 0.4 s stop shows in the trigger times


def test_overrun_skips_triggers_and_reports_it(rig):
    from drivers.trigger import protocol as P

    clock, _, ctl = rig
    for ch in range(4):
        ctl.set_flash(ch, 1500)  # longer than the 1 ms interval: every other trigger collides
    ctl.set_time_mode(1000)
    t_arm = ctl.ping()
    ctl.arm()
    clock.advance(10_000_000)
    events = drain(ctl)
    # Trigger k is due at t_arm + 1000·k; k=1 fires, k=2 falls inside its 1.5 ms pulses, k=3 fires, …
    assert [e.t_us - t_arm for e in events] == [1000 * k for k in range(1, 11, 2)]
    assert [e.seq for e in events] == list(range(5))  # skipped triggers consume no trig_seq
    overruns = [f for f in ctl.take_faults() if isinstance(f, P.DeviceEvent) and f.code == P.V_OVERRUN]
    assert sum(int(f.text.split("missed=")[1]) for f in overruns) == 5
