"""Record the lines exchanged with a trigger controller (JSONL) and replay them from the fake.

Fixture format (one JSON object per line):

- line 1, header: ``{"format": "rigd-trigger-log", "version": 1, "created_utc": …, "source": …, "note": …}``
- then one record per line on the wire: ``{"t_ns": <host ns since the first record>,
  "dir": "h2d" | "d2h", "line": "<ASCII line without \\n>"}``; a line that is not printable
  ASCII is stored as ``"hex": "<hex bytes>"`` instead of ``"line"``.

Replay (:class:`Replay`, used by ``FakeController(fixture=…)``): each command is matched to
the next recorded command with the same verb and arguments and answered with the recorded
reply (renumbered to the live sequence numbers); after ``ARM`` the recorded ``TRIG``/``EVT``
lines are emitted at their recorded times relative to the ``ARM`` reply, on the fake's clock.

Record a fixture: ``python -m drivers.trigger.record --help``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from drivers.errors import ProtocolError
from drivers.trigger import protocol as P

if TYPE_CHECKING:
    from drivers.trigger.fake import FakeController

FORMAT = "rigd-trigger-log"
VERSION = 1


class Recorder:
    """A transport tap writing every line to a JSONL fixture. Thread-safe; ``close()`` when done."""

    def __init__(self, path: str | Path, *, source: str = "", note: str = ""):
        self.path = Path(path)
        self._f = self.path.open("w", encoding="ascii")
        self._lock = threading.Lock()
        self._t0: int | None = None
        header = {"format": FORMAT, "version": VERSION, "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                  "source": source, "note": note}
        self._f.write(json.dumps(header) + "\n")

    def __call__(self, direction: str, line: bytes, t_ns: int) -> None:
        with self._lock:
            if self._f.closed:
                return
            if self._t0 is None:
                self._t0 = t_ns
            rec: dict[str, object] = {"t_ns": t_ns - self._t0, "dir": direction}
            if all(0x20 <= b <= 0x7E for b in line):
                rec["line"] = line.decode("ascii")
            else:
                rec["hex"] = line.hex()
            self._f.write(json.dumps(rec) + "\n")

    def close(self) -> None:
        with self._lock:
            self._f.close()


@dataclass(frozen=True)
class Rec:
    t_ns: int
    dir: str
    line: bytes


def load(path: str | Path) -> tuple[dict, list[Rec]]:
    """Read a fixture; a bad record raises ProtocolError naming the file line."""
    path = Path(path)
    recs: list[Rec] = []
    with path.open("rb") as f:
        lines = f.read().splitlines()
    if not lines:
        raise ProtocolError(f"{path}: empty fixture")
    try:
        header = json.loads(lines[0])
    except ValueError:
        raise ProtocolError(f"{path}:1: header is not JSON", offset=0) from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ProtocolError(f"{path}:1: not a {FORMAT} file")
    for n, raw in enumerate(lines[1:], start=2):
        try:
            obj = json.loads(raw)
            data = obj["line"].encode("ascii") if "line" in obj else bytes.fromhex(obj["hex"])
            recs.append(Rec(int(obj["t_ns"]), str(obj["dir"]), data))
        except (ValueError, KeyError, TypeError, AttributeError, UnicodeEncodeError) as exc:
            raise ProtocolError(f"{path}:{n}: bad record ({exc})") from None
        if recs[-1].dir not in ("h2d", "d2h"):
            raise ProtocolError(f"{path}:{n}: dir must be h2d or d2h")
    return header, recs


def _parse(rec: Rec) -> P.Message | P.Command | None:
    try:
        return P.parse_command(rec.line) if rec.dir == "h2d" else P.parse_controller_line(rec.line)
    except ProtocolError:
        return None  # garbled in the recording: replayed as nothing


class Replay:
    def __init__(self, header: dict, recs: list[Rec]):
        self.header, self.recs = header, recs
        self.msgs = [_parse(r) for r in recs]
        self.cursor = 0
        self.claimed: set[int] = set()  # d2h indexes answered as part of a FIRE (TRIG of a software trigger)
        for j, m in enumerate(self.msgs):
            if isinstance(m, P.Command) and m.verb == "FIRE":
                k = self._reply_index(j, m.seq)
                ack = self.msgs[k] if k is not None else None
                if isinstance(ack, P.Ack) and ack.args:
                    t = self._trig_index(k, int(ack.args[0]))
                    if t is not None:
                        self.claimed.add(t)

    @classmethod
    def load(cls, path: str | Path) -> Replay:
        return cls(*load(path))

    def trig_events(self) -> list[P.TrigEvent]:
        """The recorded TRIG lines not produced by FIRE (what ``next_event`` should yield on replay)."""
        return [m for j, m in enumerate(self.msgs) if isinstance(m, P.TrigEvent) and j not in self.claimed]

    def _reply_index(self, j: int, seq: int) -> int | None:
        for k in range(j + 1, len(self.msgs)):
            m = self.msgs[k]
            if isinstance(m, (P.Ack, P.Err)) and m.cmd_seq == seq:
                return k
        return None

    def _trig_index(self, j: int, trig_seq: int) -> int | None:
        for k in range(j + 1, len(self.msgs)):
            m = self.msgs[k]
            if isinstance(m, P.TrigEvent) and m.trig_seq == trig_seq:
                return k
        return None

    def answer(self, fake: FakeController, cmd: P.Command) -> None:
        j = next((i for i in range(self.cursor, len(self.msgs))
                  if isinstance(self.msgs[i], P.Command) and self.msgs[i].verb == cmd.verb
                  and self.msgs[i].args == cmd.args), None)
        if j is None:
            if cmd.verb == "PING":  # a heartbeat is answered live: it only reads the clock
                fake._ok(cmd, fake.now_us())
            else:
                fake._reply_err(cmd.seq, P.E_UNKNOWN, "not in fixture")
            return
        self.cursor = j + 1
        rec_cmd = self.msgs[j]
        assert isinstance(rec_cmd, P.Command)
        k = self._reply_index(j, rec_cmd.seq)
        reply = self.msgs[k] if k is not None else None
        if reply is None:
            return  # the recording has no reply either: the host times out, as it did then
        if isinstance(reply, P.Err):
            fake._reply_err(cmd.seq, reply.code, reply.text)
            return
        assert isinstance(reply, P.Ack)
        now = fake.now_us()  # before the reply: once it is out, the host may move the clock on
        fake._ok(cmd, *reply.args)
        if cmd.verb == "FIRE" and reply.args:
            t = self._trig_index(k, int(reply.args[0]))
            if t is not None:
                self._emit(fake, t)
        elif cmd.verb == "ARM":
            t_ref = self.recs[k].t_ns
            # Armed lines run until the reply to the next DISARM/RESET (a TRIG may cross the command).
            stop = next((i for i in range(k + 1, len(self.msgs)) if isinstance(self.msgs[i], P.Command)
                         and self.msgs[i].verb in ("DISARM", "RESET")), None)
            end = len(self.msgs) if stop is None else (self._reply_index(stop, self.msgs[stop].seq) or len(self.msgs))
            fake._scheduled = [(now + (self.recs[i].t_ns - t_ref) // 1000, i) for i in range(k + 1, end)
                               if isinstance(self.msgs[i], (P.TrigEvent, P.DeviceEvent)) and i not in self.claimed]
        elif cmd.verb in ("DISARM", "RESET"):
            fake._scheduled = []

    def _emit(self, fake: FakeController, i: int) -> None:
        m = self.msgs[i]
        if isinstance(m, P.TrigEvent):
            fake._send("TRIG", m.trig_seq, m.t_us, m.ticks, m.flash_mask)
            fake.sent_events.append(m)
        elif isinstance(m, P.DeviceEvent):
            fake._send("EVT", m.code, *m.text.split(" ") if m.text else ())


# --- recording a fixture --------------------------------------------------------------------------

def record_session(port: str, out: Path, *, mode: str, interval: int, duration_s: float, fire: bool = True,
                   source: str = "", note: str = "", baud: int = P.BAUD) -> int:
    """Drive one short scan against ``port`` while recording; returns the number of TRIG events seen."""
    from drivers.trigger.device import TriggerController

    rec = Recorder(out, source=source or port, note=note)
    ctl = TriggerController(port, baud, timeout_s=2.0, tap=rec)
    n = 0
    try:
        ctl.open()
        ctl.position()
        for ch in range(4):
            ctl.set_flash(ch, 500)
        if fire:
            ctl.fire()
        ctl.set_distance_mode(interval) if mode == "dist" else ctl.set_time_mode(interval)
        ctl.arm()
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            if ctl.next_event(min(left, 0.5)) is not None:
                n += 1
        ctl.disarm()
        ctl.position()
    finally:
        ctl.close()
        rec.close()
    return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.trigger.record",
                                 description="Record a short scan with a trigger controller (or the fake) to JSONL.")
    ap.add_argument("--out", type=Path, required=True, help="fixture file to write (.jsonl)")
    ap.add_argument("--port", help="serial port of a real controller; omit to record from the fake")
    ap.add_argument("--mode", choices=["dist", "time"], default="dist")
    ap.add_argument("--interval", type=int, default=200, help="ticks (dist) or µs (time) between triggers")
    ap.add_argument("--duration-s", type=float, default=5.0)
    ap.add_argument("--speed-mm-s", type=float, default=500.0, help="fake only")
    ap.add_argument("--ticks-per-mm", type=float, default=4.0, help="fake only")
    ap.add_argument("--flash-fail", type=int, action="append", default=[], help="fake only: channel that fails")
    a = ap.parse_args(argv)
    fake = None
    port = a.port
    note = f"{a.mode} interval={a.interval} duration_s={a.duration_s}"
    if port is None:
        from drivers.trigger.fake import Faults, FakeController

        fake = FakeController(a.speed_mm_s, a.ticks_per_mm, faults=Faults(flash_fail=set(a.flash_fail)))
        port = fake.start()
        note += f" fake speed_mm_s={a.speed_mm_s} ticks_per_mm={a.ticks_per_mm} flash_fail={sorted(a.flash_fail)}"
    try:
        n = record_session(port, a.out, mode=a.mode, interval=a.interval, duration_s=a.duration_s,
                           source="fake" if fake else port, note=note)
    finally:
        if fake is not None:
            fake.stop()
    print(f"{a.out}: {n} TRIG events recorded", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
