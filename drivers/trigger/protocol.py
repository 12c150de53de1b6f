"""The trigger controller's line protocol, pure (no I/O). Spec: ``PROTOCOL.md`` next to this file.

Every line is ``<lseq> <VERB> [<arg> ...] *<XX>\\n``: printable ASCII, ``XX`` the CRC-8
(poly 0x07, init 0x00, no reflection, no final XOR) of every byte before the ``*``.
Shared by the driver (encodes commands, parses controller lines) and the fake
(parses commands, encodes replies/events). Anything that does not parse raises
:class:`drivers.errors.ProtocolError` with the byte offset — never anything else.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.errors import ProtocolError

BAUD = 115200
MAX_LINE = 128  # bytes, including the terminating "\n"
SEQ_MOD = 65536  # line and command sequence numbers wrap 65535 -> 0
TRIG_SEQ_MOD = 2**32  # trigger counter wraps 4294967295 -> 0
PROTOCOL_VERSION = 1
N_FLASHES = 4

# Error codes in ERR replies.
E_CHECKSUM, E_SYNTAX, E_UNKNOWN, E_RANGE, E_STATE, E_TOOLONG, E_REFUSED, E_HARDWARE = range(1, 9)
ERROR_NAMES = {E_CHECKSUM: "checksum", E_SYNTAX: "syntax", E_UNKNOWN: "unknown", E_RANGE: "range",
               E_STATE: "state", E_TOOLONG: "toolong", E_REFUSED: "refused", E_HARDWARE: "hardware"}
# Codes in unsolicited EVT lines.
V_BOOT, V_ENCODER, V_OVERRUN, V_RXOVERFLOW, V_FLASH, V_LOG = 10, 11, 12, 13, 14, 15
EVENT_NAMES = {V_BOOT: "boot", V_ENCODER: "encoder", V_OVERRUN: "overrun", V_RXOVERFLOW: "rxoverflow",
               V_FLASH: "flash", V_LOG: "log"}

# Host commands: verb -> number of arguments (MODE takes a sub-verb plus one number).
COMMANDS = {"ID?": 0, "PING": 0, "MODE": 2, "FLASH": 2, "ARM": 0, "DISARM": 0, "FIRE": 0, "POS?": 0, "RESET": 0}
UINT32_MAX = 2**32 - 1


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS: poly 0x07, init 0, MSB first. ``crc8(b"123456789") == 0xF4``."""
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def frame(lseq: int, verb: str, *args: object) -> bytes:
    """Encode one line (with checksum and ``\\n``)."""
    body = " ".join([str(lseq % SEQ_MOD), verb, *(str(a) for a in args)]) + " "
    raw = body.encode("ascii")
    line = raw + b"*%02X\n" % crc8(raw)
    if len(line) > MAX_LINE:
        raise ValueError(f"line of {len(line)} bytes exceeds {MAX_LINE}")
    return line


# --- typed messages -------------------------------------------------------------------------------

@dataclass(frozen=True)
class Frame:
    """A line that passed framing and checksum: its sequence number, verb and argument tokens."""

    lseq: int
    verb: str
    args: tuple[str, ...]


@dataclass(frozen=True)
class Command:
    """Host -> controller."""

    seq: int
    verb: str
    args: tuple[str, ...] = ()

    def encode(self) -> bytes:
        return frame(self.seq, self.verb, *self.args)


@dataclass(frozen=True)
class Ack:
    lseq: int
    cmd_seq: int
    args: tuple[str, ...] = ()


@dataclass(frozen=True)
class Err:
    lseq: int
    cmd_seq: int | None  # None when the controller could not read the command's seq ("-")
    code: int
    text: str

    @property
    def name(self) -> str:
        return ERROR_NAMES.get(self.code, f"code{self.code}")


@dataclass(frozen=True)
class TrigEvent:
    lseq: int
    trig_seq: int
    t_us: int
    ticks: int
    flash_mask: int

    def flashes(self, n: int = N_FLASHES) -> tuple[bool, ...]:
        return tuple(bool(self.flash_mask >> ch & 1) for ch in range(n))


@dataclass(frozen=True)
class DeviceEvent:
    lseq: int
    code: int
    text: str

    @property
    def name(self) -> str:
        return EVENT_NAMES.get(self.code, f"code{self.code}")


