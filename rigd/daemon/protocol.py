"""The control socket's JSON-lines protocol (pure: no I/O), see docs/control-protocol.md.

One request per line, one reply per line, UTF-8 JSON objects::

    {"id": 7, "cmd": "scan.start", "args": {"row": "R12"}}
    {"id": 7, "ok": true, "result": {...}}
    {"id": 7, "ok": false, "error": {"code": "illegal_state", "message": "..."}}

``subscribe`` replies once (``ok``) and then streams ``{"event": "status", "status": {...}}``
lines until the client hangs up.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from rigd.daemon.args import ArgsError, validate

PROTOCOL_VERSION = 1
MAX_LINE = 64 * 1024  # a request longer than this is refused (and the connection closed)
ID_MAX_DIGITS = 18     # an integer id fits in 64 bits
ID_MAX_CHARS = 128     # a string id

COMMANDS = ("scan.start", "scan.stop", "scan.pause", "scan.resume", "status", "hz", "jitter",
            "subscribe", "ping")

# Error codes a client may see.
BAD_REQUEST = "bad_request"      # not JSON, not an object, wrong field types, line too long
UNKNOWN_COMMAND = "unknown_command"
BAD_ARGS = "bad_args"            # e.g. scan.start without a row
ILLEGAL_STATE = "illegal_state"  # the state machine refused the transition
DEVICE = "device"                # devices did not answer at scan start
FORBIDDEN = "forbidden"          # peer credentials not allowed
IDLE = "idle_timeout"            # the connection sent no request for too long and is closed
BUSY = "busy"                    # too many connections: this one is closed to make room
INTERNAL = "internal"            # a bug: the daemon logs the traceback


class ProtocolViolation(Exception):
    def __init__(self, code: str, message: str, req_id: Any = None):
        super().__init__(message)
        self.code, self.message, self.req_id = code, message, req_id


@dataclass
class Request:
    id: Any
    cmd: str
    args: dict[str, Any] = field(default_factory=dict)


def encode(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_default) + "\n").encode()


def _default(o: Any) -> Any:
    # numpy scalars and paths end up in status dicts; make them plain JSON.
    if hasattr(o, "item"):
        return o.item()
    return str(o)


def request(req_id: Any, cmd: str, **args: Any) -> bytes:
    return encode({"id": req_id, "cmd": cmd, "args": args})


def reply_ok(req_id: Any, result: Any) -> bytes:
    return encode({"id": req_id, "ok": True, "result": result})


def reply_error(req_id: Any, code: str, message: str) -> bytes:
    return encode({"id": req_id, "ok": False, "error": {"code": code, "message": message}})


class _LongInt(str):
    """A JSON integer too long to be converted (Python refuses > 4300 digits; nobody needs > 18)."""


def _parse_int(text: str) -> int | _LongInt:
    return int(text) if len(text.lstrip("-")) <= ID_MAX_DIGITS else _LongInt(text)


def parse_request(line: bytes) -> Request:
    """Validate one request line; raises :class:`ProtocolViolation` naming the problem."""
    if len(line) > MAX_LINE:
        raise ProtocolViolation(BAD_REQUEST, f"request longer than {MAX_LINE} bytes")
    try:
        obj = json.loads(line.decode("utf-8"), parse_int=_parse_int)
    except UnicodeDecodeError as exc:
        raise ProtocolViolation(BAD_REQUEST, f"not UTF-8 at byte {exc.start}") from None
    except json.JSONDecodeError as exc:
        raise ProtocolViolation(BAD_REQUEST, f"not JSON at byte {exc.pos}: {exc.msg}") from None
    except (ValueError, RecursionError) as exc:  # e.g. nesting deeper than the parser allows
        raise ProtocolViolation(BAD_REQUEST, f"not JSON: {str(exc)[:80]}") from None
    if not isinstance(obj, dict):
        raise ProtocolViolation(BAD_REQUEST, "a request must be a JSON object")
    req_id = obj.get("id")
    if isinstance(req_id, _LongInt):
        raise ProtocolViolation(BAD_REQUEST, f"id: an integer of {len(req_id.lstrip('-'))} digits, "
                                             f"at most {ID_MAX_DIGITS}")
    if isinstance(req_id, bool) or (req_id is not None and not isinstance(req_id, (int, str))):
        raise ProtocolViolation(BAD_REQUEST, "id: must be an integer or string")
    if isinstance(req_id, str) and len(req_id) > ID_MAX_CHARS:
        raise ProtocolViolation(BAD_REQUEST, f"id: a string of {len(req_id)} characters, at most {ID_MAX_CHARS}")
    cmd = obj.get("cmd")
    if not isinstance(cmd, str):
        raise ProtocolViolation(BAD_REQUEST, "cmd missing or not a string", req_id)
    if cmd not in COMMANDS:
        raise ProtocolViolation(UNKNOWN_COMMAND, f"unknown command {cmd!r} (known: {', '.join(COMMANDS)})", req_id)
    args = obj.get("args", {})
    if args is None:
        args = {}
    if not isinstance(args, dict):
        raise ProtocolViolation(BAD_REQUEST, "args must be an object", req_id)
    try:
        model = validate(cmd, args)
    except ArgsError as exc:
        raise ProtocolViolation(BAD_ARGS, str(exc), req_id) from None
    return Request(req_id, cmd, model.model_dump(exclude_none=True))


def parse_reply(line: bytes) -> dict[str, Any]:
    try:
        obj = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProtocolViolation(BAD_REQUEST, f"daemon sent a malformed line: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolViolation(BAD_REQUEST, "daemon sent a non-object line")
    return obj
