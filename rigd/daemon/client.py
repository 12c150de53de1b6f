"""Talk to a running daemon over its control socket (used by the CLI and tests)."""

from __future__ import annotations

import itertools
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rigd.daemon import protocol as P
from rigd.errors import UserError


class ClientError(UserError):
    """A problem talking to the daemon, or the daemon said no. Exit code 1, or 2 when the
    daemon refused the request itself as bad input (``bad_request`` / ``bad_args``)."""

    exit_code = 1

    def __init__(self, message: str, *, code: str = "", hint: str | None = None):
        super().__init__(message, hint=hint, exit_code=2 if code in (P.BAD_ARGS, P.BAD_REQUEST) else None)
        self.code = code


class Client:
    def __init__(self, path: str | os.PathLike[str], timeout_s: float = 30.0):
        self.path = Path(path)
        self.timeout_s = timeout_s
        self._ids = itertools.count(1)

    def _connect(self) -> socket.socket:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        s.settimeout(self.timeout_s)
        try:
            _connect_waiting(s, self.path, self.timeout_s)
        except FileNotFoundError:
            s.close()
            raise ClientError(f"is rigd daemon running? socket {self.path} not found") from None
        except PermissionError:
            s.close()
            raise ClientError(f"permission denied on {self.path}: you are not in the socket's group "
                              f"(ask an admin: usermod -aG rigd $USER, then log in again)") from None
        except ConnectionRefusedError:
            s.close()
            raise ClientError(f"is rigd daemon running? socket {self.path} exists but nobody answers") from None
        except OSError as exc:
            s.close()
            raise ClientError(f"cannot connect to {self.path}: {exc.strerror or exc}") from None
        return s

    def call(self, cmd: str, **args: Any) -> Any:
        """One request, one reply; returns ``result`` or raises :class:`ClientError`.

        The arguments are checked first with the server's own models (bad input: exit 2,
        nothing sent)."""
        _check_args(cmd, args)
        s = self._connect()
        try:
            req_id = next(self._ids)
            _send(s, P.request(req_id, cmd, **args))
            reply = P.parse_reply(_readline(s, self.timeout_s, self.path))
        finally:
            s.close()
        return _result(reply)

    def subscribe(self, interval_s: float = 0.5) -> Iterator[dict]:
        """Yield status dicts until the daemon goes away (then ClientError)."""
        _check_args("subscribe", {"interval_s": interval_s})
        s = self._connect()
        try:
            _send(s, P.request(next(self._ids), "subscribe", interval_s=interval_s))
            reader = _LineReader(s)
            _result(P.parse_reply(reader.readline(self.timeout_s, self.path)))
            while True:
                line = reader.readline(max(self.timeout_s, 5 * interval_s), self.path)
                msg = P.parse_reply(line)
                if msg.get("event") == "status":
                    yield msg["status"]
        finally:
            s.close()


def _check_args(cmd: str, args: dict) -> None:
    from rigd.daemon.args import ArgsError, validate

    try:
        validate(cmd, args)
    except ArgsError as exc:
        raise ClientError(f"{exc.field}: {exc.message}", code=P.BAD_ARGS) from None


def _connect_waiting(s: socket.socket, path: Path, timeout_s: float) -> None:
    """connect(), waiting while the daemon's accept queue is full (a burst of clients).

    A Unix socket with a timeout is non-blocking underneath, and a full queue then fails
    at once with EAGAIN instead of waiting: retry until the timeout."""
    deadline = time.monotonic() + timeout_s
    delay = 0.002
    while True:
        try:
            s.connect(str(path))
            return
        except BlockingIOError:
            if time.monotonic() + delay > deadline:
                raise TimeoutError(f"the daemon did not accept the connection within {timeout_s:g} s") from None
            time.sleep(delay)  # backing off between connect attempts; no event to wait on
            delay = min(delay * 2, 0.1)


def _send(s: socket.socket, data: bytes) -> None:
    # A refused peer is told why and disconnected at once; its reply may already be waiting,
    # so a failed send is not the end: the read that follows reports what the daemon said.
    try:
        s.sendall(data)
    except (BrokenPipeError, ConnectionResetError):
        pass


def _result(reply: dict) -> Any:
    if reply.get("ok"):
        return reply.get("result")
    err = reply.get("error") or {}
    raise ClientError(str(err.get("message", "the daemon refused (no message)")), code=str(err.get("code", "")))


class _LineReader:
    def __init__(self, s: socket.socket):
        self.s, self.buf = s, b""

    def readline(self, timeout_s: float, path: Path) -> bytes:
        self.s.settimeout(timeout_s)
        while b"\n" not in self.buf:
            try:
                chunk = self.s.recv(65536)
            except TimeoutError:
                raise ClientError(f"rigd daemon on {path} did not answer within {timeout_s:g} s") from None
            except OSError as exc:
                raise ClientError(f"lost the connection to rigd daemon: {exc.strerror or exc}") from None
            if not chunk:
                raise ClientError("rigd daemon closed the connection")
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line


def _readline(s: socket.socket, timeout_s: float, path: Path) -> bytes:
    return _LineReader(s).readline(timeout_s, path)