@dataclass(frozen=True)
class IdentityReply:
    model: str
    serial: str
    firmware: str
    protocol: int
    ticks_per_rev: int
    ticks_per_mm: float
    flashes: int
    extra: dict[str, str]


Message = Ack | Err | TrigEvent | DeviceEvent


# --- parsing --------------------------------------------------------------------------------------

def _uint(tok: str, line: bytes, offset: int, what: str, maximum: int) -> int:
    if not tok.isdigit() or not tok.isascii() or len(tok) > 20:
        raise ProtocolError(f"{what} {tok!r} is not an unsigned decimal", offset=offset, data=line)
    v = int(tok)
    if v > maximum:
        raise ProtocolError(f"{what} {v} exceeds {maximum}", offset=offset, data=line)
    return v


def _int(tok: str, line: bytes, offset: int, what: str) -> int:
    digits = tok[1:] if tok[:1] == "-" else tok
    if not digits.isdigit() or not digits.isascii() or len(digits) > 10 or abs(int(digits)) > 2**31:
        raise ProtocolError(f"{what} {tok!r} is not a signed 32-bit decimal", offset=offset, data=line)
    return int(tok)


def parse_frame(line: bytes) -> tuple[Frame, list[int]]:
    """Check framing + checksum of one line (without ``\\n``); return the frame and token offsets."""
    if line.endswith(b"\r"):
        line = line[:-1]
    if len(line) + 1 > MAX_LINE:
        raise ProtocolError(f"line longer than {MAX_LINE} bytes", offset=MAX_LINE - 1, data=line)
    for i, b in enumerate(line):
        if not 0x20 <= b <= 0x7E:
            raise ProtocolError(f"non-printable byte 0x{b:02X}", offset=i, data=line)
    star = len(line) - 3
    if star < 2 or line[star:star + 1] != b"*" or line[star - 1:star] != b" ":
        raise ProtocolError("missing ' *XX' checksum suffix", offset=max(0, star), data=line)
    hx = line[star + 1:]
    try:
        want = int(hx, 16)
    except ValueError:
        raise ProtocolError(f"checksum {hx!r} is not two hex digits", offset=star + 1, data=line) from None
    if not all(c in b"0123456789abcdefABCDEF" for c in hx):
        raise ProtocolError(f"checksum {hx!r} is not two hex digits", offset=star + 1, data=line)
    got = crc8(line[:star])
    if got != want:
        raise ProtocolError(f"checksum mismatch (line says {want:02X}, computed {got:02X})",
                            offset=star + 1, data=line)
    body = line[:star - 1].decode("ascii")
    tokens = body.split(" ")
    offsets, pos = [], 0
    for t in tokens:
        if not t:
            raise ProtocolError("empty field (double space)", offset=pos, data=line)
        offsets.append(pos)
        pos += len(t) + 1
    if len(tokens) < 2:
        raise ProtocolError("line needs '<seq> <VERB>'", offset=0, data=line)
    lseq = _uint(tokens[0], line, 0, "sequence number", SEQ_MOD - 1)
    return Frame(lseq, tokens[1], tuple(tokens[2:])), offsets


def parse_controller_line(line: bytes) -> Message:
    """Parse a controller -> host line into Ack / Err / TrigEvent / DeviceEvent."""
    fr, all_offs = parse_frame(line)
    a, offs = fr.args, all_offs[2:]

    def need(n: int) -> None:
        if len(a) < n:
            raise ProtocolError(f"{fr.verb} needs at least {n} fields, got {len(a)}",
                                offset=len(line.rstrip(b"\r")) - 3, data=line)

    if fr.verb == "OK":
        need(1)
        return Ack(fr.lseq, _uint(a[0], line, offs[0], "command seq", SEQ_MOD - 1), a[1:])
    if fr.verb == "ERR":
        need(2)
        cmd_seq = None if a[0] == "-" else _uint(a[0], line, offs[0], "command seq", SEQ_MOD - 1)
        return Err(fr.lseq, cmd_seq, _uint(a[1], line, offs[1], "error code", 255), " ".join(a[2:]))
    if fr.verb == "TRIG":
        need(4)
        if len(a) != 4:
            raise ProtocolError("TRIG has exactly 4 fields", offset=offs[4], data=line)
        return TrigEvent(fr.lseq, _uint(a[0], line, offs[0], "trigger seq", TRIG_SEQ_MOD - 1),
                         _uint(a[1], line, offs[1], "t_us", 2**64 - 1), _int(a[2], line, offs[2], "ticks"),
                         _uint(a[3], line, offs[3], "flash mask", 255))
    if fr.verb == "EVT":
        need(1)
        return DeviceEvent(fr.lseq, _uint(a[0], line, offs[0], "event code", 255), " ".join(a[1:]))
    raise ProtocolError(f"unknown controller verb {fr.verb!r}", offset=all_offs[1], data=line)


