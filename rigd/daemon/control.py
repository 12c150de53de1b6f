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
import socket
import stat
import struct
import threading
import time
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


# Bounds of the control socket (docs/control-protocol.md). Idle connections cost a file
# descriptor, not a thread: one selector thread reads every connection, a small pool runs
# the commands, and each status stream (subscribe) has its own thread.
MAX_CONNECTIONS = 256      # open connections; the longest-idle one is closed to admit a new one
WORKERS = 8                # commands handled at once
MAX_SUBSCRIBERS = 32       # concurrent status streams
IDLE_TIMEOUT_S = 30.0      # a connection that sends no request for this long is closed
SEND_TIMEOUT_S = 2.0       # a client that does not read its reply is dropped
EVICT_MIN_IDLE_S = 0.05    # a new connection only displaces one silent at least this long


class _Conn:
    """One client connection as the selector thread sees it."""

    __slots__ = ("sock", "buf", "queue", "busy", "last", "closed", "eof")

    def __init__(self, sock: socket.socket, now: float):
        self.sock, self.buf, self.queue = sock, b"", []
        self.busy, self.last, self.closed, self.eof = False, now, False, False


class ControlServer:
    """Selector loop + worker pool. ``handler(request) -> result`` or raises CommandError."""

    def __init__(self, path: str | os.PathLike[str], handler: Handler, *, mode: int = 0o660,
                 group: str | None = None, policy: PeerPolicy | None = None,
                 status: Callable[[], dict] | None = None, subscribe_interval_s: float = 0.5,
                 on_warning: Callable[[str], None] | None = None, max_connections: int = MAX_CONNECTIONS,
                 idle_timeout_s: float = IDLE_TIMEOUT_S, workers: int = WORKERS,
                 max_subscribers: int = MAX_SUBSCRIBERS):
        self.path = Path(path)
        self.handler, self.mode, self.group = handler, mode, group
        self.status = status
        self.subscribe_interval_s = subscribe_interval_s
        self.max_connections, self.idle_timeout_s = max_connections, idle_timeout_s
        self.workers, self.max_subscribers = workers, max_subscribers
        self._warn = on_warning or (lambda m: log.warning("%s", m))
        if policy is None:
            policy, warning = policy_for_group(group)
            if warning:
                self._warn(warning)
        self.policy = policy
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conns: dict[int, _Conn] = {}   # fd -> connection, owned by the selector thread
        self._streams: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._done: list[_Conn] = []          # workers hand finished connections back here
        self._wake_r, self._wake_w = socket.socketpair()
        self._pool = None
        self.refused = 0
        self.dropped_idle = 0
        self.evicted = 0

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        from concurrent.futures import ThreadPoolExecutor

        from rigd.errors import UserError

        try:
            self._bind()
        except OSError as exc:
            raise UserError(f"cannot create the control socket {self.path}: {exc.strerror or exc}",
                            hint="under systemd RuntimeDirectory=rigd provides /run/rigd; "
                                 "elsewhere set control.socket (or --socket) to a writable place",
                            exit_code=1) from None
        self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="rigd-control-cmd")
        self._thread = threading.Thread(target=self._loop, name="rigd-control", daemon=True)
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
        s.listen(socket.SOMAXCONN)  # a burst of clients waits in the kernel queue, not refused
        s.setblocking(False)
        self._sock = s

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._wake()
        if self._thread:
            self._thread.join(timeout_s)
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        if self._thread is None or not self._thread.is_alive():
            for w in (self._wake_r, self._wake_w):
                w.close()
        with self._lock:
            streams = list(self._streams)
        for c in streams:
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

    @property
    def open_connections(self) -> int:
        return len(self._conns) + len(self._streams)

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    # -- the selector thread -----------------------------------------------------------------
    def _loop(self) -> None:
        import selectors

        assert self._sock is not None
        sel = selectors.DefaultSelector()
        sel.register(self._sock, selectors.EVENT_READ, "listen")
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._listening = True
        try:
            while not self._stop.is_set():
                if not self._listening and self._room(sel):
                    sel.register(self._sock, selectors.EVENT_READ, "listen")
                    self._listening = True
                for key, _ in sel.select(0.2 if self._listening else EVICT_MIN_IDLE_S):
                    if key.data == "listen":
                        self._accept(sel)
                    elif key.data == "wake":
                        try:
                            self._wake_r.recv(4096)
                        except OSError:
                            pass
                    else:
                        self._read(sel, key.data)
                self._collect(sel)
                self._drop_idle(sel)
        finally:
            for c in list(self._conns.values()):
                self._close(sel, c)
            sel.close()

    def _accept(self, sel) -> None:
        import selectors

        for _ in range(64):  # drain a burst, but let reads in between
            if not self._room(sel):
                # Full of busy connections: new clients wait in the kernel queue (not refused)
                # until one finishes or goes idle.
                sel.unregister(self._sock)
                self._listening = False
                return
            try:
                sock, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            sock.settimeout(SEND_TIMEOUT_S)  # replies: a client that does not read is dropped
            try:
                pid, uid, gid = peer_credentials(sock)
            except OSError:
                sock.close()
                continue
            why = self.policy.refusal(pid, uid, gid)
            if why:
                self.refused += 1
                self._warn(f"control: refused {why}")
                _send(sock, P.reply_error(None, P.FORBIDDEN, why))
                sock.close()
                continue
            c = _Conn(sock, time.monotonic())
            self._conns[sock.fileno()] = c
            sel.register(sock, selectors.EVENT_READ, c)

    def _room(self, sel) -> bool:
        """Room for one more connection, closing the longest-idle one if needed."""
        if len(self._conns) < self.max_connections:
            return True
        now = time.monotonic()
        idle = sorted((c for c in self._conns.values() if not c.busy and not c.queue and not c.eof
                       and now - c.last >= EVICT_MIN_IDLE_S), key=lambda c: c.last)
        for victim in idle:
            if _has_data(victim.sock):
                continue  # its request is on the way: read it, do not evict it
            _send_nowait(victim.sock, P.reply_error(None, P.BUSY, f"{self.max_connections} connections open: "
                                                                  "closing this idle one"))
            self.evicted += 1
            self._close(sel, victim)
            return True
        return False

    def _read(self, sel, c: _Conn) -> None:
        try:
            chunk = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError, TimeoutError):
            return
        except OSError:
            chunk = b""
        if not chunk:  # the client is done sending: answer what it sent, then close
            sel.unregister(c.sock)
            c.eof = True
            self._dispatch(sel, c)
            self._close_if_done(sel, c)
            return
        c.last = time.monotonic()
        c.buf += chunk
        while b"\n" in c.buf:
            line, c.buf = c.buf.split(b"\n", 1)
            if line.strip():
                c.queue.append(line)
        if len(c.buf) > P.MAX_LINE:
            c.queue.append(c.buf)  # parse_request refuses it; the connection then ends
            c.buf = b""
        self._dispatch(sel, c)

    def _dispatch(self, sel, c: _Conn) -> None:
        """Start the connection's next request (one at a time per connection, in order)."""
        while not c.busy and c.queue:
            line = c.queue.pop(0)
            req = None
            if len(line) <= P.MAX_LINE:
                try:
                    req = P.parse_request(line)
                except P.ProtocolViolation as exc:  # answered here: no command runs
                    if not _send(c.sock, P.reply_error(exc.req_id, exc.code, exc.message)):
                        self._close(sel, c)
                        return
                    continue
                if req.cmd == "subscribe":
                    self._start_stream(sel, c, req)
                    return
            c.busy = True
            self._pool.submit(self._work, c, line, req)

    def _work(self, c: _Conn, line: bytes, req: P.Request | None) -> None:
        if req is None:
            ok = _send(c.sock, P.reply_error(None, P.BAD_REQUEST, f"request longer than {P.MAX_LINE} bytes"))
            keep = False
        else:
            ok, keep = self._one(c.sock, req), True
        with self._lock:
            if not (ok and keep):
                c.closed = True
            self._done.append(c)
        self._wake()

    def _collect(self, sel) -> None:
        with self._lock:
            done, self._done = self._done, []
        for c in done:
            c.busy = False
            c.last = time.monotonic()
            if c.closed:
                self._close(sel, c)
            else:
                self._dispatch(sel, c)
                self._close_if_done(sel, c)

    def _close_if_done(self, sel, c: _Conn) -> None:
        if c.eof and not c.busy and not c.queue and c.sock.fileno() in self._conns:
            self._close(sel, c)

    def _drop_idle(self, sel) -> None:
        now = time.monotonic()
        for c in [c for c in self._conns.values() if not c.busy and not c.queue
                  and now - c.last > self.idle_timeout_s]:
            _send_nowait(c.sock, P.reply_error(None, P.IDLE, f"no request for {self.idle_timeout_s:g} s: "
                                                             "connection closed"))
            self.dropped_idle += 1
            self._close(sel, c)

    def _close(self, sel, c: _Conn) -> None:
        if c.sock.fileno() < 0:
            return
        self._conns.pop(c.sock.fileno(), None)
        try:
            sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        c.sock.close()

    def _one(self, conn: socket.socket, req: P.Request) -> bool:
        """Answer one parsed request; False when the reply could not be sent."""
        try:
            result = self.handler(req)
        except CommandError as exc:
            return _send(conn, P.reply_error(req.id, exc.code, exc.message))
        except Exception as exc:  # a bug in a handler must not kill the server
            log.exception("control: %s failed", req.cmd)
            return _send(conn, P.reply_error(req.id, P.INTERNAL, f"{type(exc).__name__}: {exc}"))
        return _send(conn, P.reply_ok(req.id, result))

    # -- status streams ----------------------------------------------------------------------
    def _start_stream(self, sel, c: _Conn, req: P.Request) -> None:
        self._conns.pop(c.sock.fileno(), None)
        if not c.eof:
            sel.unregister(c.sock)
        with self._lock:
            full = len(self._streams) >= self.max_subscribers
            if not full:
                self._streams.add(c.sock)
        if full:
            _send(c.sock, P.reply_error(req.id, P.BUSY, f"{self.max_subscribers} status streams open; try again"))
            c.sock.close()
            return
        threading.Thread(target=self._subscribe, args=(c.sock, req), name="rigd-control-stream",
                         daemon=True).start()

    def _subscribe(self, conn: socket.socket, req: P.Request) -> None:
        try:
            if self.status is None:
                _send(conn, P.reply_error(req.id, P.UNKNOWN_COMMAND, "this server has no status stream"))
                return
            interval = req.args.get("interval_s") or self.subscribe_interval_s
            if not _send(conn, P.reply_ok(req.id, {"interval_s": interval})):
                return
            while not self._stop.is_set():
                if not _send(conn, P.encode({"event": "status", "status": self.status()})):
                    return
                if self._stop.wait(interval):
                    return
        finally:
            with self._lock:
                self._streams.discard(conn)
            conn.close()


def _send(conn: socket.socket, data: bytes) -> bool:
    try:
        conn.sendall(data)
        return True
    except OSError:
        return False


def _has_data(conn: socket.socket) -> bool:
    """Bytes (or a hang-up) are waiting on ``conn``; never blocks (its own timeout would)."""
    import select

    poller = select.poll()  # not select(): descriptors above 1024 are normal under a flood
    try:
        poller.register(conn, select.POLLIN)
        return bool(poller.poll(0))
    except (OSError, ValueError):
        return False


def _send_nowait(conn: socket.socket, data: bytes) -> None:
    """Best effort: a goodbye line for a connection about to be closed, never blocking."""
    try:
        conn.setblocking(False)
        conn.send(data)
    except OSError:
        pass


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
