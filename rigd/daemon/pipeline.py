"""The capture pipeline: fan one trigger out to every camera, gather frames, hand them to the writer.

Threads (none of them is the timing thread, which only calls :meth:`Pipeline.dispatch`):

- one :class:`DeviceWorker` per camera: waits its stagger offset, ``trigger()`` +
  ``grab()`` (ToF) or ``grab()`` (colour, depth camera), posts the result;
- a reconnect thread per camera that dropped out (bounded backoff, in the
  background; meanwhile its frames are recorded ``missing``);
- the :class:`Assembler`: collects results per trigger; a frame that arrives
  within ``frame_deadline_s`` of the trigger is ``ok``, within a further
  ``late_grace_s`` it is kept as ``late``, after that ``missing`` (and the
  straggler is discarded with an event). It submits ``(TriggerRecord, frames)``
  to ``SessionWriter.submit()``, which never blocks, then to each
  :class:`FrameHandler` (the label path, ``rigd.daemon.labels``, which queues
  rig0's colour frame for decoding and never blocks either).

Every wait has a finite timeout.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from drivers.backoff import Backoff
from drivers.clock import REAL_CLOCK, Clock
from drivers.contract import Camera, reconnect
from drivers.errors import DeviceError, DeviceTimeout, ProtocolError
from rigd.daemon.rigs import DeviceSpec, bring_up
from rigd.daemon.scheduler import Fired
from rigd.daemon.stats import IntervalStats

log = logging.getLogger("rigd.pipeline")

EventSink = Callable[[str, str, str], None]  # (level, source, message)

_STATUS_RANK = {"ok": 0, "late": 1, "corrupt": 2, "missing": 3}


@dataclass
class Job:
    index: int
    fired_ns: int
    soft_ns: int
    hard_ns: int


@dataclass
class Result:
    role: str
    index: int
    status: str  # ok | corrupt | missing (late is decided by the assembler)
    frame: Any = None
    t_ns: int = 0
    error: str = ""


class DeviceWorker:
    """One camera: a job queue, a grab thread, a background reconnect."""

    def __init__(self, spec: DeviceSpec, device: Camera, post: Callable[[Result], None], event: EventSink,
                 clock: Clock = REAL_CLOCK, reconnect_max_s: float = 10.0, queue_size: int = 4):
        self.spec, self.device, self.post, self.event, self.clock = spec, device, post, event, clock
        self.role = spec.role
        self.reconnect_max_s = reconnect_max_s
        self._q: queue.Queue[Job | None] = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._up = threading.Event()
        self._reconnecting = threading.Lock()
        self._thread: threading.Thread | None = None
        self.frames = IntervalStats()
        self.counts = {"ok": 0, "missing": 0, "corrupt": 0, "busy": 0, "errors": 0, "reconnects": 0}
        self.last_error = ""
        self.state = "closed"  # closed | up | reconnecting
        self.timeouts_to_reconnect = 3  # a lone timeout is a missed frame; a run of them, a dead link
        self._timeouts = 0

    # -- lifecycle ---------------------------------------------------------------------------
    def mark_up(self) -> None:
        self._up.set()
        self.state = "up"

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"rigd-{self.role}", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        try:
            self._q.put_nowait(None)
        except queue.Full:
            pass
        if self._thread:
            self._thread.join(timeout_s)
            self._thread = None

    @property
    def up(self) -> bool:
        return self._up.is_set()

    # -- work --------------------------------------------------------------------------------
    def submit(self, job: Job) -> None:
        """Non-blocking: a camera still busy with older triggers gets this one recorded missing."""
        if not self.up:
            self.post(Result(self.role, job.index, "missing", error=f"{self.state}: {self.last_error}"))
            return
        try:
            self._q.put_nowait(job)
        except queue.Full:
            self.counts["busy"] += 1
            self.post(Result(self.role, job.index, "missing", error="still busy with earlier triggers"))

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                job = self._q.get(timeout=0.5)
            except queue.Empty:
                continue
            if job is None:
                break
            self.post(self._capture(job))

    def _capture(self, job: Job) -> Result:
        if not self.up:
            return Result(self.role, job.index, "missing", error=f"{self.state}: {self.last_error}")
        now = self.clock.monotonic_ns()
        if now >= job.hard_ns:
            self.counts["busy"] += 1
            return Result(self.role, job.index, "missing", error="dequeued after its deadline")
        try:
            if self.spec.offset_us:  # ToF exposure stagger (see rigs.py)
                self.clock.sleep_until(job.fired_ns + self.spec.offset_us * 1000, self._stop)
            # Software trigger: ToF = MDAXMLTriggerImage, colour = latch the next frame, depth camera = soft trigger.
            self.device.trigger()
            timeout = max(0.05, (job.hard_ns - self.clock.monotonic_ns()) / 1e9)
            frame = self.device.grab(timeout_s=timeout)
        except DeviceError as exc:
            return self._failed(job, exc)
        t = getattr(frame, "t_host_ns", 0) or self.clock.monotonic_ns()
        self._timeouts = 0
        self.counts["ok"] += 1
        self.frames.mark(t)
        return Result(self.role, job.index, "ok", frame, t)

    def _failed(self, job: Job, exc: DeviceError) -> Result:
        self.counts["errors"] += 1
        self.last_error = str(exc)
        status = "corrupt" if isinstance(exc, ProtocolError) else "missing"
        if isinstance(exc, DeviceTimeout):
            # The drivers resynchronise after a timeout themselves (e.g. the O3D201 reopens its image
            # channel), so only a run of timeouts means the link is dead.
            self._timeouts += 1
            if self._timeouts < self.timeouts_to_reconnect:
                self.event("warning", self.role, f"trigger {job.index}: {exc}")
                return Result(self.role, job.index, status, error=str(exc))
        self._timeouts = 0
        self.event("error", self.role, f"trigger {job.index}: {type(exc).__name__}: {exc}; reconnecting")
        self._up.clear()
        self.state = "reconnecting"
        threading.Thread(target=self._reconnect, name=f"rigd-{self.role}-reconnect", daemon=True).start()
        return Result(self.role, job.index, status, error=str(exc))

    def _reconnect(self) -> None:
        if not self._reconnecting.acquire(blocking=False):
            return
        try:
            # The drivers' own reconnect template, with the daemon's bring-up (open, configure from
            # the config, arm) as each attempt, until it works or the worker stops.
            try:
                attempts = reconnect(self.device, lambda: bring_up(self.spec, self.device), attempts=None,
                                     backoff=Backoff(initial_s=0.05, max_s=self.reconnect_max_s), stop=self._stop,
                                     on_error=lambda exc: setattr(self, "last_error", str(exc)))
            except DeviceError:
                return  # stopped while the device was still away
            self.counts["reconnects"] += 1
            self.event("info", self.role, f"reconnected after {attempts} attempt(s)")
            self.mark_up()
        finally:
            self._reconnecting.release()

    def health(self) -> dict[str, Any]:
        return {"state": self.state, "last_error": self.last_error, "hz": self.frames.rate.hz(), **self.counts}


@dataclass
class _Pending:
    index: int
    fired: Fired
    soft_ns: int
    hard_ns: int
    expect: set[str]
    results: dict[str, Result] = field(default_factory=dict)


class DeadlineBook:
    """The deadline logic, pure (no threads, no clock of its own): triggers waiting for their frames.

    A result for a trigger still pending is kept — ``ok`` turns ``late`` when its frame time is past
    the trigger's soft deadline; a result for a trigger already finalised is refused (the caller
    discards it). :meth:`take_ready` hands out, in index order, the triggers that have every
    expected result or whose hard deadline has passed at ``now_ns`` (absent results = missing).
    """

    def __init__(self) -> None:
        self._pending: dict[int, _Pending] = {}
        self._order: list[int] = []

    def __len__(self) -> int:
        return len(self._order)

    def add(self, p: _Pending) -> None:
        self._pending[p.index] = p
        self._order.append(p.index)

    def post(self, r: Result) -> bool:
        p = self._pending.get(r.index)
        if p is None:
            return False
        if r.status == "ok" and r.t_ns > p.soft_ns:
            r.status = "late"
        p.results[r.role] = r
        return True

    def take_ready(self, now_ns: int) -> list[_Pending]:
        ready: list[_Pending] = []
        while self._order:
            p = self._pending[self._order[0]]
            if not (p.expect <= p.results.keys() or now_ns >= p.hard_ns):
                break  # later triggers wait for this one: records go out in index order
            self._order.pop(0)
            del self._pending[p.index]
            ready.append(p)
        return ready


class Assembler:
    """Collects per-device results per trigger (a :class:`DeadlineBook`); finalises triggers in index
    order on its own thread, or on the caller's with :meth:`poll` (tests, on a virtual clock)."""

    def __init__(self, finalise: Callable[[_Pending], None], event: EventSink, clock: Clock = REAL_CLOCK):
        self.finalise, self.event, self.clock = finalise, event, clock
        self._book = DeadlineBook()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.discarded = 0

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="rigd-assembler", daemon=True)
        self._thread.start()

    def add(self, p: _Pending) -> None:
        with self._cond:
            self._book.add(p)
            self._cond.notify_all()

    def post(self, r: Result) -> None:
        with self._cond:
            kept = self._book.post(r)
            if kept:
                self._cond.notify_all()
            else:
                self.discarded += 1
        if not kept:
            self.event("warning", r.role, f"frame of trigger {r.index} arrived after its deadline; discarded")

    def pending(self) -> int:
        with self._cond:
            return len(self._book)

    def drain(self, timeout_s: float) -> bool:
        """Wait until everything added so far is finalised."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while len(self._book):
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
            return True

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread:
            self._thread.join(timeout_s)

    def poll(self) -> int:
        """Finalise every trigger that is ready at the clock's now; how many were."""
        with self._cond:
            ready = self._book.take_ready(self.clock.monotonic_ns())
        for p in ready:
            try:
                self.finalise(p)
            except Exception:  # noqa: BLE001 - one bad trigger must not stop the scan
                log.exception("finalising trigger %d failed", p.index)
                self.event("error", "pipeline", f"trigger {p.index}: could not be assembled (bug; see log)")
        if ready:
            with self._cond:
                self._cond.notify_all()
        return len(ready)

    def _run(self) -> None:
        while True:
            if self.poll():
                continue
            with self._cond:
                if self._stop.is_set() and not len(self._book):
                    return
                self._cond.wait(0.01 if len(self._book) else 0.2)


