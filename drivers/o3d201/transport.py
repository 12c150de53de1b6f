"""Byte movers for the O3D201: XML-RPC over HTTP and the TCP image channel, each with timeouts.

Socket-level failures become typed errors here: refused/unreachable ->
DeviceNotFound or DeviceDisconnected, timeouts -> DeviceTimeout, reset/closed ->
DeviceDisconnected. Protocol checks stay in ``protocol.py``.
"""

from __future__ import annotations

import errno
import http.client
import socket
import threading
import time
import xmlrpc.client

from drivers.errors import DeviceDisconnected, DeviceError, DeviceNotFound, DeviceTimeout, ProtocolError
from drivers.o3d201 import protocol as p


class TimeoutTransport(xmlrpc.client.Transport):
    """An xmlrpc Transport whose HTTP connection has a socket timeout and can be cut from outside."""

    def __init__(self, timeout_s: float):
        super().__init__()
        self.timeout_s = timeout_s
        self.cut = False

    def make_connection(self, host):
        if self.cut:  # xmlrpc retries a dropped connection once: not past the call's deadline
            raise TimeoutError("the call's deadline passed")
        conn = super().make_connection(host)
        conn.timeout = self.timeout_s
        return conn

    def abort(self) -> None:
        """Shut the current connection's socket down: a blocked read returns at once."""
        self.cut = True
        conn = self._connection[1] if self._connection else None
        sock = getattr(conn, "sock", None)
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


def excerpt(data: object, limit: int = 60) -> str:
    """A short, escaped piece of whatever a device sent: safe to print on a terminal."""
    text = data.decode("latin-1") if isinstance(data, (bytes, bytearray)) else str(data)
    cut = text[:limit]
    return ascii(cut)[1:-1] + (f"... ({len(text)} chars)" if len(text) > limit else "")


def _os_error(exc: OSError, what: str, device: str) -> DeviceError:
    if isinstance(exc, (socket.timeout, TimeoutError)):
        return DeviceTimeout(f"{what}: no answer (timeout)", device=device)
    if isinstance(exc, ConnectionRefusedError):
        return DeviceNotFound(f"{what}: connection refused (is the camera on this address/port?)", device=device)
    if isinstance(exc, socket.gaierror):
        return DeviceNotFound(f"{what}: host name does not resolve ({exc.strerror})", device=device)
    if exc.errno in (errno.EHOSTUNREACH, errno.ENETUNREACH, errno.EHOSTDOWN):
        return DeviceNotFound(f"{what}: host unreachable ({exc.strerror})", device=device)
    return DeviceDisconnected(f"{what}: {exc.__class__.__name__}: {exc}", device=device)


class XmlRpcLink:
    """Calls ``http://host:port/RPC2`` methods; every call has ``timeout_s``; one call at a time."""

    def __init__(self, host: str, port: int, timeout_s: float, device: str = ""):
        self.url = f"http://{host}:{port}/RPC2"
        self.timeout_s = timeout_s
        self.device = device
        self._lock = threading.Lock()
        self._transport = TimeoutTransport(timeout_s)
        self._proxy = xmlrpc.client.ServerProxy(self.url, transport=self._transport, allow_none=True)

    def call(self, method: str, *params) -> list:
        """Call and check the status; returns the reply array (status first).

        ``timeout_s`` bounds the whole call, not each read: a server that trickles its
        answer byte by byte is cut off at the deadline (DeviceTimeout).
        """
        with self._lock:
            expired = threading.Event()

            def cut() -> None:
                expired.set()
                self._transport.abort()

            self._transport.cut = False
            timer = threading.Timer(self.timeout_s, cut)
            timer.daemon = True
            timer.start()
            try:
                reply = getattr(self._proxy, method)(*params)
            except Exception as exc:
                if expired.is_set():
                    self._transport.close()
                    raise DeviceTimeout(f"{method}: no complete answer within {self.timeout_s:g} s",
                                        device=self.device) from exc
                raise self._error(method, exc) from exc
            finally:
                timer.cancel()
        try:
            return p.check_reply(method, reply)
        except DeviceError as exc:
            exc.device = self.device
            raise

    def _error(self, method: str, exc: Exception) -> DeviceError:
        if isinstance(exc, xmlrpc.client.Fault):
            return ProtocolError(f"{method}: XML-RPC fault {exc.faultCode}: {excerpt(exc.faultString)}",
                                 device=self.device)
        if isinstance(exc, xmlrpc.client.ProtocolError):
            return ProtocolError(f"{method}: HTTP {exc.errcode} {excerpt(exc.errmsg)}", device=self.device)
        if isinstance(exc, (http.client.HTTPException, xmlrpc.client.ResponseError)):
            return ProtocolError(f"{method}: not an XML-RPC answer: {excerpt(exc)}", device=self.device)
        if isinstance(exc, OSError):
            return _os_error(exc, method, self.device)
        # expat errors on garbage bodies
        return ProtocolError(f"{method}: unparsable XML-RPC reply: {excerpt(exc)}", device=self.device)

    def close(self) -> None:
        try:
            self._proxy("close")()
        except Exception:  # noqa: BLE001 - closing is best effort
            pass


class ImageChannel:
    """The TCP image socket: send request letters, receive parsed image blocks."""

    def __init__(self, host: str, port: int, timeout_s: float, device: str = ""):
        self.device = device
        self.host, self.port = host, port
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            raise _os_error(exc, f"image channel {host}:{port}", device) from exc
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._parser = p.ImageStreamParser()
        self._ready: list[tuple[p.Image, int]] = []  # (image, monotonic ns its last byte arrived)
        self.bytes_received = 0

    def send(self, data: bytes, timeout_s: float) -> None:
        try:
            self._sock.settimeout(timeout_s)
            self._sock.sendall(data)
        except OSError as exc:
            raise _os_error(exc, "image channel send", self.device) from exc

    def read_image(self, timeout_s: float) -> tuple[p.Image, int]:
        """Next complete image and the host monotonic ns its last byte arrived."""
        deadline = time.monotonic() + timeout_s
        while not self._ready:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeout(f"no image within {timeout_s:.3g} s", device=self.device)
            try:
                self._sock.settimeout(left)
                chunk = self._sock.recv(65536)
            except OSError as exc:
                raise _os_error(exc, "image channel", self.device) from exc
            t_arrival = time.monotonic_ns()
            if not chunk:
                if self._parser.in_block:
                    self._parser.close()  # raises ProtocolError: truncated header / data
                raise DeviceDisconnected("image channel closed by the camera", device=self.device)
            self.bytes_received += len(chunk)
            self._ready.extend((img, t_arrival) for img in self._parser.feed(chunk))
        return self._ready.pop(0)

    def close(self, quit: bool = True) -> None:
        if quit:
            try:
                self._sock.settimeout(0.2)
                self._sock.sendall(p.QUIT)
            except OSError:
                pass
        try:
            self._sock.close()
        except OSError:
            pass
