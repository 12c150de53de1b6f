"""A fake trigger controller on a pseudo-terminal, speaking ``PROTOCOL.md`` byte for byte.

The real driver opens ``fake.port_path`` (``/dev/pts/N``) with pyserial. The fake simulates
a trolley's wheel encoder (``speed_mm_s`` × ``ticks_per_mm``, optional speed jitter and
scheduled stops), fires ``TRIG`` lines in time or distance mode on its own µs clock, and
confirms flashes per channel. With a :class:`~drivers.clock.VirtualClock` its time moves only
when the test advances it, so trigger times and ticks are exact. It can also replay a
recorded fixture (:mod:`drivers.trigger.replay`). Fault knobs live in :class:`Faults` and
may be changed while it runs.
"""

from __future__ import annotations

import bisect
import fcntl
import math
import os
import pty
import random
import select
import struct
import termios
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

from drivers.clock import REAL_CLOCK, Clock, VirtualClock
from drivers.errors import ProtocolError
from drivers.trigger import protocol as P
from drivers.trigger.replay import Replay

BOOT_US = 1_000_000  # controller clock at the fake's start (a real one counts from power-up)
TX_BUFFER_MAX = 64 * 1024  # bytes the fake holds for a reader that is not reading; beyond: drop lines


@dataclass
class Faults:
    drop_after_events: int | None = None  # close the pty master after this many TRIG lines (cable pulled)
    stall_after_events: int | None = None  # stop answering (and triggering) after this many TRIG lines …
    stall_s: float | None = None  # … for this many real seconds (None: until the knob is cleared)
    corrupt_byte_at: int | None = None  # one-shot: flip a byte at this offset of the next line sent
    bad_checksum_every: int = 0  # every Nth line sent carries a wrong checksum (0 = never)
    slow_s: float = 0.0  # added latency before each reply (real seconds)
    refuse: set[str] = field(default_factory=set)  # verbs answered with ERR <refuse_code>
    refuse_code: int = P.E_REFUSED
    garble_next: bool = False  # one-shot: send one garbage line before the next line
    flash_fail: set[int] = field(default_factory=set)  # flash channels that do not fire (no current sensed)


class Trolley:
    """Encoder truth: ticks as a function of the controller's µs since the fake started.

    Speed is constant per ``seg_us`` segment: ``speed × (1 + jitter·u)`` with ``u`` uniform in
    [-1, 1] from ``seed``, and 0 in segments that start inside a stop ``(start_s, duration_s)``.
    """

    def __init__(self, speed_mm_s: float, ticks_per_mm: float, *, jitter: float = 0.0,
                 stops: tuple[tuple[float, float], ...] = (), seed: int = 0, seg_us: int = 10_000):
        if not 0 <= jitter < 1:
            raise ValueError("jitter must be in [0, 1)")
        self.speed_mm_s, self.ticks_per_mm, self.jitter, self.stops = speed_mm_s, ticks_per_mm, jitter, stops
        self.seg_us = seg_us
        self._rng = random.Random(seed)
        self._rates: list[float] = []  # ticks per µs in segment i
        self._cum: list[float] = [0.0]  # ticks at the start of segment i

    def _rate(self, i: int) -> float:
        while len(self._rates) <= i:
            k = len(self._rates)
            t_s = k * self.seg_us / 1e6
            u = 2 * self._rng.random() - 1
            stopped = any(s <= t_s < s + d for s, d in self.stops)
            r = 0.0 if stopped else self.speed_mm_s * self.ticks_per_mm * (1 + self.jitter * u) / 1e6
            self._rates.append(r)
            self._cum.append(self._cum[-1] + r * self.seg_us)
        return self._rates[i]

    def ticks_at(self, t_us: int) -> int:
        if t_us <= 0:
            return 0
        i = t_us // self.seg_us
        r = self._rate(i)
        return math.floor(self._cum[i] + r * (t_us - i * self.seg_us) + 1e-9)

    def time_of_tick(self, k: int, horizon_us: int = 3_600_000_000) -> int | None:
        """First integer µs at which ``ticks_at`` reaches ``k`` (None if not within ``horizon_us``)."""
        if k <= 0:
            return 0
        while self._cum[-1] + 1e-9 < k:
            if len(self._rates) * self.seg_us > horizon_us:
                return None
            self._rate(len(self._rates))
        i = bisect.bisect_left(self._cum, k - 1e-9) - 1  # segment in which the count reaches k
        r = self._rates[i]
        t = i * self.seg_us + (max(0, math.ceil((k - self._cum[i]) / r - 1e-6)) if r > 0 else 0)
        while self.ticks_at(t) < k:  # guard against float rounding
            t += 1
        while t > 0 and self.ticks_at(t - 1) >= k:
            t -= 1
        return t


