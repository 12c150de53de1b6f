"""``TriggerController``: the small API the daemon uses for the trigger/flash controller."""

from __future__ import annotations

from collections.abc import Callable

from drivers.errors import DeviceError, ProtocolError
from drivers.frames import Identity, TriggerEvent
from drivers.trigger import protocol as P
from drivers.base import DeviceContext
from drivers.trigger.transport import Received, SerialTransport, Tap

MAX_INTERVAL_US = 60_000_000
MIN_INTERVAL_US = 1_000
MAX_INTERVAL_TICKS = 1_000_000
MAX_PULSE_US = 10_000


class TriggerController(DeviceContext):
    """Driver for the serial trigger/flash controller (protocol in ``PROTOCOL.md``).

    ``next_event`` yields the controller's own ``TRIG`` lines (time or distance mode);
    a software ``fire()`` returns its event directly and does not appear there.
    """

    def __init__(self, port: str, baud: int = P.BAUD, timeout_s: float = 1.0, name: str = "controller",
                 *, event_queue_size: int = 4096, tap: Tap | None = None):
        self.port, self.baud, self.timeout_s, self.name = port, baud, timeout_s, name
        self._event_queue_size = event_queue_size
        self._tap = tap
        self._t: SerialTransport | None = None
        self._identity: Identity | None = None
        self._settings: dict[str, object] = {}
        self._flash_count = P.N_FLASHES

    # --- lifecycle -------------------------------------------------------------------------------
    def open(self) -> TriggerController:
        if self._t is None:
            self._t = SerialTransport(self.port, self.baud, timeout_s=self.timeout_s, name=self.name,
                                      event_queue_size=self._event_queue_size, tap=self._tap)
        self._t.open()
        try:
            self._identify()
        except DeviceError:
            self._t.close()
            raise
        return self

    def close(self) -> None:
        if self._t is not None:
            self._t.close()

    @property
    def is_open(self) -> bool:
        return self._t is not None and self._t.is_open

    def _reopen(self) -> Callable[[], None]:
        """A reconnect re-applies mode and flash settings (not ARM)."""
        saved = dict(self._settings)

        def attempt() -> None:
            self.open()
            self._settings = {}
            for key, value in saved.items():
                if key == "mode":
                    kind, n = value  # type: ignore[misc]
                    self._request("MODE", kind, n)
                elif key.startswith("flash"):
                    ch, us = value  # type: ignore[misc]
                    self._request("FLASH", ch, us)
                self._settings[key] = value

        return attempt

    # --- commands --------------------------------------------------------------------------------
    def _transport(self) -> SerialTransport:
        if self._t is None:
            from drivers.errors import DeviceDisconnected

            raise DeviceDisconnected("not open; call open() first", device=self.name)
        return self._t

    def _request(self, verb: str, *args: object, timeout_s: float | None = None) -> P.Ack:
        res = self._transport().request(verb, *args, timeout_s=timeout_s)
        assert isinstance(res, P.Ack)
        return res

    def command(self, verb: str, *args: object, timeout_s: float | None = None) -> P.Ack:
        """Send any protocol command and return its ``OK`` (diagnostics; prefer the named methods)."""
        if verb == "FIRE":
            raise ValueError("use fire() for FIRE")
        return self._request(verb, *args, timeout_s=timeout_s)

    def _identify(self) -> Identity:
        reply = P.parse_identity(self._request("ID?"))
        self._flash_count = reply.flashes
        self._identity = Identity(kind="trigger", model=reply.model, serial=reply.serial, firmware=reply.firmware,
                                  extra={"protocol": reply.protocol, "ticks_per_rev": reply.ticks_per_rev,
                                         "ticks_per_mm": reply.ticks_per_mm, "flashes": reply.flashes,
                                         **reply.extra})
        return self._identity

    def identity(self) -> Identity:
        return self._identity if self._identity is not None else self._identify()

    def ping(self) -> int:
        """Heartbeat; returns the controller clock (µs)."""
        return _num(self._request("PING"), 0, self.name)

    def set_time_mode(self, interval_us: int) -> None:
        interval_us = _check_int("interval_us", interval_us, MIN_INTERVAL_US, MAX_INTERVAL_US)
        self._request("MODE", "TIME", interval_us)
        self._settings["mode"] = ("TIME", interval_us)

    def set_distance_mode(self, interval_ticks: int) -> None:
        interval_ticks = _check_int("interval_ticks", interval_ticks, 1, MAX_INTERVAL_TICKS)
        self._request("MODE", "DIST", interval_ticks)
        self._settings["mode"] = ("DIST", interval_ticks)

    def set_flash(self, channel: int, pulse_us: int) -> None:
        channel = _check_int("channel", channel, 0, self._flash_count - 1)
        pulse_us = _check_int("pulse_us", pulse_us, 0, MAX_PULSE_US)
        self._request("FLASH", channel, pulse_us)
        self._settings[f"flash{channel}"] = (channel, pulse_us)

    def configure(self, *, mode: str | None = None, interval_us: int | None = None,
                  interval_ticks: int | None = None, flash_us: dict[int, int] | None = None) -> None:
        """Device-API form: ``configure(mode="time", interval_us=…)`` / ``(mode="distance", interval_ticks=…)``."""
        if mode == "time":
            if interval_us is None:
                raise ValueError("mode='time' needs interval_us")
            self.set_time_mode(interval_us)
        elif mode == "distance":
            if interval_ticks is None:
                raise ValueError("mode='distance' needs interval_ticks")
            self.set_distance_mode(interval_ticks)
        elif mode is not None:
            raise ValueError(f"mode must be 'time' or 'distance', not {mode!r}")
        for ch, us in (flash_us or {}).items():
            self.set_flash(ch, us)

    def arm(self) -> None:
        self._request("ARM")

    def disarm(self) -> None:
        self._request("DISARM")

    def reset(self) -> None:
        """Disarm, forget mode, trigger counter back to 0 (encoder position kept)."""
        self._request("RESET")
        self._settings.clear()

    def fire(self, timeout_s: float | None = None) -> TriggerEvent:
        """Fire once now; waits for the trigger's TRIG line (flash confirmation) and returns it."""
        res = self._transport().request("FIRE", timeout_s=timeout_s)
        assert isinstance(res, Received)
        return self._event(res)

    trigger = fire  # Device-API name

    def position(self) -> int:
        """Encoder position, ticks."""
        return _num(self._request("POS?"), 0, self.name)

    def next_event(self, timeout_s: float) -> TriggerEvent | None:
        """The next unsolicited trigger, or None after ``timeout_s``; DeviceDisconnected if the link died."""
        rec = self._transport().next_event(timeout_s)
        return None if rec is None else self._event(rec)

    def take_faults(self) -> list[P.DeviceEvent | P.Err | ProtocolError]:
        """Drain what went wrong on the line since the last call: EVT lines, garbled lines, ``ERR -``."""
        return self._transport().take_faults()

    @property
    def counters(self) -> dict[str, int]:
        return self._t.counters.as_dict() if self._t is not None else {}

    def _event(self, rec: Received) -> TriggerEvent:
        m = rec.msg
        return TriggerEvent(seq=m.trig_seq, t_us=m.t_us, ticks=m.ticks, t_host_ns=rec.t_host_ns,
                            flashes=m.flashes(self._flash_count))


def _check_int(name: str, value: int, lo: int, hi: int) -> int:
    if isinstance(value, bool) or int(value) != value or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {value!r}")
    return int(value)


def _num(ack: P.Ack, i: int, device: str) -> int:
    try:
        return int(ack.args[i])
    except (IndexError, ValueError):
        raise ProtocolError(f"reply field {i} missing or not a number: {ack.args!r}", device=device) from None
