"""One scan: a runner that owns the timing, an engine that does each trigger, handlers for the frames.

The split follows pymmcore-plus's MDA runner:

- :class:`TriggerRunner` owns the timing: its thread asks the trigger source for the next
  trigger (time grid, controller timer or encoder distance), handles pause / resume / stop and a
  trigger limit, keeps the heartbeat the watchdog reads, and calls the engine; it knows
  nothing of cameras or files;
- the engine satisfies :class:`Engine` (:class:`Scan` is the one the daemon uses): set up,
  execute one trigger (stats, controller faults, fan out to the capture pipeline), decide what
  a trigger-source failure means, tear down;
- the assembled frames go to handlers: the session writer (``submit``) and the label path
  (:class:`rigd.daemon.labels.LabelPath`, a :class:`rigd.daemon.pipeline.FrameHandler`).

A scan sees the daemon only through :class:`ScanContext`, the declared list of what it may use.
What the session file is told about the scan (``SessionSpec`` and the calibration) is built
from the config in one function, :func:`session_spec`.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from drivers.clock import REAL_CLOCK, Clock
from drivers.contract import Camera, Controller, FaultReporting
from drivers.errors import DeviceError
from rigd.config import TimeTrigger, TrolleyConfig
from rigd.daemon import protocol as P
from rigd.daemon.control import CommandError
from rigd.daemon.pipeline import Pipeline
from rigd.daemon.rigs import DeviceSpec, camera_role
from rigd.daemon.scheduler import ControllerTimeSource, DistanceSource, Fired, TimeScheduler, TimeSource
from rigd.daemon.state import State
from rigd.daemon.stats import IntervalStats, Series

log = logging.getLogger("rigd.daemon")


class ScanContext(Protocol):
    """What a scan may use of the daemon, and nothing more."""

    cfg: TrolleyConfig
    clock: Clock              # drives the time-mode schedule
    session_dir: Path
    late_grace_s: float | None
    failures_to_fault: int    # controller failures in a row that end the scan
    utc_ns: Callable[[], int]
    free_bytes: Callable[[Path], int]

    def event(self, level: str, source: str, message: str) -> None: ...

    def events_since(self, t_utc_ns: int) -> list[dict[str, Any]]: ...

    def bring_up_all(self) -> list[str]: ...

    def cameras(self) -> dict[str, tuple[DeviceSpec, Camera]]: ...

    def controller(self) -> Controller: ...

    def identities(self) -> dict[str, dict[str, Any]]: ...

    def mark_down(self, role: str) -> None: ...  # re-opened at the next scan start

    def make_writer(self, spec: Any) -> Any: ...  # a started SessionWriter (or the injected factory's)

    def label_path(self, rig: str, *, event: Callable[[str, str, str], None],
                   set_plant: Callable[..., None]) -> Any: ...  # a LabelPath, or None when labels are off

    def transition(self, state: State, reason: str = "", expect: set[State] | None = None) -> bool: ...

    def scan_closed(self, summary: dict[str, Any]) -> None: ...  # the closed scan's figures (last_scan)

    def scan_ended(self, scan: Scan) -> None: ...  # the scan is no longer the daemon's current one


# -- what the session file says about the scan -------------------------------------------------

def session_spec(cfg: TrolleyConfig, *, row: str, operator: str, note: str,
                 identities: Mapping[str, Mapping[str, Any]]) -> Any:
    """The ``SessionSpec`` of a scan of ``row`` with this config: rigs, shapes, trigger, storage
    compression and the calibration in force (parsed once, with the calibration's own model).
    ``identities``: role -> the device's identity dict. A bad calibration file is a CommandError
    naming the config key."""
    from rigd.session import RigSpec, SessionSpec
    from rigd.session.layout import TOF_SHAPE

    rigs = []
    for rig in cfg.rigs:
        ids = {k: dict(identities.get(camera_role(rig.name, k), {})) for k in ("colour", "tof")}
        rigs.append(RigSpec(name=rig.name, height_cm=rig.height_cm,
                            colour_shape=(rig.colour.height, rig.colour.width, 3), tof_shape=TOF_SHAPE,
                            identities_json=json.dumps(ids, default=str),
                            modulation_frequency=rig.tof.modulation_frequency))
    interval = cfg.trigger.interval_s if isinstance(cfg.trigger, TimeTrigger) else cfg.trigger.interval_mm
    cal = _calibration(cfg)
    return SessionSpec(row_id=row, operator=operator, note=note,
                       config_json=cfg.snapshot_json(), calibration_json=cal.to_json() if cal else None,
                       calibration_id=cal.id if cal else None, calibration_date=cal.date if cal else None,
                       trigger_mode=cfg.trigger.mode, compression=cfg.storage.compression,
                       interval=interval, rigs=rigs, depthcam=cfg.depthcam is not None)


def _calibration(cfg: TrolleyConfig):
    """The calibration in force (config ``calibration``), or None."""
    if cfg.calibration is None:
        return None
    from rigd.config import calibration_problem, load_calibration_for

    try:
        return load_calibration_for(cfg.calibration, [r.name for r in cfg.rigs])
    except ValueError as exc:
        raise CommandError(P.BAD_ARGS, f"calibration: {calibration_problem(exc)} (fix `calibration` in the "
                                       "config, or run `rigd calibrate solve` again)") from None


def trigger_source(cfg: TrolleyConfig, ctl: Controller, ident: Mapping[str, Any], clock: Clock,
                   utc_ns: Callable[[], int], event: Callable[[str, str, str], None]
                   ) -> tuple[Any, TimeScheduler | None, float]:
    """``(source, scheduler or None, ticks_per_mm)`` for the config's trigger mode."""
    t = cfg.trigger
    idle = max(2.0, 2 * cfg.controller.timeout_s)
    if isinstance(t, TimeTrigger):
        tpm = float(ident.get("ticks_per_mm") or 1.0)
        if t.clock == "controller":
            return ControllerTimeSource(ctl, round(t.interval_s * 1e6), REAL_CLOCK, utc_ns, idle_check_s=idle), \
                None, tpm
        scheduler = TimeScheduler(int(t.interval_s * 1e9), clock)
        return TimeSource(ctl, scheduler, utc_ns), scheduler, tpm
    dev_tpm = ident.get("ticks_per_mm")
    if dev_tpm and abs(float(dev_tpm) - t.ticks_per_mm) > 1e-6:
        event("warning", "controller", f"controller reports {dev_tpm} ticks/mm, config says "
                                       f"{t.ticks_per_mm}: positions use the config value")
    return DistanceSource(ctl, t.interval_ticks, REAL_CLOCK, utc_ns, idle_check_s=idle), None, t.ticks_per_mm


# -- runner / engine ---------------------------------------------------------------------------

class Engine(Protocol):
    """What the runner drives, one call per step."""

    def setup(self) -> None: ...  # the moment before the first trigger

    def exec_trigger(self, index: int, fired: Fired) -> str: ...  # "" = go on, else why the scan stops

    def source_failed(self, exc: DeviceError) -> str: ...  # "" = try again, else why the scan stops

    def at_limit(self) -> None: ...  # the scan has its max_triggers

    def stopping(self, fault: str) -> None: ...  # the loop has ended ("" = asked to); the source ends next

    def teardown(self, fault: str) -> str: ...  # after the source ended; the scan's final fault


class TriggerRunner:
    """Owns the timing: one thread, the trigger source, pause/resume/stop, the trigger limit."""

    def __init__(self, source: Any, engine: Engine, max_triggers: int | None = None):
        self.source, self.engine, self.max_triggers = source, engine, max_triggers
        self.index = 0
        self.heartbeat = time.monotonic()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._paused = False
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="rigd-trigger", daemon=True)
        self._thread.start()

    def request_stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def set_paused(self, paused: bool) -> None:
        self._paused = paused
        self._wake.set()

    def join(self, timeout_s: float) -> bool:
        return self._done.wait(timeout_s)

    def _run(self) -> None:
        fault = ""
        paused_here = False
        try:
            self.engine.setup()
            self.source.begin()
            while not self._stop.is_set():
                self.heartbeat = time.monotonic()
                # Clear before reading the flags: a pause/resume/stop after this line sets it again.
                self._wake.clear()
                if self._stop.is_set():
                    break
                if self._paused != paused_here:
                    (self.source.pause if self._paused else self.source.resume)()
                    paused_here = self._paused
                if paused_here:
                    self._wake.wait(0.5)
                    continue
                try:
                    fired = self.source.next(self._wake)
                except DeviceError as exc:
                    fault = self.engine.source_failed(exc)
                    if fault:
                        break
                    continue
                if fired is None:
                    continue
                i = self.index
                self.index += 1
                fault = self.engine.exec_trigger(i, fired)
                if fault:
                    break
                if self.max_triggers is not None and self.index >= self.max_triggers:
                    self.engine.at_limit()
                    break
        except Exception as exc:  # noqa: BLE001
            log.exception("trigger loop crashed")
            fault = f"trigger loop: {type(exc).__name__}: {exc}"
        finally:
            try:
                self.engine.stopping(fault)
                try:
                    self.source.end()
                except Exception:  # noqa: BLE001 - the controller may be the thing that failed
                    pass
                self.engine.teardown(fault)
            finally:
                self._done.set()


