"""The frame assembler's deadline logic (ok / late / missing, discarded stragglers, index order)
on drivers/clock.py's virtual clock: no threads, no sleeping, every time exact.

Deadlines (docs: rigd/daemon/pipeline.py): a frame whose time is within ``frame_deadline_s`` of
the trigger is ``ok``, within a further ``late_grace_s`` ``late``; a trigger still short of a
frame at that hard deadline is finalised with the frame ``missing``, and a frame arriving after
that is discarded with an event.
"""

from __future__ import annotations

import numpy as np

from drivers.clock import VirtualClock
from drivers.frames import ColourFrame, ToFFrame, TriggerEvent
from rigd.config import parse_config
from rigd.daemon.pipeline import DeadlineBook, Pipeline, Result, _Pending
from rigd.daemon.rigs import device_specs
from rigd.daemon.scheduler import Fired

MS = 1_000_000
SOFT_S, GRACE_S = 0.100, 0.050  # ok until 100 ms after the trigger, late until 150 ms


def _pending(index: int, t0: int, expect=("a", "b")) -> _Pending:
    fired = Fired(t0, t0, TriggerEvent(seq=index, t_us=index, ticks=index, t_host_ns=t0))
    return _Pending(index, fired, t0 + 100 * MS, t0 + 150 * MS, set(expect))


def test_book_ok_late_and_missing_by_the_deadlines():
    book = DeadlineBook()
    book.add(_pending(0, 0))
    a, b = Result("a", 0, "ok", t_ns=100 * MS), Result("b", 0, "ok", t_ns=100 * MS + 1)
    assert book.post(a) and book.post(b)
    assert (a.status, b.status) == ("ok", "late")  # exactly at the soft deadline is still on time
    assert [p.index for p in book.take_ready(0)] == [0]  # complete: out before any deadline

    book.add(_pending(1, 1000 * MS))
    assert book.post(Result("a", 1, "ok", t_ns=1010 * MS))
    assert book.take_ready(1150 * MS - 1) == []  # "b" may still come
    (p,) = book.take_ready(1150 * MS)  # hard deadline: out without "b"
    assert set(p.results) == {"a"}
    assert not book.post(Result("b", 1, "ok", t_ns=1160 * MS))  # a straggler: refused
    assert len(book) == 0


def test_book_keeps_index_order_and_device_statuses():
    book = DeadlineBook()
    book.add(_pending(0, 0))
    book.add(_pending(1, 10 * MS))
    for role in "ab":
        book.post(Result(role, 1, "ok", t_ns=20 * MS))
    assert book.take_ready(20 * MS) == []  # 1 is complete, but 0 is still open
    book.post(Result("a", 0, "corrupt", t_ns=30 * MS))
    book.post(Result("b", 0, "ok", t_ns=130 * MS))  # corrupt stays corrupt; only ok turns late
    ready = book.take_ready(30 * MS)
    assert [p.index for p in ready] == [0, 1]
    assert {r.role: r.status for r in ready[0].results.values()} == {"a": "corrupt", "b": "late"}


class _Idle:
    """A camera the test never lets grab: results are posted by hand."""

    name = "idle"


def _pipeline(clock: VirtualClock):
    cfg = parse_config({"rigs": [{"height_cm": 35, "tof": {"host": "127.0.0.1"}},
                                 {"height_cm": 110, "tof": {"host": "127.0.0.1", "modulation_frequency": 1}, "flash": {"channel": 1}}]})
    cams = {s.role: (s, _Idle()) for s in device_specs(cfg) if s.kind in ("colour", "tof")}
    submitted, events = [], []
    pipe = Pipeline(cams, cfg.rigs, frame_deadline_s=SOFT_S, late_grace_s=GRACE_S, ticks_per_mm=4.0,
                    event=lambda *e: events.append(e), submit=lambda rec, frames, depth=None:
                    submitted.append((rec, frames)) or True, clock=clock)
    for w in pipe.workers.values():
        w.mark_up()  # not started: jobs queue up unprocessed, results come from the test
    return pipe, submitted, events