def parse_command(line: bytes) -> Command:
    """Parse a host -> controller line (used by the fake and by firmware test benches)."""
    fr, offs = parse_frame(line)
    if fr.verb not in COMMANDS:
        raise ProtocolError(f"unknown command {fr.verb!r}", offset=offs[1], data=line)
    if len(fr.args) != COMMANDS[fr.verb]:
        raise ProtocolError(f"{fr.verb} takes {COMMANDS[fr.verb]} arguments, got {len(fr.args)}",
                            offset=offs[1], data=line)
    return Command(fr.lseq, fr.verb, fr.args)


def parse_identity(ack: Ack) -> IdentityReply:
    """Decode the ``key=value`` fields of the reply to ``ID?``."""
    kv: dict[str, str] = {}
    for tok in ack.args:
        k, sep, v = tok.partition("=")
        if not sep or not k:
            raise ProtocolError(f"identity field {tok!r} is not key=value", data=tok.encode())
        kv[k] = v
    try:
        return IdentityReply(model=kv.pop("model"), serial=kv.pop("serial", ""), firmware=kv.pop("fw", ""),
                             protocol=int(kv.pop("proto", "1")), ticks_per_rev=int(kv.pop("tpr", "0")),
                             ticks_per_mm=float(kv.pop("tpmm", "0")), flashes=int(kv.pop("flashes", "4")),
                             extra=kv)
    except KeyError as exc:
        raise ProtocolError(f"identity reply lacks {exc.args[0]}") from None
    except ValueError as exc:
        raise ProtocolError(f"identity reply has a bad number: {exc}") from None


def encode_identity(ident: IdentityReply) -> tuple[str, ...]:
    fields = {"model": ident.model, "serial": ident.serial, "fw": ident.firmware, "proto": ident.protocol,
              "tpr": ident.ticks_per_rev, "tpmm": f"{ident.ticks_per_mm:g}", "flashes": ident.flashes,
              **ident.extra}
    return tuple(f"{k}={v}" for k, v in fields.items())


# --- byte stream -> lines -------------------------------------------------------------------------

class LineSplitter:
    """Incremental splitter: feed arbitrary byte chunks, get complete lines (without ``\\n``).

    An over-long line yields a :class:`ProtocolError` (offset = stream offset of the line's first
    byte) in place of the line, and the bytes up to the next ``\\n`` are discarded. Empty lines are
    skipped. Never raises.
    """

    def __init__(self, max_line: int = MAX_LINE):
        self.max_line = max_line
        self._buf = bytearray()
        self._start = 0  # stream offset of _buf[0]
        self._discarding = False
        self.offset = 0  # total bytes fed

    def feed(self, data: bytes) -> list[bytes | ProtocolError]:
        out: list[bytes | ProtocolError] = []
        pos = 0
        n = len(data)
        while pos < n:
            nl = data.find(b"\n", pos)
            end = n if nl < 0 else nl
            chunk = data[pos:end]
            if self._discarding:
                pass
            elif len(self._buf) + len(chunk) > self.max_line - 1:
                out.append(ProtocolError(f"line longer than {self.max_line} bytes", offset=self._start,
                                         data=bytes(self._buf[:32])))
                self._buf.clear()
                self._discarding = True
            else:
                self._buf += chunk
            if nl < 0:
                break
            if not self._discarding and self._buf:
                out.append(bytes(self._buf))
            self._buf.clear()
            self._discarding = False
            self._start = self.offset + nl + 1
            pos = nl + 1
        self.offset += n
        return out