class FakeController:
    def __init__(self, speed_mm_s: float = 500.0, ticks_per_mm: float = 4.0, clock: Clock | None = None,
                 faults: Faults | None = None, *, jitter: float = 0.0, stops: tuple[tuple[float, float], ...] = (),
                 seed: int = 0, fixture: str | Path | None = None, link_path: str | Path | None = None,
                 serial: str = "FAKE0001", ticks_per_rev: int = 2048, name: str = "fake-trigger"):
        self.clock: Clock = clock or REAL_CLOCK
        self.faults = faults or Faults()
        self.trolley = Trolley(speed_mm_s, ticks_per_mm, jitter=jitter, stops=stops, seed=seed)
        self.identity = P.IdentityReply(model="RTC-4-FAKE", serial=serial, firmware="1.0.0-fake",
                                        protocol=P.PROTOCOL_VERSION, ticks_per_rev=ticks_per_rev,
                                        ticks_per_mm=ticks_per_mm, flashes=P.N_FLASHES, extra={})
        self.link_path = Path(link_path) if link_path else None
        self.name = name
        self.port_path: str | None = None
        self.replay: Replay | None = None
        if fixture is not None:
            self.replay = Replay.load(fixture)
        # Truth, for tests: every TRIG line the fake emitted, and the raw lines it received.
        self.sent_events: list[P.TrigEvent] = []
        self.received: list[bytes] = []
        self.tx_dropped = 0  # lines lost because the host did not read (TX buffer full)
        self._lock = threading.Lock()
        self._send_lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master = self._slave = -1
        self._out = bytearray()
        self._t0_ns = 0
        self._reset_state()

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> str:
        """Open the pty pair and start serving; returns (and sets) ``port_path``."""
        master, slave = pty.openpty()
        tty.setraw(slave)  # before anything is written, or the line discipline mangles it
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.port_path = os.ttyname(slave)
        if self.link_path is not None:
            tmp = self.link_path.with_name(self.link_path.name + ".tmp")
            tmp.unlink(missing_ok=True)
            os.symlink(self.port_path, tmp)
            os.replace(tmp, self.link_path)
        self._t0_ns = self.clock.monotonic_ns()
        self._reset_state()
        self._out = bytearray()
        self._send("EVT", P.V_BOOT, "boot", f"fw={self.identity.firmware}")  # as after power-up
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=self.name, daemon=True)
        self._thread.start()
        return self.port_path

    def stop(self) -> None:
        """Stop serving and close the pty (idempotent, bounded)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        self._close_fds()
        if self.link_path is not None and self.link_path.is_symlink():
            self.link_path.unlink(missing_ok=True)

    def endpoint(self) -> dict[str, object]:
        """``TriggerController`` keyword arguments that reach this controller (``drivers.contract.FakeEndpoint``):
        the stable link if there is one, else the pty."""
        return {"port": str(self.link_path) if self.link_path is not None else self.port_path}

    def restart(self) -> str:
        """Power-cycle: stop, then start on a fresh pty (the link, if any, follows)."""
        self.stop()
        return self.start()

    def __enter__(self) -> FakeController:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _drain_then_close(self) -> None:
        # Let the lines already sent reach the reader first (bounded), then pull the cable:
        # closing the master discards whatever still sits in the pty.
        # The kernel moves written bytes to the slave's queue asynchronously, so FIONREAD is
        # only trusted a little while after the last write.
        t_write = time.monotonic()
        end = t_write + 1.0
        while time.monotonic() < end and not self._stop.is_set():
            if self._out:
                self._flush()
                t_write = time.monotonic()
            try:
                pending = struct.unpack("i", fcntl.ioctl(self._slave, termios.FIONREAD, b"\0\0\0\0"))[0]
            except OSError:
                break
            if not self._out and pending == 0 and time.monotonic() - t_write > 0.02:
                break
            self._stop.wait(0.002)
        self._close_fds()

    def _close_fds(self) -> None:
        with self._lock:
            for fd in (self._master, self._slave):
                if fd >= 0:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = -1

    def _reset_state(self) -> None:
        self.mode: tuple[str, int] | None = None
        self.armed = False
        self.pulse_us = [500] * P.N_FLASHES
        self.trig_seq = 0
        self._lseq = 0
        self._lines_sent = 0
        self._next_due: int | None = None
        self._k = 0
        self._arm_us = 0
        self._arm_ticks = 0
        self._stall_since: float | None = None
        self._last_trig_us: int | None = None
        self._scheduled: list[tuple[int, int]] = []  # replay: (t_us, index of the recorded line), in order

    # --- truth -----------------------------------------------------------------------------------
    def now_us(self) -> int:
        """The controller clock (µs)."""
        return BOOT_US + (self.clock.monotonic_ns() - self._t0_ns) // 1000

    def ticks_at_us(self, t_us: int) -> int:
        return self.trolley.ticks_at(t_us - BOOT_US)

    @property
    def events_sent(self) -> int:
        return len(self.sent_events)

    def emit_event(self, code: int, *text: str) -> None:
        """Send an unsolicited ``EVT <code> <text>`` line now (e.g. ``P.V_ENCODER``, ``P.V_BOOT``)."""
        self._send("EVT", code, *text)

    # --- the replay's interface (drivers.trigger.replay.ReplayHost) -------------------------------
    def emit_trig(self, event: P.TrigEvent) -> None:
        """Send ``event`` as a TRIG line now (its recorded sequence, time, ticks and flashes)."""
        self.sent_events.append(event)  # truth first, as in _trigger
        self._send("TRIG", event.trig_seq, event.t_us, event.ticks, event.flash_mask)

    def schedule(self, lines: list[tuple[int, int]]) -> None:
        """Replace the replay's pending lines: ``(t_us, recorded line index)``, in time order."""
        self._scheduled = list(lines)

    def inject(self, raw: bytes) -> None:
        """Send raw bytes as they are (tests: a hand-made bad line)."""
        with self._lock:
            self._out += raw
        self._flush()

    # --- serving ---------------------------------------------------------------------------------
    def _serve(self) -> None:
        splitter = P.LineSplitter()
        virtual = isinstance(self.clock, VirtualClock)
        while not self._stop.is_set():
            if self._master < 0:
                return
            self._emit_due()
            if self._master < 0:
                return
            wait = 0.002 if virtual else self._real_wait()
            want_w = [self._master] if self._out else []
            try:
                r, w, _ = select.select([self._master], want_w, [], wait)
            except (OSError, ValueError):
                return
            if w:
                self._flush()
            if not r:
                continue
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                continue
            except OSError:
                return  # slave side gone for good
            if not data:
                continue
            for item in splitter.feed(data):
                self._emit_due()
                if isinstance(item, ProtocolError):
                    if not self._stalled():
                        self.reply_err(None, P.E_TOOLONG, "toolong")
                    continue
                self.received.append(item)
                self._handle(item)
                if self._master < 0:
                    return

    def _real_wait(self) -> float:
        due = self._next_due if self._next_due is not None else (self._scheduled[0][0] if self._scheduled else None)
        if due is None:
            return 0.01
        return min(0.01, max(0.0, (due - self.now_us()) / 1e6))

    def _stalled(self) -> bool:
        f = self.faults
        if f.stall_after_events is None or self.events_sent < f.stall_after_events:
            self._stall_since = None
            return False
        if self._stall_since is None:
            self._stall_since = time.monotonic()
        return f.stall_s is None or time.monotonic() - self._stall_since < f.stall_s

    # --- triggers --------------------------------------------------------------------------------
    def _emit_due(self) -> None:
        if self._stalled():
            return
        now = self.now_us()
        if self.replay is not None:
            while self._scheduled and self._scheduled[0][0] <= now and self._master >= 0:
                _, index = self._scheduled.pop(0)
                self.replay.emit(self, index)
            return
        missed = 0
        while self.armed and self._next_due is not None and self._next_due <= now and self._master >= 0:
            t = self._next_due
            if self._last_trig_us is not None and t - self._last_trig_us < max(self.pulse_us):
                missed += 1  # flashes of the previous trigger still pulsing: skip (PROTOCOL.md 5.1)
            else:
                self._trigger(t, self.ticks_at_us(t) if self.mode and self.mode[0] == "TIME" else self._threshold())
            self._k += 1
            self._schedule_next()
        if missed and self._master >= 0:
            self._send("EVT", P.V_OVERRUN, "overrun", f"missed={missed}")

    def _threshold(self) -> int:
        assert self.mode is not None
        return self._arm_ticks + self._k * self.mode[1]

    def _schedule_next(self) -> None:
        if not self.armed or self.mode is None:
            self._next_due = None
        elif self.mode[0] == "TIME":
            self._next_due = self._arm_us + self._k * self.mode[1]
        else:
            t = self.trolley.time_of_tick(self._threshold())
            self._next_due = None if t is None else t + BOOT_US

    def _flash_mask(self) -> int:
        return sum(1 << ch for ch in range(P.N_FLASHES)
                   if self.pulse_us[ch] > 0 and ch not in self.faults.flash_fail)

    def _trigger(self, t_us: int, ticks: int) -> int:
        self._last_trig_us = t_us
        seq = self.trig_seq
        self.trig_seq = (self.trig_seq + 1) % P.TRIG_SEQ_MOD
        ev = P.TrigEvent(self._lseq, seq, t_us, ticks, self._flash_mask())
        # Truth first: a driver may act on the line before this thread runs again.
        self.sent_events.append(ev)
        self._send("TRIG", seq, t_us, ticks, ev.flash_mask)
        f = self.faults
        if f.drop_after_events is not None and self.events_sent >= f.drop_after_events:
            self._drain_then_close()  # cable pulled: the driver's read() fails
        return seq

    # --- commands --------------------------------------------------------------------------------
    def _handle(self, line: bytes) -> None:
        if self._stalled():
            return
        try:
            cmd = P.parse_command(line)
        except ProtocolError as exc:
            head = line.split(b" ", 1)[0]
            seq = int(head) if head.isdigit() and int(head) < P.SEQ_MOD else None
            text = str(exc).split(" (")[0]
            code = P.E_CHECKSUM if "checksum mismatch" in text else (P.E_UNKNOWN if "unknown command" in text else P.E_SYNTAX)
            self.reply_err(seq, code, P.ERROR_NAMES[code])
            return
        if self.faults.slow_s:
            time.sleep(self.faults.slow_s)  # the fake's own latency, not a test's synchronisation
        if cmd.verb in self.faults.refuse:
            self.reply_err(cmd.seq, self.faults.refuse_code, "refused by fault knob")
            return
        if self.replay is not None:
            self.replay.answer(self, cmd)
            return
        getattr(self, "_cmd_" + cmd.verb.rstrip("?").lower())(cmd)

    def reply_ok(self, cmd: P.Command, *args: object) -> None:
        self._send("OK", cmd.seq, *args)

    def reply_err(self, seq: int | None, code: int, text: str) -> None:
        self._send("ERR", "-" if seq is None else seq, code, text)

    def _cmd_id(self, cmd: P.Command) -> None:
        self.reply_ok(cmd, *P.encode_identity(self.identity))

    def _cmd_ping(self, cmd: P.Command) -> None:
        self.reply_ok(cmd, self.now_us())

    def _cmd_pos(self, cmd: P.Command) -> None:
        now = self.now_us()
        self.reply_ok(cmd, self.ticks_at_us(now), now)

    def _cmd_mode(self, cmd: P.Command) -> None:
        kind, n = cmd.args
        limits = {"TIME": (1_000, 60_000_000), "DIST": (1, 1_000_000)}
        if kind not in limits:
            return self.reply_err(cmd.seq, P.E_SYNTAX, "mode must be TIME or DIST")
        if not n.isdigit() or not limits[kind][0] <= int(n) <= limits[kind][1]:
            return self.reply_err(cmd.seq, P.E_RANGE, f"interval must be {limits[kind][0]}..{limits[kind][1]}")
        if self.armed:
            return self.reply_err(cmd.seq, P.E_STATE, "disarm first")
        self.mode = (kind, int(n))
        self.reply_ok(cmd)

    def _cmd_flash(self, cmd: P.Command) -> None:
        ch, us = cmd.args
        if not ch.isdigit() or int(ch) >= P.N_FLASHES:
            return self.reply_err(cmd.seq, P.E_RANGE, f"channel must be 0..{P.N_FLASHES - 1}")
        if not us.isdigit() or int(us) > 10_000:
            return self.reply_err(cmd.seq, P.E_RANGE, "pulse must be 0..10000 us")
        self.pulse_us[int(ch)] = int(us)
        self.reply_ok(cmd)

    def _cmd_arm(self, cmd: P.Command) -> None:
        if self.mode is None:
            return self.reply_err(cmd.seq, P.E_STATE, "no mode set")
        if not self.armed:
            self.armed = True
            self._arm_us = self.now_us()
            self._arm_ticks = self.ticks_at_us(self._arm_us)
            self._k = 1
            self._schedule_next()
        self.reply_ok(cmd)

    def _cmd_disarm(self, cmd: P.Command) -> None:
        self.armed = False
        self._next_due = None
        self.reply_ok(cmd)

    def _cmd_fire(self, cmd: P.Command) -> None:
        now = self.now_us()
        self.reply_ok(cmd, self.trig_seq)
        self._trigger(now, self.ticks_at_us(now))

    def _cmd_reset(self, cmd: P.Command) -> None:
        self.mode, self.armed, self._next_due = None, False, None
        self.pulse_us = [500] * P.N_FLASHES
        self.trig_seq = 0
        self.reply_ok(cmd)

    # --- output ----------------------------------------------------------------------------------
    def _send(self, verb: str, *args: object) -> None:
        with self._send_lock:  # the serving thread and emit_event() may both send
            line = P.frame(self._lseq, verb, *args)
            self._lseq = (self._lseq + 1) % P.SEQ_MOD
            self._send_line(line)

    def _send_line(self, line: bytes) -> None:
        f = self.faults
        self._lines_sent += 1
        out = bytearray(line)
        if f.garble_next:
            f.garble_next = False
            out[:0] = b"7 TR#G \xff garbage\n"
        if f.bad_checksum_every and self._lines_sent % f.bad_checksum_every == 0:
            out[-2] = ord("0") if out[-2] != ord("0") else ord("1")
        if f.corrupt_byte_at is not None:
            i = min(f.corrupt_byte_at, len(line) - 2)
            f.corrupt_byte_at = None
            out[len(out) - len(line) + i] ^= 0x01
        with self._lock:
            if len(self._out) + len(out) > TX_BUFFER_MAX:
                self.tx_dropped += 1
                return
            self._out += out
        self._flush()

    def _flush(self) -> None:
        with self._lock:
            if self._master < 0 or not self._out:
                return
            try:
                n = os.write(self._master, self._out)
            except BlockingIOError:
                return
            except OSError:
                self._out.clear()
                return
            del self._out[:n]
