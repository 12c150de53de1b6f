"""Time-mode scheduler on a virtual clock: absolute grid, no drift, lateness and skips recorded."""

import threading

import pytest

from drivers.clock import VirtualClock
from rigd.daemon.scheduler import TimeScheduler

MS = 1_000_000


class SimClock(VirtualClock):
    """A virtual clock whose sleeps complete at once by moving time to the deadline (simulated time)."""

    def sleep_until(self, deadline_ns, stop=None, **_):
        if stop is not None and stop.is_set():
            return False
        self.set(deadline_ns)
        return True


def test_no_drift_over_1000_triggers_with_long_cycles():
    clock = SimClock(start_ns=123 * MS)
    s = TimeScheduler(interval_ns=50 * MS, clock=clock)
    s.start()
    t0 = s.t0_ns
    long_cycles = {100: 70, 101: 30, 500: 95, 777: 60}  # ms of work; all shorter than 2 intervals
    ticks = []
    for k in range(1000):
        ticks.append(s.wait_next())
        clock.advance(long_cycles.get(k, 7) * MS)  # ordinary cycles take 7 ms
    # Independent model: trigger k fires at max(its grid time, end of the previous cycle).
    expect_late, end = {}, t0
    for k in range(1000):
        fire = max(t0 + k * 50 * MS, end)
        expect_late[k] = fire - (t0 + k * 50 * MS)
        end = fire + long_cycles.get(k, 7) * MS
    # Every trigger sits on its grid slot: deadline_k = t0 + k * interval, however long earlier cycles ran.
    assert [t.k for t in ticks] == list(range(1000))
    assert all(t.deadline_ns == t0 + t.k * 50 * MS for t in ticks)
    # On time unless the previous cycle overran; then it fired immediately, late by exactly the overrun.
    assert {t.k: t.late_ns for t in ticks} == expect_late
    # The 70 ms cycle makes 101 fire 20 ms late (its 30 ms then end exactly on slot 102); 95 ms makes 501
    # 45 ms late and, with 501's 7 ms, 502 2 ms late.
    assert ticks[101].late_ns == 20 * MS and ticks[501].late_ns == 45 * MS and ticks[502].late_ns == 2 * MS
    assert ticks[103].late_ns == 0 and ticks[503].late_ns == 0  # and then back on the grid
    late = [k for k, v in expect_late.items() if v > 1 * MS]
    assert late == [101, 501, 502, 778] and s.late == len(late) and s.skipped == 0
    # No drift: the last trigger fired at its grid time (a sleep-after-work loop would be ~7 s late by now).
    assert ticks[-1].woke_ns == t0 + 999 * 50 * MS


def test_overrun_past_whole_slots_skips_them_and_counts():
    clock = SimClock()
    s = TimeScheduler(interval_ns=10 * MS, clock=clock)
    s.start()
    a = s.wait_next()
    clock.advance(35 * MS)  # slots 1, 2, 3 passed during this cycle
    b = s.wait_next()
    c = s.wait_next()
    assert a.k == 0
    assert b.k == 3 and b.skipped_before == 2 and b.late_ns == 5 * MS  # newest passed slot, fired at once
    assert c.k == 4 and c.late_ns == 0 and c.woke_ns == 40 * MS  # back on the grid
    assert s.skipped == 2 and s.fired == 3


def test_resync_after_pause_keeps_grid_without_counting_skips():
    clock = SimClock()
    s = TimeScheduler(interval_ns=10 * MS, clock=clock)
    s.start()
    s.wait_next()
    clock.advance(1000 * MS + 3 * MS)  # paused for a second
    s.resync()
    t = s.wait_next()
    assert t.k == 101 and t.deadline_ns == 1010 * MS and t.late_ns == 0 and s.skipped == 0


def test_blocks_until_virtual_clock_advances_and_stop_interrupts():
    clock = VirtualClock()
    s = TimeScheduler(interval_ns=100 * MS, clock=clock)
    s.start()
    assert s.wait_next().k == 0  # due at once
    got, stop = [], threading.Event()
    th = threading.Thread(target=lambda: got.append(s.wait_next(stop)))
    th.start()
    th.join(0.2)
    assert th.is_alive() and not got  # nothing happens until time moves
    clock.advance(100 * MS)
    th.join(5)
    assert got and got[0].k == 1 and got[0].late_ns == 0
    th = threading.Thread(target=lambda: got.append(s.wait_next(stop)))
    th.start()
    stop.set()
    th.join(5)
    assert not th.is_alive() and got[-1] is None


def test_rejects_bad_interval():
    with pytest.raises(ValueError):
        TimeScheduler(0)
