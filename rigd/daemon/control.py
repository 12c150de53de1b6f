"""The control socket: a Unix stream socket speaking :mod:`rigd.daemon.protocol`.

No network listener, ever. Access control in two layers:

1. file mode + group on the socket (``cfg.control.mode``, ``cfg.control.group``):
   the kernel refuses ``connect()`` to anyone without write permission;
2. ``SO_PEERCRED`` on every accepted connection (:class:`PeerPolicy`): uid 0,
   the daemon's own uid and members of the group are served, anybody else gets
   one ``forbidden`` reply and is disconnected. The allowed set is injectable so
   tests can refuse a client without root tricks.
"""

from __future__ import annotations

import grp
import logging
import os
import pwd
import select
import socket
import stat
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rigd.daemon import protocol as P

log = logging.getLogger("rigd.control")


class CommandError(Exception):
    """Raised by a command handler: becomes an ``ok: false`` reply with this code and message."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code, self.message = code, message


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the process on the other end of a Unix socket."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", raw)


def process_groups(pid: int, uid: int, gid: int) -> set[int]:
    """Primary + supplementary groups of the peer process (from /proc, else from the user database)."""
    groups = {gid}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("Groups:"):
                groups.update(int(g) for g in line.split()[1:])
                return groups
    except OSError:
        pass
    try:
        groups.update(os.getgrouplist(pwd.getpwuid(uid).pw_name, gid))
    except KeyError:
        pass
    return groups


def _user(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return str(uid)


@dataclass
class PeerPolicy:
    owner_uid: int = field(default_factory=os.getuid)
    allowed_gids: frozenset[int] = frozenset()
    group_name: str | None = None
    allow_root: bool = True
    groups_of: Callable[[int, int, int], set[int]] = process_groups

    def refusal(self, pid: int, uid: int, gid: int) -> str | None:
        """None when the peer may use the socket, else the message it is told."""
        if (uid == 0 and self.allow_root) or uid == self.owner_uid:
            return None
        if self.allowed_gids & self.groups_of(pid, uid, gid):
            return None
        who = f"user {_user(uid)} (uid {uid}, pid {pid})"
        if self.group_name:
            return (f"{who} may not control rigd: not in group {self.group_name!r} "
                    f"(an admin can run: usermod -aG {self.group_name} {_user(uid)})")
        return f"{who} may not control rigd: only its owner {_user(self.owner_uid)} and root may"


def policy_for_group(group: str | None, owner_uid: int | None = None) -> tuple[PeerPolicy, str | None]:
    """The policy for ``cfg.control.group``; second value is a warning when the group does not exist."""
    owner = os.getuid() if owner_uid is None else owner_uid
    if not group:
        return PeerPolicy(owner_uid=owner), None
    try:
        gid = grp.getgrnam(group).gr_gid
    except KeyError:
        return PeerPolicy(owner_uid=owner, group_name=None), (
            f"group {group!r} does not exist: the control socket is usable by its owner and root only "
            f"(create it with `groupadd --system {group}` and restart rigd)")
    return PeerPolicy(owner_uid=owner, allowed_gids=frozenset({gid}), group_name=group), None


Handler = Callable[[P.Request], Any]


class ControlServer:
    """Accept loop + one thread per connection. ``handler(request) -> result`` or raises CommandError."""

    def __init__(self, path: str | os.PathLike[str], handler: Handler, *, mode: int = 0o660,
                 group: str | None = None, policy: PeerPolicy | None = None,
                 status: Callable[[], dict] | None = None, subscribe_interval_s: float = 0.5,
                 on_warning: Callable[[str], None] | None = None):
        self.path = Path(path)
        self.handler, self.mode, self.group = handler, mode, group
        self.status = status
        self.subscribe_interval_s = subscribe_interval_s
        self._warn = on_warning or (lambda m: log.warning("%s", m))
        if policy is None:
            policy, warning = policy_for_group(group)
            if warning:
                self._warn(warning)
        self.policy = policy
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self.refused = 0

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        from rigd.errors import UserError

        try:
            self._bind()
        except OSError as exc:
            raise UserError(f"cannot create the control socket {self.path}: {exc.strerror or exc}",
                            hint="under systemd RuntimeDirectory=rigd provides /run/rigd; "
                                 "elsewhere set control.socket (or --socket) to a writable place",
                            exit_code=1) from None
        self._thread = threading.Thread(target=self._accept_loop, name="rigd-control", daemon=True)
        self._thread.start()

    def _bind(self) -> None:
        from rigd.errors import UserError

        if len(os.fsencode(self.path)) > 107:
            raise UserError(f"control socket path {self.path} is longer than 107 bytes (a Unix socket limit)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise UserError(f"control socket path {self.path} exists and is not a socket; remove it")
            if _answers(self.path):
                raise UserError(f"another rigd daemon is already listening on {self.path}", exit_code=1)
            self.path.unlink()  # stale socket of a daemon that died
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o177)  # no window where the socket is world-connectable
        try:
            s.bind(str(self.path))
        except OSError:
            s.close()
            raise
        finally:
            os.umask(old)
        if self.group:
            try:
                os.chown(self.path, -1, grp.getgrnam(self.group).gr_gid)
            except KeyError:
                pass  # warned in policy_for_group
            except PermissionError:
                self._warn(f"cannot give {self.path} to group {self.group!r} (not root and not a member)")
        os.chmod(self.path, self.mode)
        s.listen(16)
        s.setblocking(False)
        self._sock = s

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(timeout_s)
        with self._lock:
            conns = list(self._conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._sock:
            self._sock.close()
            self._sock = None
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass

    # -- serving -----------------------------------------------------------------------------
    def _accept_loop(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            r, _, _ = select.select([self._sock], [], [], 0.2)
            if not r:
                continue
            try:
                conn, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                if self._stop.is_set():
                    return
                raise
            conn.setblocking(True)
            threading.Thread(target=self._serve, args=(conn,), name="rigd-control-conn", daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with self._lock:
            self._conns.add(conn)
        try:
            pid, uid, gid = peer_credentials(conn)
            why = self.policy.refusal(pid, uid, gid)
            if why:
                self.refused += 1
                self._warn(f"control: refused {why}")
                _send(conn, P.reply_error(None, P.FORBIDDEN, why))
                return
            conn.settimeout(0.5)
            buf = b""
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(65536)
                except TimeoutError:
                    continue
                except OSError:
                    return
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    if line.strip() and not self._one(conn, line):
                        return
                if len(buf) > P.MAX_LINE:
                    _send(conn, P.reply_error(None, P.BAD_REQUEST, f"request longer than {P.MAX_LINE} bytes"))
                    return
        finally:
            with self._lock:
                self._conns.discard(conn)
            conn.close()

    def _one(self, conn: socket.socket, line: bytes) -> bool:
        """Answer one request line; False ends the connection."""
        try:
            req = P.parse_request(line)
        except P.ProtocolViolation as exc:
            return _send(conn, P.reply_error(exc.req_id, exc.code, exc.message))
        if req.cmd == "subscribe":
            self._subscribe(conn, req)
            return False
        try:
            result = self.handler(req)
        except CommandError as exc:
            return _send(conn, P.reply_error(req.id, exc.code, exc.message))
        except Exception as exc:  # a bug in a handler must not kill the server
            log.exception("control: %s failed", req.cmd)
            return _send(conn, P.reply_error(req.id, P.INTERNAL, f"{type(exc).__name__}: {exc}"))
        return _send(conn, P.reply_ok(req.id, result))

    def _subscribe(self, conn: socket.socket, req: P.Request) -> None:
        if self.status is None:
            _send(conn, P.reply_error(req.id, P.UNKNOWN_COMMAND, "this server has no status stream"))
            return
        interval = req.args.get("interval_s", self.subscribe_interval_s)
        if not isinstance(interval, (int, float)) or not 0.05 <= interval <= 60:
            _send(conn, P.reply_error(req.id, P.BAD_ARGS, "interval_s must be between 0.05 and 60"))
            return
        if not _send(conn, P.reply_ok(req.id, {"interval_s": interval})):
            return
        conn.settimeout(2.0)  # a client that stops reading is dropped, not waited on forever
        while not self._stop.is_set():
            if not _send(conn, P.encode({"event": "status", "status": self.status()})):
                return
            if self._stop.wait(interval):
                return


def _send(conn: socket.socket, data: bytes) -> bool:
    try:
        conn.sendall(data)
        return True
    except OSError:
        return False


def _answers(path: Path) -> bool:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(0.5)
    try:
        s.connect(str(path))
        return True
    except OSError:
        return False
    finally:
        s.close()
