"""The daemon: devices + pipeline + scheduler + state machine + control socket, tied together.

In-process use (tests, the demo)::

    d = Daemon(cfg, device_factory=factory, session_dir=tmp, socket_path=tmp / "rigd.sock")
    d.start()                       # control socket up; devices are opened at scan start
    d.scan_start(row="R12")         # or over the socket: rigd scan start --row R12
    ...
    d.scan_stop(); d.stop()

``run()`` is the systemd main loop (READY=1, WATCHDOG=1, STATUS=…, STOPPING=1);
``request_stop()`` is what the SIGTERM/SIGINT handlers call.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from drivers.clock import REAL_CLOCK, Clock
from drivers.errors import DeviceError
from rigd.config import TimeTrigger, TrolleyConfig
from rigd.daemon import protocol as P
from rigd.daemon.control import CommandError, ControlServer, PeerPolicy
from rigd.daemon.notify import Notifier
from rigd.daemon.pipeline import Pipeline, QRWorker
from rigd.daemon.qrproc import QRDecoder
from rigd.daemon.rigs import DeviceFactory, DeviceSpec, bring_up, build_devices, camera_role, safe_close
from rigd.daemon.scheduler import ControllerTimeSource, DistanceSource, TimeScheduler, TimeSource
from rigd.daemon.state import IllegalTransition, State, StateMachine
from rigd.daemon.stats import IntervalStats, Series
from rigd.session.writer import below_floor, default_free_bytes, writer_options

log = logging.getLogger("rigd.daemon")

class Daemon:
    """The acquisition daemon, constructible in-process.

    - ``device_factory(spec) -> device`` builds each device (default: the real drivers from the
      config, :func:`rigd.daemon.rigs.default_factory`); ``devices={role: obj}`` injects objects.
    - ``clock`` drives the time-mode schedule only (a ``VirtualClock`` makes trigger times
      deterministic, but then someone must ``advance()`` it); frame deadlines and host times are
      always the real monotonic clock, which is what the drivers stamp frames with.
    - ``session_dir`` overrides ``storage.directory``; ``writer_factory``/``writer_kwargs`` reach
      the :class:`~rigd.session.SessionWriter`; ``free_bytes(dir) -> int`` replaces the free-space
      query (status, scan start and the writer's disk check).
    - ``socket_path``: None = ``control.socket``, a path, or False for no control socket.
    - ``qr=False`` skips label decoding; ``qr_in_process=True`` decodes in a thread instead of the
      worker process (slower trigger timing, see docs/control-protocol.md).
    """

    def __init__(self, cfg: TrolleyConfig, *, device_factory: DeviceFactory | None = None,
                 devices: Mapping[str, Any] | None = None, clock: Clock = REAL_CLOCK,
                 session_dir: str | os.PathLike[str] | None = None,
                 writer_factory: Callable[..., Any] | None = None, writer_kwargs: Mapping[str, Any] | None = None,
                 free_bytes: Callable[[Path], int] | None = None,
                 socket_path: str | os.PathLike[str] | None | bool = None, peer_policy: PeerPolicy | None = None,
                 notifier: Notifier | None = None, utc_ns: Callable[[], int] = time.time_ns,
                 late_grace_s: float | None = None, controller_failures_to_fault: int = 3,
                 qr: bool = True, qr_in_process: bool = False, open_timeout_s: float | None = None):
        self.cfg = cfg
        self.clock, self.utc_ns = clock, utc_ns
        self.session_dir = Path(session_dir) if session_dir is not None else Path(cfg.storage.directory)
        self._writer_factory = writer_factory
        self._writer_kwargs = dict(writer_kwargs or {})
        self.free_bytes = free_bytes or default_free_bytes
        if free_bytes is not None:
            self._writer_kwargs.setdefault("free_bytes", free_bytes)
        self.notifier = notifier or Notifier(address="")
        self.late_grace_s = late_grace_s
        self.failures_to_fault = controller_failures_to_fault
        self.qr_enabled = qr
        self.qr_decoder = QRDecoder(in_process=qr_in_process)
        self.open_timeout_s = open_timeout_s
        self.sm = StateMachine(on_change=self._on_state)
        self.devices = build_devices(cfg, device_factory, devices)
        self._up: set[str] = set()
        self.events: deque[dict[str, Any]] = deque(maxlen=200)
        self._events_lock = threading.Lock()
        self._stop = threading.Event()
        self._scan_lock = threading.Lock()  # one scan start/stop at a time
        self._scan: _Scan | None = None
        self._last_scan_obj: _Scan | None = None
        self.last_scan: dict[str, Any] | None = None
        self.server: ControlServer | None = None
        if socket_path is not False:
            path = cfg.control.socket if socket_path in (None, True) else socket_path
            self.server = ControlServer(path, self.handle, mode=cfg.control.mode, group=cfg.control.group,
                                        policy=peer_policy, status=self.status,
                                        on_warning=lambda m: self.event("warning", "control", m))
        self.started_mono = time.monotonic()
        self.wedge_limit_s: float | None = None  # trigger loop silent this long = wedged (default 30 s / 3 intervals)

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        if self.server:
            self.server.start()
        if self.qr_enabled:
            self.qr_decoder.warm_up()
        self.event("info", "daemon", f"rigd daemon up, {len(self.devices)} devices configured")

    def stop(self, timeout_s: float = 30.0) -> None:
        """Finish the current trigger, close the session, close devices and the socket."""
        with self._scan_lock:
            scan = self._scan
        if scan is not None:
            try:
                self.scan_stop(timeout_s=timeout_s)
            except CommandError:
                pass
            scan.join(timeout_s)
        if self.server:
            self.server.stop()
        self.qr_decoder.close()
        for role, (_, dev) in self.devices.items():
            safe_close(dev)
        self._up.clear()

    def request_stop(self) -> None:
        """Signal-safe: makes :meth:`run` wind down."""
        self._stop.set()

    def run(self, stop: threading.Event | None = None) -> int:
        """Foreground main loop for systemd: READY, WATCHDOG at half WATCHDOG_USEC, STATUS, STOPPING."""
        stop = stop or self._stop
        self.start()
        n = self.notifier
        n.ready(self.status_line())
        period = n.watchdog_interval_s() or 5.0
        period = min(period, 5.0)
        try:
            while not (stop.wait(period) or self._stop.is_set()):
                if self.healthy():
                    n.watchdog()
                n.status(self.status_line())
        finally:
            n.stopping("stopping: finishing the current trigger and closing the session")
            self.stop()
        return 0

    def healthy(self) -> bool:
        """False when the trigger loop is wedged (then systemd's watchdog restarts us)."""
        scan = self._scan
        if scan is None or self.sm.state != State.SCANNING:
            return True
        limit = self.wedge_limit_s or max(30.0, 3 * scan.interval_s)
        return (time.monotonic() - scan.heartbeat) < limit

    # -- events ------------------------------------------------------------------------------
    def event(self, level: str, source: str, message: str) -> None:
        getattr(log, {"info": "info", "warning": "warning"}.get(level, "error"))("%s: %s", source, message)
        e = {"t_utc_ns": self.utc_ns(), "level": level, "source": source, "message": message}
        with self._events_lock:
            self.events.append(e)
        scan = self._scan
        if scan is not None and scan.writer is not None:
            try:
                scan.writer.event(level=level, source=source, message=message)
            except Exception:  # noqa: BLE001 - a closed writer must not break event logging
                pass

    def _on_state(self, old: State, new: State, reason: str) -> None:
        self.notifier.status(self.status_line())

    # -- commands ----------------------------------------------------------------------------
    def handle(self, req: P.Request) -> Any:
        a = req.args
        if req.cmd == "scan.start":
            row = a.get("row")
            return self.scan_start(row=row, operator=a.get("operator") or "", note=a.get("note") or "",
                                   max_triggers=a.get("max_triggers"))
        if req.cmd == "scan.stop":
            return self.scan_stop()
        if req.cmd == "scan.pause":
            return self.scan_pause()
        if req.cmd == "scan.resume":
            return self.scan_resume()
        if req.cmd == "status":
            return self.status()
        if req.cmd == "hz":
            return self.hz()
        if req.cmd == "jitter":
            return self.jitter()
        if req.cmd == "ping":
            return {"pong": True, "pid": os.getpid()}
        raise CommandError(P.UNKNOWN_COMMAND, f"unknown command {req.cmd!r}")

    def scan_start(self, row: Any, operator: str = "", note: str = "",
                   max_triggers: Any = None) -> dict[str, Any]:
        from rigd.daemon.args import ArgsError, validate

        try:  # the same rules as the socket's (Python callers reach this directly)
            validate("scan.start", {"row": row, "operator": operator, "note": note, "max_triggers": max_triggers})
        except ArgsError as exc:
            raise CommandError(P.BAD_ARGS, str(exc)) from None
        with self._scan_lock:
            current = self._scan
            try:
                self.sm.check("scan.start", row=current.row if current else "")
                self.sm.to(State.STARTING)
            except IllegalTransition as exc:
                raise CommandError(P.ILLEGAL_STATE, exc.message) from None
            scan = _Scan(self, row, operator, note, max_triggers=max_triggers)
            try:
                scan.prepare()
            except CommandError as exc:
                scan.abort()
                self.sm.to(State.FAULT if exc.code == P.DEVICE else State.IDLE, exc.message)
                raise
            except Exception as exc:
                scan.abort()
                if not hasattr(exc, "message"):
                    log.exception("scan start failed")
                msg = getattr(exc, "message", None) or f"{type(exc).__name__}: {exc}"
                self.sm.to(State.FAULT, f"scan start failed: {msg}")
                raise CommandError(P.INTERNAL if not hasattr(exc, "message") else P.BAD_ARGS,
                                   f"scan start failed: {msg}") from None
            self._scan = scan
            self.sm.to(State.SCANNING)
            scan.start()
        self.event("info", "daemon", f"scan of row {row} started: {scan.path}")
        return {"row": row, "session": str(scan.path), "mode": scan.mode, "max_triggers": max_triggers}

    def scan_stop(self, timeout_s: float = 60.0) -> dict[str, Any]:
        with self._scan_lock:
            scan = self._scan
            try:
                self.sm.check("scan.stop")
                self.sm.to(State.STOPPING, "stopped by operator", expect={State.SCANNING, State.PAUSED})
            except IllegalTransition as exc:
                raise CommandError(P.ILLEGAL_STATE, exc.message) from None
        assert scan is not None
        scan.request_stop()
        if not scan.join(timeout_s):
            raise CommandError(P.INTERNAL, f"scan did not stop within {timeout_s:g} s (see `rigd status`)")
        return self.last_scan or {}

    def scan_pause(self) -> dict[str, Any]:
        with self._scan_lock:
            try:
                self.sm.check("scan.pause")
                self.sm.to(State.PAUSED, "paused by operator", expect={State.SCANNING})
            except IllegalTransition as exc:
                raise CommandError(P.ILLEGAL_STATE, exc.message) from None
            assert self._scan is not None
            self._scan.set_paused(True)
        self.event("info", "daemon", "scan paused")
        return {"state": "paused"}

    def scan_resume(self) -> dict[str, Any]:
        with self._scan_lock:
            try:
                self.sm.check("scan.resume")
                self.sm.to(State.SCANNING, expect={State.PAUSED})
            except IllegalTransition as exc:
                raise CommandError(P.ILLEGAL_STATE, exc.message) from None
            assert self._scan is not None
            self._scan.set_paused(False)
        self.event("info", "daemon", "scan resumed")
        return {"state": "scanning"}

    # -- device bring-up ---------------------------------------------------------------------
    def bring_up_all(self) -> list[str]:
        """Open/configure/arm every device not yet up, in parallel; returns the problems."""
        problems: list[str] = []
        lock = threading.Lock()

        def one(role: str, spec: DeviceSpec, dev: Any) -> None:
            try:
                safe_close(dev)
                bring_up(spec, dev)
                with lock:
                    self._up.add(role)
            except (DeviceError, OSError, ValueError) as exc:
                safe_close(dev)
                msg = str(exc)
                with lock:
                    problems.append(msg if msg.startswith(f"{role}: ") else f"{role}: {msg}")

        threads = [threading.Thread(target=one, args=(r, s, d), daemon=True, name=f"rigd-open-{r}")
                   for r, (s, d) in self.devices.items() if r not in self._up]
        for t in threads:
            t.start()
        limit = time.monotonic() + (self.open_timeout_s or 30.0)
        for t in threads:
            t.join(max(0.0, limit - time.monotonic()))
            if t.is_alive():
                with lock:
                    problems.append(f"{t.name.removeprefix('rigd-open-')}: did not open within the time limit")
        return sorted(problems)

    # -- reporting ---------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        st, reason, since = self.sm.snapshot()
        scan = self._scan
        out: dict[str, Any] = {"state": st.value, "reason": reason, "in_state_s": round(since, 3),
                               "pid": os.getpid(), "uptime_s": round(time.monotonic() - self.started_mono, 1),
                               "devices": {r: {"up": r in self._up} for r in self.devices}}
        try:
            out["disk_free_mb"] = round(self.free_bytes(self.session_dir) / 1e6, 1)
        except OSError as exc:
            out["disk_free_mb"] = None
            out["disk_error"] = str(exc)
        if scan is not None:
            out.update(scan.status())
            for role, h in scan.pipeline.health().items():
                out["devices"][role].update(h)
            out["devices"]["controller"].update(scan.controller_health())
        if self.last_scan is not None:
            out["last_scan"] = self.last_scan
        with self._events_lock:
            out["events"] = list(self.events)[-10:]
        return out

    def status_line(self) -> str:
        st, reason, _ = self.sm.snapshot()
        scan = self._scan
        if scan is not None and st in (State.SCANNING, State.PAUSED):
            return f"{st.value} row {scan.row}: {scan.index} triggers"
        return f"{st.value}" + (f": {reason}" if reason else "")

    def hz(self) -> dict[str, Any]:
        scan = self._scan or self._last_scan_obj  # after a stop: the figures of the scan just ended
        if scan is None:
            return {"state": self.sm.state.value, "trigger_hz": None, "devices": {}}
        return {"state": self.sm.state.value, "row": scan.row, "trigger_hz": scan.triggers.rate.hz(),
                "target_hz": scan.target_hz,
                "devices": {r: w.frames.rate.hz() for r, w in scan.pipeline.workers.items()}}

    def jitter(self) -> dict[str, Any]:
        scan = self._scan or self._last_scan_obj
        if scan is None:
            return {"state": self.sm.state.value}
        return {"state": self.sm.state.value, "row": scan.row, "mode": scan.mode,
                "lateness_ms": scan.lateness.summary(),
                "trigger_interval_ms": scan.triggers.series.summary(),
                "controller_interval_ms": scan.controller_intervals.series.summary(),
                "skipped_slots": scan.scheduler.skipped if scan.scheduler else 0,
                "skew_us": scan.pipeline.skew.series.summary(),
                "frame_interval_ms": {r: w.frames.series.summary() for r, w in scan.pipeline.workers.items()}}


class _Scan:
    """One scan: its writer, pipeline, trigger source and trigger thread."""

    def __init__(self, d: Daemon, row: str, operator: str, note: str, max_triggers: int | None = None):
        self.d, self.row, self.operator, self.note = d, row, operator, note
        self.max_triggers = max_triggers  # stop by itself after this many triggers (None = until told)
        cfg = d.cfg
        self.mode = cfg.trigger.mode
        self.index = 0
        self.heartbeat = time.monotonic()
        self.writer: Any = None
        self.path: Path | None = None
        self.scheduler: TimeScheduler | None = None
        self.triggers = IntervalStats()             # host time between triggers
        self.controller_intervals = IntervalStats()  # controller µs clock between triggers
        self.lateness = Series()
        self.controller_errors = 0
        self.controller_consecutive = 0
        self.plants: dict[int, dict[str, Any]] = {}  # slot -> plant row
        self.qr: QRWorker | None = None
        self.tracker: Any = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._paused = False
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        self.stopped_reason = ""
        if isinstance(cfg.trigger, TimeTrigger):
            self.interval_s = cfg.trigger.interval_s
            self.target_hz = 1.0 / cfg.trigger.interval_s
        else:
            self.interval_s = 10.0  # unknown: depends on the trolley's speed
            self.target_hz = None

    # -- setup -------------------------------------------------------------------------------
    def prepare(self) -> None:
        d, cfg = self.d, self.d.cfg
        self.prepare_utc_ns = d.utc_ns()
        d.session_dir.mkdir(parents=True, exist_ok=True)
        low = below_floor(d.session_dir, cfg.storage.min_free_mb, d.free_bytes)  # before opening any device
        if low:
            raise CommandError(P.BAD_ARGS, f"{low}; free some space")
        problems = d.bring_up_all()
        if problems:
            raise CommandError(P.DEVICE, "devices not answering: " + "; ".join(problems))
        ctl = d.devices["controller"][1]
        self.controller = ctl
        try:
            for rig in cfg.rigs:
                ctl.set_flash(rig.flash.channel, rig.flash.pulse_us)
        except DeviceError as exc:
            d._up.discard("controller")
            raise CommandError(P.DEVICE, f"controller refused the flash settings: {exc}") from None
        ident = _safe_identity(ctl)
        for role, (_, dev) in d.devices.items():  # what exactly scanned this row, into the session's events
            i = _safe_identity(dev)
            d.event("info", role, "identity: " + " ".join(str(i[k]) for k in ("model", "serial", "firmware")
                                                          if i.get(k)))
        if isinstance(cfg.trigger, TimeTrigger) and cfg.trigger.clock == "controller":
            self.ticks_per_mm = float(ident.get("ticks_per_mm") or 1.0)
            self.source: Any = ControllerTimeSource(ctl, round(cfg.trigger.interval_s * 1e6), REAL_CLOCK, d.utc_ns,
                                                    idle_check_s=max(2.0, 2 * cfg.controller.timeout_s))
        elif isinstance(cfg.trigger, TimeTrigger):
            self.ticks_per_mm = float(ident.get("ticks_per_mm") or 1.0)
            self.scheduler = TimeScheduler(int(cfg.trigger.interval_s * 1e9), d.clock)
            self.source = TimeSource(ctl, self.scheduler, d.utc_ns)
        else:
            self.ticks_per_mm = cfg.trigger.ticks_per_mm
            dev_tpm = ident.get("ticks_per_mm")
            if dev_tpm and abs(float(dev_tpm) - self.ticks_per_mm) > 1e-6:
                d.event("warning", "controller", f"controller reports {dev_tpm} ticks/mm, config says "
                                                 f"{self.ticks_per_mm}: positions use the config value")
            self.source = DistanceSource(ctl, cfg.trigger.interval_ticks, REAL_CLOCK, d.utc_ns,
                                         idle_check_s=max(2.0, 2 * cfg.controller.timeout_s))
        self.writer = self._make_writer(ident)
        self.path = Path(getattr(self.writer, "path", "") or d.session_dir)
        with d._events_lock:
            early = [e for e in d.events if e["t_utc_ns"] >= self.prepare_utc_ns]
        for e in early:  # what happened while the devices were checked belongs in the file too
            self.writer.event(level=e["level"], source=e["source"], message=e["message"])
        if d.qr_enabled and cfg.rigs:
            from rigd.plants import PlantTracker

            self.tracker = PlantTracker()
            self.qr = QRWorker(self._qr_process, on_skip=self._qr_skip)
        cameras = {r: v for r, v in d.devices.items() if r != "controller"}
        self.pipeline = Pipeline(cameras, cfg.rigs, frame_deadline_s=cfg.capture.frame_deadline_s,
                                 late_grace_s=d.late_grace_s, reconnect_max_s=cfg.capture.reconnect_max_s,
                                 ticks_per_mm=self.ticks_per_mm, event=d.event, submit=self.writer.submit,
                                 qr=self.qr, qr_rig=cfg.rigs[0].name, clock=REAL_CLOCK)
        for w in self.pipeline.workers.values():
            w.mark_up()

    def abort(self) -> None:
        """Undo a half-done prepare(): close the session file if it was opened."""
        if self.writer is not None:
            try:
                self.writer.close()
            except Exception:  # noqa: BLE001
                log.exception("closing the aborted session failed")

    def _calibration(self):
        """The calibration in force (config ``calibration``), parsed once with its own model, or None."""
        path = self.d.cfg.calibration
        if path is None:
            return None
        from rigd.config import calibration_problem, load_calibration_for

        try:
            return load_calibration_for(path, [r.name for r in self.d.cfg.rigs])
        except ValueError as exc:
            raise CommandError(P.BAD_ARGS, f"calibration: {calibration_problem(exc)} (fix `calibration` in the "
                                           "config, or run `rigd calibrate solve` again)") from None

    def _make_writer(self, controller_identity: dict[str, Any]) -> Any:
        import json

        from rigd.session import RigSpec, SessionSpec, SessionWriter
        from rigd.session.layout import TOF_SHAPE

        d, cfg = self.d, self.d.cfg
        rigs = []
        for rig in cfg.rigs:
            ids = {k: _safe_identity(d.devices[camera_role(rig.name, k)][1]) for k in ("colour", "tof")}
            rigs.append(RigSpec(name=rig.name, height_cm=rig.height_cm,
                                colour_shape=(rig.colour.height, rig.colour.width, 3), tof_shape=TOF_SHAPE,
                                identities_json=json.dumps(ids, default=str),
                                modulation_frequency=rig.tof.modulation_frequency))
        interval = cfg.trigger.interval_s if isinstance(cfg.trigger, TimeTrigger) else cfg.trigger.interval_mm
        cal = self._calibration()
        spec = SessionSpec(row_id=self.row, operator=self.operator, note=self.note,
                           config_json=cfg.snapshot_json(), calibration_json=cal.to_json() if cal else None,
                           calibration_id=cal.id if cal else None, calibration_date=cal.date if cal else None,
                           trigger_mode=self.mode, compression=cfg.storage.compression,
                           interval=interval, rigs=rigs, depthcam=cfg.depthcam is not None)
        factory = d._writer_factory or SessionWriter
        w = factory(d.session_dir, spec, **writer_options(cfg.storage), **d._writer_kwargs)
        w.start()
        return w

    # -- QR ------------------------------------------------------------------------------------
    def _qr_process(self, index: int, image: Any) -> None:
        from rigd.plants import SeenCode, TriggerLabels

        try:
            rep = self.d.qr_decoder.decode(image)
        except Exception:
            self._qr_skip(index)  # the tracker must still see this trigger
            raise
        rig = self.d.cfg.rigs[0].name
        labels = TriggerLabels(index, tuple(SeenCode(t, rig, q) for t, q in rep.codes), rep.detected_but_unread)
        self._plants_apply(self.tracker.observe(labels))

    def _qr_skip(self, index: int) -> None:
        # Every trigger must reach the tracker (it applies them in order): no frame / no time = no label seen.
        from rigd.plants import TriggerLabels

        self._plants_apply(self.tracker.observe(TriggerLabels(index)))

    def _plants_apply(self, events: list) -> None:
        for ev in events:
            self.d.event(*ev)
        for slot, row in self.tracker.take_changed():
            # Keyed by slot: an unknown-N plant folded back into its neighbour comes back blank.
            if row.plant_id:
                self.plants[slot] = {"slot": slot, **row.__dict__}
            else:
                self.plants.pop(slot, None)
            try:
                self.writer.set_plant(slot, row.plant_id, row.rig, row.first_trigger, row.last_trigger,
                                      row.decode_count, row.quality)
            except Exception as exc:  # noqa: BLE001 - e.g. more plants than the file has slots
                self.d.event("error", "plants", f"could not record plant {row.plant_id}: {exc}")

    # -- running -------------------------------------------------------------------------------
    def start(self) -> None:
        self.pipeline.start()
        if self.qr:
            self.qr.start()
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
                    fault = self._controller_failed(exc)
                    if fault:
                        break
                    continue
                if fired is None:
                    continue
                self.controller_consecutive = 0
                self._record(fired)
                why = _writer_stopped(self.writer)
                if why:
                    fault = self._storage_reason(why)
                    break
                if self.max_triggers is not None and self.index >= self.max_triggers:
                    self._stop_at_limit()
                    break
        except Exception as exc:  # noqa: BLE001
            log.exception("trigger loop crashed")
            fault = f"trigger loop: {type(exc).__name__}: {exc}"
        finally:
            self._finish(fault)

    def _stop_at_limit(self) -> None:
        """The scan asked for a fixed number of triggers and has them: stop like an operator stop."""
        self.d.event("info", "daemon", f"scan reached its {self.max_triggers} triggers")
        try:
            self.d.sm.to(State.STOPPING, f"reached {self.max_triggers} triggers",
                         expect={State.SCANNING, State.PAUSED})
        except IllegalTransition:
            pass  # an operator stop got there first

    def _storage_reason(self, why: str) -> str:
        s = self.d.cfg.storage
        if why == "disk-low":
            return (f"storage: disk-low, less than storage.min_free_mb = {s.min_free_mb} MB (plus room for the "
                    f"next triggers) free in {self.d.session_dir}; free some space, then `rigd scan start` again")
        if why == "disk-full":
            return (f"storage: disk-full, {self.d.session_dir} filled up between checks; the session is closed "
                    f"with every committed trigger; free some space, then `rigd scan start` again")
        err = getattr(self.writer, "error", None)
        first = str(err).strip().splitlines()[0] if err and str(err).strip() else ""
        return f"storage: {why}" + (f" ({type(err).__name__}: {first[:200]})" if err else "")

    def _record(self, fired) -> None:
        i = self.index
        self.index += 1
        self.triggers.mark(fired.t_monotonic_ns)
        self.controller_intervals.mark(fired.event.t_us * 1000)
        self.lateness.add(fired.late_ns / 1e6)
        self._controller_faults()
        if fired.skipped_before:
            self.d.event("warning", "scheduler", f"trigger {i}: cycle overran, {fired.skipped_before} "
                                                 "time slot(s) skipped")
        self.pipeline.dispatch(i, fired)

    def _controller_faults(self) -> None:
        # EVT lines and garbled lines the controller's transport collected since the last trigger.
        take = getattr(self.controller, "take_faults", None)
        if take is None:
            return
        try:
            faults = take()
        except DeviceError:
            return
        for f in faults:
            if hasattr(f, "code") and hasattr(f, "text") and not isinstance(f, Exception):
                self.d.event("warning", "controller", f"controller reports {getattr(f, 'name', f.code)}: {f.text}")
            else:
                self.d.event("warning", "controller", f"garbled line from the controller: {f}")

    def _controller_failed(self, exc: DeviceError) -> str:
        self.controller_errors += 1
        self.controller_consecutive += 1
        n = self.controller_consecutive
        self.d.event("error", "controller", f"{type(exc).__name__}: {exc} ({n} in a row)")
        if n >= self.d.failures_to_fault:
            return f"controller not answering: {exc}"
        try:
            self.controller.reconnect(attempts=2)
            self.d.event("info", "controller", "reconnected")
            if self.mode == "distance":
                self.controller.arm()
        except DeviceError as exc2:
            self.d.event("error", "controller", f"reconnect failed: {exc2}")
        return ""

    def _finish(self, fault: str) -> None:
        d = self.d
        if fault:
            self.stopped_reason = fault
            d.event("error", "daemon", f"scan stopped: {fault}")
            try:
                d.sm.to(State.STOPPING, fault)
            except IllegalTransition:
                pass  # an operator stop is already in progress
        try:
            self.source.end()
        except (DeviceError, Exception):  # noqa: BLE001 - the controller may be the thing that failed
            pass
        self.pipeline.stop(timeout_s=self.pipeline.hard_ns / 1e9 + 2.0)
        if self.qr:
            self.qr.stop()
            self._plants_apply(self.tracker.flush())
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
            d._up.discard("controller")  # re-opened at the next scan start
        for role, w in self.pipeline.workers.items():
            if not w.up:
                d._up.discard(role)
        # "triggers" is what the closed file holds (a writer stopped by the disk holds fewer than fired)
        written = stats.get("written")
        d.last_scan = {"row": self.row, "session": str(path),
                       "triggers": self.index if written is None else int(written), "fired": self.index,
                       "submitted": self.pipeline.submitted, "dropped": stats.get("dropped", 0),
                       "written": stats.get("written"), "stopped_reason": fault or "stopped by operator",
                       "plants": len(self.plants)}
        try:
            d.sm.to(State.FAULT if fault else State.IDLE, fault or "stopped by operator")
        except IllegalTransition:
            pass
        d.event("info" if not fault else "error", "daemon",
                f"scan of row {self.row} closed: {self.index} triggers in {path}")
        with d._scan_lock:
            if d._scan is self:
                d._scan = None
                d._last_scan_obj = self
        self._done.set()

    # -- reporting -----------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        w: dict[str, Any] = {}
        try:
            w = dict(self.writer.stats())
        except Exception as exc:  # noqa: BLE001
            w = {"error": str(exc)}
        return {"row": self.row, "operator": self.operator, "session": str(self.path), "mode": self.mode,
                "triggers": self.index, "rate_hz": self.triggers.rate.hz(), "target_hz": self.target_hz,
                "late_triggers": self.scheduler.late if self.scheduler else 0,
                "skipped_slots": self.scheduler.skipped if self.scheduler else 0,
                "queue_depth": w.get("queue_depth"), "dropped": w.get("dropped", 0), "writer": w,
                "pipeline_pending": self.pipeline.assembler.pending(),
                "rigs": {k: dict(v) for k, v in self.pipeline.rig_counts.items()},
                "plants_seen": len(self.plants),
                "qr": {"done": self.qr.done, "skipped": self.qr.skipped, "errors": self.qr.errors} if self.qr else None}

    def controller_health(self) -> dict[str, Any]:
        c = getattr(self.controller, "counters", {})
        return {"errors": self.controller_errors, "counters": c if isinstance(c, dict) else {}}


def _safe_identity(dev: Any) -> dict[str, Any]:
    try:
        return dev.identity().as_dict()
    except Exception:  # noqa: BLE001
        return {}


def _writer_stopped(writer: Any) -> str:
    """Why the writer stopped on its own (disk low, write error); "" while it runs or after a normal close."""
    why = getattr(writer, "stopped_reason", None)
    if why and why != "closed":
        return str(why)
    return ""
