"""Fault knobs: garbled/bad-checksum lines, refusals, stalls, cable pulled, reconnect, overflow."""

import threading
import time

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.backoff import Backoff
from drivers.clock import VirtualClock
from drivers.errors import DeviceDisconnected, DeviceNotFound, DeviceRefused, DeviceTimeout, ProtocolError
from drivers.trigger import TriggerController
from drivers.trigger import protocol as P
from drivers.trigger.fake import FakeController, Faults


def wait_for(cond, timeout_s=5.0):
    """Wait until ``cond()`` is true (bounded); returns its final value."""
    end, tick = time.monotonic() + timeout_s, threading.Event()
    while not (ok := cond()) and time.monotonic() < end:
        tick.wait(0.01)
    return ok


@pytest.fixture
def rig(tmp_path):
    clock = VirtualClock()
    fake = FakeController(500.0, 4.0, clock=clock, faults=Faults(), link_path=tmp_path / "rigd-trigger")
    fake.start()
    ctl = TriggerController(str(tmp_path / "rigd-trigger"), timeout_s=2.0)
    ctl.open()
    yield clock, fake, ctl
    ctl.close()
    fake.stop()


def test_garbled_line_is_counted_and_stream_continues(rig):
    _, fake, ctl = rig
    fake.faults.garble_next = True
    assert ctl.position() == 0  # the reply after the garbage still arrives
    assert ctl.counters["garbled"] == 1
    faults = ctl.take_faults()
    assert len(faults) == 1 and isinstance(faults[0], ProtocolError) and faults[0].offset is not None
    assert ctl.take_faults() == []


def test_wrong_checksum_trig_is_dropped_and_counted(rig):
    _, fake, ctl = rig
    good = P.frame(fake._lseq, "TRIG", 0, 5, 6, 15)
    bad = good[:-3] + (b"00" if good[-3:-1] != b"00" else b"01") + b"\n"
    fake.inject(bad)
    ctl.ping()
    assert ctl.next_event(0) is None
    assert ctl.counters["garbled"] == 1
    err = ctl.take_faults()[0]
    assert "checksum mismatch" in str(err) and err.offset == len(bad) - 3


def test_bad_checksum_every_makes_that_reply_time_out(rig):
    _, fake, ctl = rig
    fake.faults.bad_checksum_every = 1
    with pytest.raises(DeviceTimeout):
        ctl.command("POS?", timeout_s=0.2)
    fake.faults.bad_checksum_every = 0
    assert ctl.ping() > 0
    assert ctl.counters["garbled"] >= 1 and ctl.counters["timeouts"] == 1


def test_corrupt_byte_in_trig_shows_as_trigger_gap(rig):
    clock, fake, ctl = rig
    ctl.set_time_mode(10_000)
    ctl.arm()
    clock.advance(10_000_000)  # trigger 0 due
    ctl.ping()
    fake.faults.corrupt_byte_at = 3  # the next line sent: trigger 1
    clock.advance(20_000_000)  # triggers 1 and 2
    ctl.ping()
    got = [ctl.next_event(0) for _ in range(2)]
    assert [e.seq for e in got] == [0, 2]
    assert ctl.counters["trig_gaps"] == 1 and ctl.counters["garbled"] == 1 and ctl.counters["line_gaps"] == 1


def test_refused_command_raises_device_refused_with_code(rig):
    _, fake, ctl = rig
    ctl.set_distance_mode(200)
    fake.faults.refuse = {"ARM"}
    with pytest.raises(DeviceRefused) as ei:
        ctl.arm()
    assert ei.value.code == P.E_REFUSED
    fake.faults.refuse = set()
    ctl.arm()
    with pytest.raises(DeviceRefused) as ei:
        ctl.command("MODE", "TIME", 5)  # the controller's own range check
    assert ei.value.code == P.E_RANGE


def test_stall_gives_timeout_then_recovers(rig):
    _, fake, ctl = rig
    fake.faults.stall_after_events = 0
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout):
        ctl.command("POS?", timeout_s=0.2)
    assert time.monotonic() - t0 < 1.5
    fake.faults.stall_after_events = None
    assert ctl.position() == 0
    assert ctl.counters["stray_replies"] == 0  # a stalled controller drops the command


def test_stall_for_a_while_then_resumes(rig):
    _, fake, ctl = rig
    fake.faults.stall_after_events, fake.faults.stall_s = 0, 0.3
    with pytest.raises(DeviceTimeout):
        ctl.command("PING", timeout_s=0.1)
    assert wait_for(lambda: not fake._stalled())
    assert ctl.ping() > 0


def test_slow_reply_times_out_and_late_reply_is_counted_stray(rig):
    _, fake, ctl = rig
    fake.faults.slow_s = 0.3
    with pytest.raises(DeviceTimeout):
        ctl.command("POS?", timeout_s=0.1)
    fake.faults.slow_s = 0.0
    ctl.ping()  # answered after the late POS? reply: the fake handles commands in order
    assert ctl.counters["stray_replies"] == 1