class FrameHandler(Protocol):
    """Something that takes every assembled trigger after the session has it (e.g. the label path,
    :class:`rigd.daemon.labels.LabelPath`). Called on the assembler's thread: must not block."""

    def frames(self, index: int, frames: dict[str, Any], depth: Any) -> None: ...


class Pipeline:
    """Workers + assembler + record building for one set of devices (lives as long as the daemon)."""

    def __init__(self, cameras: dict[str, tuple[DeviceSpec, Camera]], rigs: list[Any], *, frame_deadline_s: float,
                 late_grace_s: float | None = None, reconnect_max_s: float = 10.0, ticks_per_mm: float = 1.0,
                 event: EventSink, submit: Callable[..., bool], handlers: Sequence[FrameHandler] = (),
                 clock: Clock = REAL_CLOCK):
        self.clock = clock
        self.rigs = rigs  # RigConfig list (name, flash.channel)
        self.soft_ns = int(frame_deadline_s * 1e9)
        self.hard_ns = self.soft_ns + int((frame_deadline_s if late_grace_s is None else late_grace_s) * 1e9)
        self.ticks_per_mm = ticks_per_mm
        self.event, self.submit, self.handlers = event, submit, tuple(handlers)
        self.assembler = Assembler(self._finalise, event, clock)
        self.workers = {role: DeviceWorker(spec, dev, self.assembler.post, event, clock, reconnect_max_s)
                        for role, (spec, dev) in cameras.items()}
        # rig name -> {"colour": role, "tof": role}, from what each device's spec says it is
        self.rig_roles: dict[str, dict[str, str]] = {}
        for role, (spec, _) in cameras.items():
            if spec.rig is not None:
                self.rig_roles.setdefault(spec.rig, {})[spec.kind] = role
        self.frame_counts = {role: {"ok": 0, "late": 0, "missing": 0, "corrupt": 0} for role in self.workers}
        self.rig_counts = {rig.name: {"ok": 0, "late": 0, "missing": 0, "corrupt": 0, "flash_missed": 0}
                           for rig in rigs}
        self.skew = IntervalStats()  # only .series used: skew per trigger in µs
        self.submitted = 0
        self.refused = 0  # submit() returned False (writer queue full)
        self._last_problem: dict[str, str] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def start(self) -> None:
        self.assembler.start()
        for w in self.workers.values():
            w.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self.assembler.drain(timeout_s)
        for w in self.workers.values():
            w.stop(timeout_s)
        self.assembler.stop(timeout_s)

    def dispatch(self, index: int, fired: Fired) -> None:
        """Called from the timing thread: never blocks."""
        t = fired.t_monotonic_ns
        self.assembler.add(_Pending(index, fired, t + self.soft_ns, t + self.hard_ns, set(self.workers)))
        job = Job(index, t, t + self.soft_ns, t + self.hard_ns)
        for w in self.workers.values():
            w.submit(job)

    def drain(self, timeout_s: float) -> bool:
        return self.assembler.drain(timeout_s)

    # -- assembling --------------------------------------------------------------------------
    def _note(self, r: Result | None, role: str, index: int) -> str:
        status = r.status if r else "missing"
        self.frame_counts[role][status] += 1
        if status == "ok":
            if role in self._last_problem:
                n = self._suppressed.pop(role, 0)
                self.event("info", role, f"frames ok again from trigger {index}"
                           + (f" ({n} more problem frames not logged one by one)" if n else ""))
                del self._last_problem[role]
            return status
        why = (r.error if r and r.error else "") or ("arrived after the frame deadline" if status == "late"
                                                      else "no frame within the deadline")
        key = f"{status}:{why}"
        if self._last_problem.get(role) == key:
            self._suppressed[role] = self._suppressed.get(role, 0) + 1
        else:
            self._last_problem[role] = key
            self.event("warning", role, f"trigger {index}: frame {status}: {why}")
        return status

    def _finalise(self, p: _Pending) -> None:
        from rigd.session import DepthRecord, TriggerRecord, rig_frame

        ev = p.fired.event
        flashes = tuple(ev.flashes or ())
        times = [r.t_ns for r in p.results.values() if r.status in ("ok", "late") and r.t_ns]
        skew_us = (max(times) - min(times)) / 1e3 if len(times) > 1 else 0.0
        self.skew.series.add(skew_us)
        frames: dict[str, Any] = {}
        for rig in self.rigs:
            roles = self.rig_roles.get(rig.name, {})
            c_role, t_role = roles.get("colour"), roles.get("tof")
            c, t = p.results.get(c_role), p.results.get(t_role)
            statuses = [self._note(c, c_role, p.index) if c_role else "ok",
                        self._note(t, t_role, p.index) if t_role else "ok"]
            status = max(statuses, key=_STATUS_RANK.__getitem__)
            ch = rig.flash.channel
            fired = bool(flashes[ch]) if ch < len(flashes) else False
            rf = rig_frame(c.frame if c is not None else None, t.frame if t is not None else None,
                           status=status, flash_fired=fired,
                           t_ns=max([x.t_ns for x in (c, t) if x is not None and x.frame is not None], default=0))
            frames[rig.name] = rf
            rc = self.rig_counts[rig.name]
            rc[status] += 1
            if not fired:
                rc["flash_missed"] += 1
            if not fired and flashes:
                self.event("warning", rig.name, f"trigger {p.index}: flash channel {ch} did not confirm")
        depth = None
        if "depthcam" in self.workers:
            d = p.results.get("depthcam")
            st = self._note(d, "depthcam", p.index)
            depth = DepthRecord(status=st)
            if d is not None and d.frame is not None:
                f = d.frame
                depth = DepthRecord(status=st, rgb=f.rgb, depth_mm=f.depth_mm, levels=f.levels,
                                    frame_id=f.frame_id, t_device_us=f.t_device_us, t_ns=d.t_ns)
        rec = TriggerRecord(index=p.index, t_monotonic_ns=p.fired.t_monotonic_ns, t_utc_ns=p.fired.t_utc_ns,
                            controller_t_us=ev.t_us, position_mm=ev.ticks / self.ticks_per_mm, ticks=ev.ticks,
                            skew_us=skew_us, late_ms=p.fired.late_ns / 1e6)
        ok = self.submit(rec, frames, depth=depth)
        with self._lock:
            self.submitted += 1
            if not ok:
                self.refused += 1
        for h in self.handlers:
            h.frames(p.index, frames, depth)

    # -- the stats a scan reports (so nobody reaches into the workers) ---------------------------
    def mark_up(self) -> None:
        """Every camera was just brought up (scan start)."""
        for w in self.workers.values():
            w.mark_up()

    def down_roles(self) -> list[str]:
        """Cameras that are not up (dropped out and not reconnected)."""
        return [role for role, w in self.workers.items() if not w.up]

    def pending(self) -> int:
        return self.assembler.pending()

    def rig_summary(self) -> dict[str, dict[str, int]]:
        return {k: dict(v) for k, v in self.rig_counts.items()}

    def frame_rates(self) -> dict[str, float | None]:
        """Per camera: frames per second over the recent window."""
        return {r: w.frames.rate.hz() for r, w in self.workers.items()}

    def frame_intervals(self) -> dict[str, dict[str, Any]]:
        """Per camera: the spread of the time between its frames, ms."""
        return {r: w.frames.series.summary() for r, w in self.workers.items()}

    def skew_summary(self) -> dict[str, Any]:
        """The spread of the frames' arrival times within one trigger, µs."""
        return self.skew.series.summary()

    def health(self) -> dict[str, Any]:
        return {role: {**w.health(), "frames": dict(self.frame_counts[role])} for role, w in self.workers.items()}