def _colour(t):
    return ColourFrame(image=np.zeros((480, 1280, 3), np.uint8), t_host_ns=t)


def _tof(t):
    return ToFFrame(distance=np.zeros((50, 64), np.float32), amplitude=np.zeros((50, 64), np.float32),
                    header=np.zeros(94, np.float32), t_host_ns=t)


def test_pipeline_assembles_records_on_the_virtual_clock():
    clock = VirtualClock(start_ns=5_000 * MS)
    pipe, submitted, events = _pipeline(clock)
    t0 = clock.monotonic_ns()
    pipe.dispatch(0, Fired(t0, 42, TriggerEvent(seq=0, t_us=7, ticks=400, t_host_ns=t0, flashes=(True, False))))
    post = pipe.assembler.post
    post(Result("rig0.colour", 0, "ok", _colour(t0 + 20 * MS), t0 + 20 * MS))
    post(Result("rig0.tof", 0, "ok", _tof(t0 + 30 * MS), t0 + 30 * MS))
    post(Result("rig1.colour", 0, "ok", _colour(t0 + 120 * MS), t0 + 120 * MS))  # past the soft deadline
    clock.advance(149 * MS)
    assert pipe.assembler.poll() == 0 and submitted == []  # rig1.tof may still arrive
    clock.advance(1 * MS)
    assert pipe.assembler.poll() == 1
    post(Result("rig1.tof", 0, "ok", _tof(t0 + 151 * MS), t0 + 151 * MS))  # too late: discarded

    (rec, frames), = submitted
    assert (rec.index, rec.t_monotonic_ns, rec.t_utc_ns, rec.ticks, rec.position_mm) == (0, t0, 42, 400, 100.0)
    assert frames["rig0"].status == "ok" and frames["rig0"].flash_fired
    assert frames["rig0"].t_ns == t0 + 30 * MS  # the later of the rig's two frames
    assert frames["rig1"].status == "missing" and not frames["rig1"].flash_fired  # worst of late + missing
    assert frames["rig1"].colour is not None and frames["rig1"].tof_distance is None
    assert rec.skew_us == 100_000.0  # 20 ms .. 120 ms across the frames that came
    assert pipe.frame_counts["rig1.colour"] == {"ok": 0, "late": 1, "missing": 0, "corrupt": 0}
    assert pipe.frame_counts["rig1.tof"]["missing"] == 1
    assert pipe.rig_counts["rig1"]["flash_missed"] == 1
    assert pipe.assembler.discarded == 1
    msgs = [m for _, _, m in events]
    assert any("trigger 0: frame late" in m for m in msgs)
    assert any("trigger 0: frame missing" in m for m in msgs)
    assert any("flash channel 1 did not confirm" in m for m in msgs)
    assert any("arrived after its deadline; discarded" in m for m in msgs)


def test_pipeline_finalises_in_index_order_when_a_later_trigger_completes_first():
    clock = VirtualClock()
    pipe, submitted, _ = _pipeline(clock)
    for i in range(2):
        t = clock.monotonic_ns()
        pipe.dispatch(i, Fired(t, t, TriggerEvent(seq=i, t_us=i, ticks=i, t_host_ns=t, flashes=(True, True))))
        clock.advance(50 * MS)
    t1 = 50 * MS
    for role in pipe.workers:  # trigger 1 complete, all on time
        frame = _colour(t1) if role.endswith("colour") else _tof(t1)
        pipe.assembler.post(Result(role, 1, "ok", frame, t1 + 10 * MS))
    assert pipe.assembler.poll() == 0  # trigger 0 (nothing yet) holds it back
    clock.set(150 * MS)  # trigger 0's hard deadline
    assert pipe.assembler.poll() == 2
    assert [r.index for r, _ in submitted] == [0, 1]
    assert [f.status for f in submitted[0][1].values()] == ["missing", "missing"]
    assert [f.status for f in submitted[1][1].values()] == ["ok", "ok"]