def test_cable_pulled_then_reconnect_to_restarted_fake(rig):
    clock, fake, ctl = rig
    fake.faults.drop_after_events = 3
    ctl.set_distance_mode(200)
    ctl.arm()
    clock.advance(1_000_000_000)  # 10 triggers due; the link dies after the 3rd
    seen = []
    with pytest.raises(DeviceDisconnected):
        for _ in range(10):
            ev = ctl.next_event(5.0)
            assert ev is not None
            seen.append(ev.seq)
    assert seen == [0, 1, 2]
    with pytest.raises(DeviceDisconnected):
        ctl.position()
    fake.faults.drop_after_events = None
    fake.restart()  # power-cycled controller on a new pty; the link follows like a udev name
    ctl.reconnect(attempts=3, backoff=Backoff(initial_s=0.01))
    assert ctl.identity().serial == "FAKE0001"
    assert fake.mode == ("DIST", 200)  # settings re-applied by reconnect()
    ctl.arm()
    clock.advance(300_000_000)
    assert len(drain := [ctl.next_event(2.0) for _ in range(3)]) == 3 and all(drain)


def test_reconnect_fails_clearly_when_controller_is_gone(rig):
    _, fake, ctl = rig
    fake.stop()
    t0 = time.monotonic()
    with pytest.raises(DeviceNotFound, match="cannot open"):
        ctl.reconnect(attempts=3, backoff=Backoff(initial_s=0.01, max_s=0.02))
    assert time.monotonic() - t0 < 3.0


def test_event_queue_overflow_is_counted():
    clock = VirtualClock()
    with FakeController(500, 4.0, clock=clock) as fake:
        with TriggerController(fake.port_path, event_queue_size=5) as ctl:
            ctl.set_time_mode(1000)
            ctl.arm()
            clock.advance(100_000_000)  # 100 triggers
            ctl.ping()
            got = []
            while (ev := ctl.next_event(0)) is not None:
                got.append(ev.seq)
            assert got == [0, 1, 2, 3, 4]
            assert ctl.counters["dropped_events"] == 95


def test_fake_never_blocks_when_nobody_reads_and_stops_promptly():
    clock = VirtualClock()
    fake = FakeController(500, 4.0, clock=clock)
    fake.start()
    with TriggerController(fake.port_path) as ctl:
        ctl.set_time_mode(1000)
        ctl.arm()
    clock.advance(5_000_000_000)  # 5 000 TRIG lines (~150 KB) into a port nobody reads
    assert wait_for(lambda: fake.tx_dropped > 0, 20.0)
    t0 = time.monotonic()
    fake.stop()
    assert time.monotonic() - t0 < 2.0


def test_controller_answers_garbled_host_lines_per_spec():
    """The fake behaves as PROTOCOL.md section 4.1 asks of the firmware."""
    with FakeController(500, 4.0, clock=VirtualClock()) as fake:
        with serial.Serial(fake.port_path, 115200, timeout=2.0) as s:
            s.reset_input_buffer()

            def ask(raw):
                s.write(raw)
                return P.parse_controller_line(s.readline()[:-1])

            bad = P.frame(41, "POS?")[:-3] + b"00\n"
            if bad == P.frame(41, "POS?"):
                bad = bad[:-3] + b"01\n"
            r = ask(bad)
            assert (r.cmd_seq, r.code) == (41, P.E_CHECKSUM)
            r = ask(b"garbage without checksum\n")
            assert (r.cmd_seq, r.code) == (None, P.E_SYNTAX)
            assert ask(P.frame(42, "JUMP")).code == P.E_UNKNOWN
            assert ask(P.frame(43, "MODE", "FAST", 1)).code == P.E_SYNTAX
            assert ask(P.frame(44, "FLASH", 9, 100)).code == P.E_RANGE
            r = ask(b"9" * 300 + b"\n")
            assert (r.cmd_seq, r.code) == (None, P.E_TOOLONG)
            r = ask(P.frame(45, "PING"))
            assert isinstance(r, P.Ack) and r.cmd_seq == 45


def test_device_events_reach_the_fault_log_and_boot_resets_gap_tracking(rig):
    _, fake, ctl = rig
    fake.emit_event(P.V_ENCODER, "encoder", "phase", "error")
    ctl.ping()
    (evt,) = ctl.take_faults()
    assert isinstance(evt, P.DeviceEvent) and evt.name == "encoder" and evt.text == "encoder phase error"
    assert ctl.fire().seq == 0
    fake.trig_seq = 0  # the controller rebooted: its trigger counter starts again
    fake.emit_event(P.V_BOOT, "boot", "fw=1.0.0-fake")
    assert ctl.fire().seq == 0
    assert ctl.counters["trig_gaps"] == 0 and ctl.counters["device_events"] == 2


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(junk=st.binary(min_size=1, max_size=300))
def test_fuzz_fake_controller_survives_any_host_bytes(rig, junk):
    """Whatever bytes the host sends, the controller keeps answering proper commands."""
    _, fake, ctl = rig
    before = ctl.counters["rejected_host_lines"]
    # One line not starting with a digit, so no reply to it can carry a live command's seq.
    ctl._transport()._write(b"#" + junk.replace(b"\n", b" ") + b"\n")
    assert ctl.ping() >= 0
    assert fake.running
    assert ctl.counters["rejected_host_lines"] == before + 1  # answered "ERR - …", before the PING's OK
