"""Serial transport for the trigger controller: pyserial + one reader thread.

The reader splits the byte stream into lines, matches ``OK``/``ERR`` replies to the
waiting command by its sequence number, and puts ``TRIG`` lines into a bounded queue
(overflow is counted). ``EVT`` lines and garbled lines go to a bounded fault log the
caller drains; the stream carries on after either.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import serial

from drivers.errors import DeviceDisconnected, DeviceError, DeviceNotFound, DeviceRefused, DeviceTimeout, ProtocolError
from drivers.trigger import protocol as P

Tap = Callable[[str, bytes, int], None]  # (direction "h2d"|"d2h", line without "\n", host monotonic ns)

UDEV_HINT = ("check the cable and the port name; the udev rule systemd/99-rigd.rules gives /dev/rigd-trigger, "
             "and the user needs the 'dialout' group")


@dataclass
class Counters:
    garbled: int = 0  # lines that failed to parse (ProtocolError)
    dropped_events: int = 0  # TRIG lines lost because the event queue was full
    trig_gaps: int = 0  # triggers missing from the controller's trig_seq sequence
    line_gaps: int = 0  # controller lines missing from its line sequence (includes garbled ones)
    stray_replies: int = 0  # replies for no waiting command (e.g. after a timeout)
    device_events: int = 0  # EVT lines received
    timeouts: int = 0
    rejected_host_lines: int = 0  # "ERR -" replies: a host line arrived garbled beyond its seq

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class _Pending:
    verb: str
    done: threading.Event = field(default_factory=threading.Event)
    result: object = None  # Ack | Err | TrigEvent (FIRE) | DeviceError


@dataclass(frozen=True)
class Received:
    """A TRIG line as it arrived: the parsed message and the host time of its arrival."""

    msg: P.TrigEvent
    t_host_ns: int


class SerialTransport:
    def __init__(self, port: str, baud: int = P.BAUD, *, timeout_s: float = 1.0, name: str = "controller",
                 event_queue_size: int = 4096, fault_log_size: int = 256, tap: Tap | None = None):
        self.port, self.baud, self.timeout_s, self.name = port, baud, timeout_s, name
        self.tap = tap
        self.counters = Counters()
        self._events: deque[Received] = deque()
        self._events_max = event_queue_size
        self._faults: deque[P.DeviceEvent | P.Err | ProtocolError] = deque(maxlen=fault_log_size)
        self._cond = threading.Condition()
        self._pending: dict[int, _Pending] = {}
        self._claims: dict[int, _Pending] = {}  # trig_seq -> FIRE waiting for its TRIG line
        self._seq = 0
        self._write_lock = threading.Lock()
        self._ser: serial.Serial | None = None
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self._dead: DeviceError | None = None
        self._dead_why = ""
        self._last_lseq: int | None = None
        self._last_trig: int | None = None

    # --- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        self.close()
        try:
            ser = serial.Serial(self.port, self.baud, timeout=0.05, write_timeout=self.timeout_s, exclusive=True)
        except serial.SerialException as exc:
            code = getattr(exc, "errno", None)
            if code in (errno.EAGAIN, errno.EBUSY):
                raise DeviceError(f"{self.port} is in use by another program ({exc})", device=self.name) from exc
            why = os.strerror(code) if code else str(exc)
            raise DeviceNotFound(f"cannot open {self.port}: {why}", device=self.name) from exc
        except (OSError, ValueError) as exc:
            raise DeviceNotFound(f"cannot open {self.port}: {exc}", device=self.name) from exc
        try:
            ser.reset_input_buffer()  # stale bytes from before we opened
        except (serial.SerialException, OSError) as exc:
            ser.close()
            raise DeviceDisconnected(f"{self.port} failed right after opening: {exc}", device=self.name) from exc
        self._ser = ser
        self._stop.clear()
        self._dead = None
        self._last_lseq = self._last_trig = None
        self._reader = threading.Thread(target=self._read_loop, name=f"{self.name}-reader", daemon=True)
        self._reader.start()
        self._write(b"\n")  # ends any half line the controller holds from before

    def close(self) -> None:
        self._stop.set()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=2.0)
        self._reader = None
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass
            self._ser = None
        self._fail_all(DeviceDisconnected("port closed", device=self.name), "port closed")

    @property
    def is_open(self) -> bool:
        return self._ser is not None and self._dead is None

    # --- commands --------------------------------------------------------------------------------
    def request(self, verb: str, *args: object, timeout_s: float | None = None) -> P.Ack | Received:
        """Send one command and wait for its reply; ``FIRE`` waits for its TRIG line as well."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        with self._cond:
            if self._dead is not None:
                raise DeviceDisconnected(self._dead_why, device=self.name)
            if self._ser is None:
                raise DeviceDisconnected("port not open", device=self.name)
            seq = self._seq
            self._seq = (self._seq + 1) % P.SEQ_MOD
            pend = _Pending(verb)
            self._pending[seq] = pend
        try:
            self._write(P.frame(seq, verb, *args))
            if not pend.done.wait(timeout_s):
                self.counters.timeouts += 1
                raise DeviceTimeout(f"no reply to {verb} (seq {seq}) within {timeout_s:g} s", device=self.name)
        finally:
            with self._cond:
                self._pending.pop(seq, None)
                for k in [k for k, v in self._claims.items() if v is pend]:
                    del self._claims[k]
        res = pend.result
        if isinstance(res, P.Err):
            raise DeviceRefused(f"{verb} refused: ERR {res.code} ({res.name}) {res.text}".rstrip(),
                                code=res.code, device=self.name)
        if isinstance(res, DeviceError):
            raise res
        assert isinstance(res, (P.Ack, Received))
        if verb == "RESET":
            self._last_trig = None
        return res

    def _write(self, data: bytes) -> None:
        ser = self._ser
        if ser is None:
            raise DeviceDisconnected("port not open", device=self.name)
        try:
            with self._write_lock:
                if self.tap and data.strip():  # before the write, so a log never shows a reply first
                    self.tap("h2d", data.rstrip(b"\n"), time.monotonic_ns())
                ser.write(data)
        except serial.SerialTimeoutException as exc:
            raise DeviceTimeout(f"write to {self.port} timed out", device=self.name) from exc
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            raise DeviceDisconnected(f"write to {self.port} failed: {exc}", device=self.name) from exc

    # --- events ----------------------------------------------------------------------------------
    def next_event(self, timeout_s: float) -> Received | None:
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while not self._events:
                if self._dead is not None:
                    raise DeviceDisconnected(self._dead_why, device=self.name)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._events.popleft()

    def take_faults(self) -> list[P.DeviceEvent | P.Err | ProtocolError]:
        with self._cond:
            out = list(self._faults)
            self._faults.clear()
            return out

    # --- reader thread ---------------------------------------------------------------------------
    def _read_loop(self) -> None:
        splitter = P.LineSplitter()
        ser = self._ser
        while not self._stop.is_set() and ser is not None:
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._stop.is_set():
                    why = f"{self.port} went away ({exc}); {UDEV_HINT}"
                    self._fail_all(DeviceDisconnected(why, device=self.name), why)
                return
            if not data:
                continue
            t_ns = time.monotonic_ns()
            for item in splitter.feed(data):
                if isinstance(item, ProtocolError):
                    self._garbled(item)
                    continue
                if self.tap:
                    self.tap("d2h", item, t_ns)
                try:
                    msg = P.parse_controller_line(item)
                except ProtocolError as exc:
                    self._garbled(exc)
                    continue
                self._route(msg, t_ns)

    def _garbled(self, exc: ProtocolError) -> None:
        with self._cond:
            self.counters.garbled += 1
            self._faults.append(exc)

    def _route(self, msg: P.Message, t_ns: int) -> None:
        with self._cond:
            if self._last_lseq is not None:
                gap = (msg.lseq - self._last_lseq - 1) % P.SEQ_MOD
                self.counters.line_gaps += gap
            self._last_lseq = msg.lseq
            if isinstance(msg, (P.Ack, P.Err)):
                if msg.cmd_seq is None:
                    # "ERR -": a host line the controller could not even read the seq of. Which
                    # command it was is unknowable; that command, if any, will time out.
                    self.counters.rejected_host_lines += 1
                    self._faults.append(msg)
                    return
                pend = self._pending.get(msg.cmd_seq)
                if pend is None or pend.done.is_set():
                    self.counters.stray_replies += 1
                    return
                if isinstance(msg, P.Ack) and pend.verb == "FIRE" and not isinstance(pend.result, P.Ack):
                    try:
                        trig = int(msg.args[0])
                    except (IndexError, ValueError):
                        pend.result = ProtocolError("FIRE reply lacks the trigger seq", device=self.name)
                        pend.done.set()
                        return
                    pend.result = msg
                    self._claims[trig] = pend  # completed by the TRIG line with this seq
                    return
                pend.result = msg
                pend.done.set()
            elif isinstance(msg, P.TrigEvent):
                if self._last_trig is not None:
                    self.counters.trig_gaps += (msg.trig_seq - self._last_trig - 1) % P.TRIG_SEQ_MOD
                self._last_trig = msg.trig_seq
                claim = self._claims.pop(msg.trig_seq, None)
                if claim is not None:
                    claim.result = Received(msg, t_ns)
                    claim.done.set()
                    return
                if len(self._events) >= self._events_max:
                    self.counters.dropped_events += 1
                    return
                self._events.append(Received(msg, t_ns))
                self._cond.notify_all()
            elif isinstance(msg, P.DeviceEvent):
                self.counters.device_events += 1
                if msg.code == P.V_BOOT:
                    self._last_trig = None
                self._faults.append(msg)

    def _fail_all(self, err: DeviceError, why: str) -> None:
        with self._cond:
            if self._dead is None:
                self._dead, self._dead_why = err, why
            for pend in list(self._pending.values()):
                if not pend.done.is_set():
                    pend.result = err
                    pend.done.set()
            self._cond.notify_all()
