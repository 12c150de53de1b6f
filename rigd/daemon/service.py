"""The daemon: devices, state machine, control socket and sd_notify; scans run in rigd.daemon.scan.

A scan (runner + engine + frame handlers, :mod:`rigd.daemon.scan`) sees the daemon only as a
:class:`rigd.daemon.scan.ScanContext`; the methods under "what a scan may use" are that interface.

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
from drivers.contract import Camera, Controller
from drivers.errors import DeviceError
from rigd.config import TrolleyConfig
from rigd.daemon import protocol as P
from rigd.daemon.control import CommandError, ControlServer, PeerPolicy
from rigd.daemon.notify import Notifier
from rigd.daemon.labels import LabelPath
from rigd.daemon.qrproc import QRDecoder
from rigd.daemon.rigs import DeviceFactory, DeviceSpec, bring_up, build_devices, safe_close
from rigd.daemon.scan import Scan
from rigd.daemon.state import IllegalTransition, State, StateMachine
from rigd.session.writer import default_free_bytes, writer_options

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
        self._scan: Scan | None = None
        self._last_scan_obj: Scan | None = None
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
            scan = Scan(self, row, operator, note, max_triggers=max_triggers)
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
            for role, h in scan.device_health().items():
                out["devices"][role].update(h)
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
        return {"state": self.sm.state.value, **scan.hz()}

    def jitter(self) -> dict[str, Any]:
        scan = self._scan or self._last_scan_obj
        if scan is None:
            return {"state": self.sm.state.value}
        return {"state": self.sm.state.value, **scan.jitter()}

    # -- what a scan may use of the daemon (rigd.daemon.scan.ScanContext) ------------------------
    def events_since(self, t_utc_ns: int) -> list[dict[str, Any]]:
        with self._events_lock:
            return [e for e in self.events if e["t_utc_ns"] >= t_utc_ns]

    def cameras(self) -> dict[str, tuple[DeviceSpec, Camera]]:
        return {r: v for r, v in self.devices.items() if v[0].kind != "controller"}

    def controller(self) -> Controller:
        return self.devices["controller"][1]

    def identities(self) -> dict[str, dict[str, Any]]:
        return {role: _safe_identity(dev) for role, (_, dev) in self.devices.items()}

    def mark_down(self, role: str) -> None:
        self._up.discard(role)

    def make_writer(self, spec: Any) -> Any:
        from rigd.session import SessionWriter

        factory = self._writer_factory or SessionWriter
        w = factory(self.session_dir, spec, **writer_options(self.cfg.storage), **self._writer_kwargs)
        w.start()
        return w

    def label_path(self, rig: str, *, event: Callable[[str, str, str], None],
                   set_plant: Callable[..., None]) -> LabelPath | None:
        if not self.qr_enabled:
            return None
        return LabelPath(self.qr_decoder, rig, event=event, set_plant=set_plant)

    def transition(self, state: State, reason: str = "", expect: set[State] | None = None) -> bool:
        try:
            self.sm.to(state, reason, expect=expect)
            return True
        except IllegalTransition:
            return False

    def scan_closed(self, summary: dict[str, Any]) -> None:
        self.last_scan = summary

    def scan_ended(self, scan: Scan) -> None:
        with self._scan_lock:
            if self._scan is scan:
                self._scan = None
                self._last_scan_obj = scan


def _safe_identity(dev: Any) -> dict[str, Any]:
    try:
        return dev.identity().as_dict()
    except Exception:  # noqa: BLE001
        return {}
