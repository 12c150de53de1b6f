"""Replay a recorded trigger-controller fixture (``drivers.trigger.fixture``) through a live fake.

Each command is matched to the next recorded command with the same verb and arguments and
answered with the recorded reply (renumbered to the live sequence numbers); after ``ARM`` the
recorded ``TRIG``/``EVT`` lines are emitted at their recorded times relative to the ``ARM``
reply, on the fake's clock.

The replay talks to the fake only through :class:`ReplayHost` (the fake's public replay
interface), so it does not depend on the fake's module or its internals.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from drivers.errors import ProtocolError
from drivers.trigger import protocol as P
from drivers.trigger.fixture import Rec, load


class ReplayHost(Protocol):
    """What a replay needs of the controller it speaks through (``FakeController`` provides it)."""

    def now_us(self) -> int: ...  # the controller clock

    def reply_ok(self, cmd: P.Command, *args: object) -> None: ...

    def reply_err(self, seq: int | None, code: int, text: str) -> None: ...

    def emit_trig(self, event: P.TrigEvent) -> None: ...  # a TRIG line, counted as sent

    def emit_event(self, code: int, *text: str) -> None: ...

    def schedule(self, lines: list[tuple[int, int]]) -> None: ...  # (t_us, recorded line index), in order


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

    def answer(self, host: ReplayHost, cmd: P.Command) -> None:
        j = next((i for i in range(self.cursor, len(self.msgs))
                  if isinstance(self.msgs[i], P.Command) and self.msgs[i].verb == cmd.verb
                  and self.msgs[i].args == cmd.args), None)
        if j is None:
            if cmd.verb == "PING":  # a heartbeat is answered live: it only reads the clock
                host.reply_ok(cmd, host.now_us())
            else:
                host.reply_err(cmd.seq, P.E_UNKNOWN, "not in fixture")
            return
        self.cursor = j + 1
        rec_cmd = self.msgs[j]
        assert isinstance(rec_cmd, P.Command)
        k = self._reply_index(j, rec_cmd.seq)
        reply = self.msgs[k] if k is not None else None
        if reply is None:
            return  # the recording has no reply either: the host times out, as it did then
        if isinstance(reply, P.Err):
            host.reply_err(cmd.seq, reply.code, reply.text)
            return
        assert isinstance(reply, P.Ack)
        now = host.now_us()  # before the reply: once it is out, the host may move the clock on
        host.reply_ok(cmd, *reply.args)
        if cmd.verb == "FIRE" and reply.args:
            t = self._trig_index(k, int(reply.args[0]))
            if t is not None:
                self.emit(host, t)
        elif cmd.verb == "ARM":
            t_ref = self.recs[k].t_ns
            # Armed lines run until the reply to the next DISARM/RESET (a TRIG may cross the command).
            stop = next((i for i in range(k + 1, len(self.msgs)) if isinstance(self.msgs[i], P.Command)
                         and self.msgs[i].verb in ("DISARM", "RESET")), None)
            end = len(self.msgs) if stop is None else (self._reply_index(stop, self.msgs[stop].seq) or len(self.msgs))
            host.schedule([(now + (self.recs[i].t_ns - t_ref) // 1000, i) for i in range(k + 1, end)
                               if isinstance(self.msgs[i], (P.TrigEvent, P.DeviceEvent)) and i not in self.claimed])
        elif cmd.verb in ("DISARM", "RESET"):
            host.schedule([])

    def emit(self, host: ReplayHost, i: int) -> None:
        """Send recorded line ``i`` (a TRIG or EVT) through ``host`` now."""
        m = self.msgs[i]
        if isinstance(m, P.TrigEvent):
            host.emit_trig(m)
        elif isinstance(m, P.DeviceEvent):
            host.emit_event(m.code, *m.text.split(" ") if m.text else ())