class Scan:
    """One scan of one row: prepared (devices up, session open, pipeline built), then run by a
    :class:`TriggerRunner` with itself as the engine."""

    def __init__(self, ctx: ScanContext, row: str, operator: str, note: str, max_triggers: int | None = None):
        self.ctx, self.row, self.operator, self.note = ctx, row, operator, note
        self.max_triggers = max_triggers  # stop by itself after this many triggers (None = until told)
        cfg = ctx.cfg
        self.mode = cfg.trigger.mode
        self.writer: Any = None
        self.path: Path | None = None
        self.scheduler: TimeScheduler | None = None
        self.runner: TriggerRunner | None = None
        self.pipeline: Pipeline | None = None
        self.labels: Any = None  # LabelPath or None
        self.triggers = IntervalStats()             # host time between triggers
        self.controller_intervals = IntervalStats()  # controller µs clock between triggers
        self.lateness = Series()
        self.controller_errors = 0
        self.controller_consecutive = 0
        self.stopped_reason = ""
        self._done = threading.Event()
        if isinstance(cfg.trigger, TimeTrigger):
            self.interval_s = cfg.trigger.interval_s
            self.target_hz: float | None = 1.0 / cfg.trigger.interval_s
        else:
            self.interval_s = 10.0  # unknown: depends on the trolley's speed
            self.target_hz = None

    # -- what the daemon reads -------------------------------------------------------------------
    @property
    def index(self) -> int:
        return self.runner.index if self.runner else 0

    @property
    def heartbeat(self) -> float:
        return self.runner.heartbeat if self.runner else time.monotonic()

    @property
    def plants(self) -> dict[int, dict[str, Any]]:
        return self.labels.plants if self.labels is not None else {}

    # -- setup -------------------------------------------------------------------------------
    def prepare(self) -> None:
        ctx, cfg = self.ctx, self.ctx.cfg
        from rigd.session.writer import below_floor

        self.prepare_utc_ns = ctx.utc_ns()
        ctx.session_dir.mkdir(parents=True, exist_ok=True)
        low = below_floor(ctx.session_dir, cfg.storage.min_free_mb, ctx.free_bytes)  # before opening any device
        if low:
            raise CommandError(P.BAD_ARGS, f"{low}; free some space")
        problems = ctx.bring_up_all()
        if problems:
            raise CommandError(P.DEVICE, "devices not answering: " + "; ".join(problems))
        ctl = self.controller = ctx.controller()
        try:
            for rig in cfg.rigs:
                ctl.set_flash(rig.flash.channel, rig.flash.pulse_us)
        except DeviceError as exc:
            ctx.mark_down("controller")
            raise CommandError(P.DEVICE, f"controller refused the flash settings: {exc}") from None
        identities = ctx.identities()
        for role, i in identities.items():  # what exactly scanned this row, into the session's events
            ctx.event("info", role, "identity: " + " ".join(str(i[k]) for k in ("model", "serial", "firmware")
                                                            if i.get(k)))
        source, self.scheduler, self.ticks_per_mm = trigger_source(cfg, ctl, identities.get("controller", {}),
                                                                   ctx.clock, ctx.utc_ns, ctx.event)
        spec = session_spec(cfg, row=self.row, operator=self.operator, note=self.note, identities=identities)
        self.writer = ctx.make_writer(spec)
        self.path = Path(getattr(self.writer, "path", "") or ctx.session_dir)
        for e in ctx.events_since(self.prepare_utc_ns):  # what happened while the devices were checked
            self.writer.event(level=e["level"], source=e["source"], message=e["message"])
        if cfg.rigs:
            self.labels = ctx.label_path(cfg.rigs[0].name, event=ctx.event, set_plant=self.writer.set_plant)
        self.pipeline = Pipeline(ctx.cameras(), cfg.rigs, frame_deadline_s=cfg.capture.frame_deadline_s,
                                 late_grace_s=ctx.late_grace_s, reconnect_max_s=cfg.capture.reconnect_max_s,
                                 ticks_per_mm=self.ticks_per_mm, event=ctx.event, submit=self.writer.submit,
                                 handlers=[self.labels] if self.labels is not None else [], clock=REAL_CLOCK)
        self.pipeline.mark_up()
        self.runner = TriggerRunner(source, self, self.max_triggers)

    def abort(self) -> None:
        """Undo a half-done prepare(): close the session file if it was opened."""
        if self.writer is not None:
            try:
                self.writer.close()
            except Exception:  # noqa: BLE001
                log.exception("closing the aborted session failed")

    # -- running (the daemon's side) -------------------------------------------------------------
    def start(self) -> None:
        assert self.runner is not None and self.pipeline is not None
        self.pipeline.start()
        if self.labels is not None:
            self.labels.start()
        self.runner.start()

    def request_stop(self) -> None:
        if self.runner:
            self.runner.request_stop()

    def set_paused(self, paused: bool) -> None:
        if self.runner:
            self.runner.set_paused(paused)

    def join(self, timeout_s: float) -> bool:
        return self._done.wait(timeout_s)

    # -- the engine ------------------------------------------------------------------------------
    def setup(self) -> None:
        pass  # everything is ready after prepare(); the runner begins the source next

    def exec_trigger(self, index: int, fired: Fired) -> str:
        self.controller_consecutive = 0
        self.triggers.mark(fired.t_monotonic_ns)
        self.controller_intervals.mark(fired.event.t_us * 1000)
        self.lateness.add(fired.late_ns / 1e6)
        self._controller_faults()
        if fired.skipped_before:
            self.ctx.event("warning", "scheduler", f"trigger {index}: cycle overran, {fired.skipped_before} "
                                                   "time slot(s) skipped")
        self.pipeline.dispatch(index, fired)
        why = _writer_stopped(self.writer)
        return self._storage_reason(why) if why else ""

    def at_limit(self) -> None:
        """The scan asked for a fixed number of triggers and has them: stop like an operator stop."""
        self.ctx.event("info", "daemon", f"scan reached its {self.max_triggers} triggers")
        self.ctx.transition(State.STOPPING, f"reached {self.max_triggers} triggers",
                            expect={State.SCANNING, State.PAUSED})  # refused = an operator stop got there first

    def source_failed(self, exc: DeviceError) -> str:
        self.controller_errors += 1
        self.controller_consecutive += 1
        n = self.controller_consecutive
        self.ctx.event("error", "controller", f"{type(exc).__name__}: {exc} ({n} in a row)")
        if n >= self.ctx.failures_to_fault:
            return f"controller not answering: {exc}"
        try:
            self.controller.reconnect(attempts=2)
            self.ctx.event("info", "controller", "reconnected")
            if self.mode == "distance":
                self.controller.arm()
        except DeviceError as exc2:
            self.ctx.event("error", "controller", f"reconnect failed: {exc2}")
        return ""

    def stopping(self, fault: str) -> None:
        if fault:
            self.stopped_reason = fault
            self.ctx.event("error", "daemon", f"scan stopped: {fault}")
            self.ctx.transition(State.STOPPING, fault)  # refused = an operator stop is already in progress

    def teardown(self, fault: str) -> str:
        ctx = self.ctx
        self.pipeline.stop(timeout_s=self.pipeline.hard_ns / 1e9 + 2.0)
        if self.labels is not None:
            self.labels.stop()
        stats: dict[str, Any] = {}
        path = self.path
        try:
            path = Path(self.writer.close())
            stats = dict(self.writer.stats())  # after the close: what the file holds
        except Exception as exc:  # noqa: BLE001
            log.exception("closing the session failed")
            fault = fault or f"closing the session failed: {exc}"
        self.path = path
        why = _writer_stopped(self.writer)
        if why and not fault:
            fault = self._storage_reason(why)
        if fault.startswith("controller"):
            ctx.mark_down("controller")
        for role in self.pipeline.down_roles():
            ctx.mark_down(role)
        # "triggers" is what the closed file holds (a writer stopped by the disk holds fewer than fired)
        written = stats.get("written")
        summary = {"row": self.row, "session": str(path),
                   "triggers": self.index if written is None else int(written), "fired": self.index,
                   "submitted": self.pipeline.submitted, "dropped": stats.get("dropped", 0),
                   "written": stats.get("written"), "stopped_reason": fault or "stopped by operator",
                   "plants": len(self.plants)}
        ctx.scan_closed(summary)
        ctx.transition(State.FAULT if fault else State.IDLE, fault or "stopped by operator")
        ctx.event("info" if not fault else "error", "daemon",
                  f"scan of row {self.row} closed: {self.index} triggers in {path}")
        ctx.scan_ended(self)
        self._done.set()
        return fault

    def _controller_faults(self) -> None:
        # EVT lines and garbled lines the controller's transport collected since the last trigger.
        if not isinstance(self.controller, FaultReporting):
            return
        try:
            faults = self.controller.take_faults()
        except DeviceError:
            return
        for f in faults:
            if isinstance(f, Exception):
                self.ctx.event("warning", "controller", f"garbled line from the controller: {f}")
            else:
                self.ctx.event("warning", "controller",
                               f"controller reports {getattr(f, 'name', f.code)}: {f.text}")

    def _storage_reason(self, why: str) -> str:
        s, where = self.ctx.cfg.storage, self.ctx.session_dir
        if why == "disk-low":
            return (f"storage: disk-low, less than storage.min_free_mb = {s.min_free_mb} MB (plus room for the "
                    f"next triggers) free in {where}; free some space, then `rigd scan start` again")
        if why == "disk-full":
            return (f"storage: disk-full, {where} filled up between checks; the session is closed "
                    f"with every committed trigger; free some space, then `rigd scan start` again")
        err = getattr(self.writer, "error", None)
        first = str(err).strip().splitlines()[0] if err and str(err).strip() else ""
        return f"storage: {why}" + (f" ({type(err).__name__}: {first[:200]})" if err else "")

    # -- reporting -----------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        w: dict[str, Any] = {}
        try:
            w = dict(self.writer.stats())
        except Exception as exc:  # noqa: BLE001
            w = {"error": str(exc)}
        p = self.pipeline
        return {"row": self.row, "operator": self.operator, "session": str(self.path), "mode": self.mode,
                "triggers": self.index, "rate_hz": self.triggers.rate.hz(), "target_hz": self.target_hz,
                "late_triggers": self.scheduler.late if self.scheduler else 0,
                "skipped_slots": self.scheduler.skipped if self.scheduler else 0,
                "queue_depth": w.get("queue_depth"), "dropped": w.get("dropped", 0), "writer": w,
                "pipeline_pending": p.pending(), "rigs": p.rig_summary(),
                "plants_seen": len(self.plants),
                "qr": self.labels.status() if self.labels is not None else None}

    def device_health(self) -> dict[str, dict[str, Any]]:
        """Per camera (the pipeline's view) plus the controller's errors and line counters."""
        out = self.pipeline.health()
        c = self.controller.counters if isinstance(self.controller, FaultReporting) else {}
        out["controller"] = {"errors": self.controller_errors, "counters": c if isinstance(c, dict) else {}}
        return out

    def hz(self) -> dict[str, Any]:
        return {"row": self.row, "trigger_hz": self.triggers.rate.hz(), "target_hz": self.target_hz,
                "devices": self.pipeline.frame_rates()}

    def jitter(self) -> dict[str, Any]:
        return {"row": self.row, "mode": self.mode,
                "lateness_ms": self.lateness.summary(),
                "trigger_interval_ms": self.triggers.series.summary(),
                "controller_interval_ms": self.controller_intervals.series.summary(),
                "skipped_slots": self.scheduler.skipped if self.scheduler else 0,
                "skew_us": self.pipeline.skew_summary(),
                "frame_interval_ms": self.pipeline.frame_intervals()}


def _writer_stopped(writer: Any) -> str:
    """Why the writer stopped on its own (disk low, write error); "" while it runs or after a normal close."""
    why = getattr(writer, "stopped_reason", None)
    if why and why != "closed":
        return str(why)
    return ""
