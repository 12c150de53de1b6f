"""Framed messages on a loopback stream: how a fake served in another process and the driver's
backend talk (``docs/protocols/fake-endpoints.md``). One fact per place: the framing lives here,
the colour frame protocol in ``drivers.colour.stream``, the USB forwarding in ``drivers.depthcam.remote``.

A message is ``MAGIC (4 bytes) · header length (u32 LE) · payload length (u32 LE) · header ·
payload``: the header is a UTF-8 JSON object, the payload raw bytes (image data, a USB transfer).
:func:`pack` and :class:`MessageReader` are pure; :func:`send` / :func:`recv` do the socket I/O.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
from typing import Any
from urllib.parse import urlsplit

from drivers.errors import ProtocolError

MAGIC = b"RGW1"
PREFIX = struct.Struct("<4sII")
MAX_HEADER = 64 * 1024
MAX_PAYLOAD = 64 * 1024 * 1024  # larger than any frame either side sends
URL_SCHEME = "tcp"


def parse_url(url: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` -> (host, port); ValueError naming what is wrong."""
    parts = urlsplit(url)
    if parts.scheme != URL_SCHEME or not parts.hostname or parts.path not in ("", "/"):
        raise ValueError(f"expected {URL_SCHEME}://HOST:PORT")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not port:
        raise ValueError(f"expected {URL_SCHEME}://HOST:PORT with a port 1..65535")
    return parts.hostname, port


def is_url(device: object) -> bool:
    return isinstance(device, str) and device.startswith(URL_SCHEME + "://")


def pack(header: dict[str, Any], payload: bytes = b"") -> bytes:
    h = json.dumps(header, separators=(",", ":")).encode()
    return PREFIX.pack(MAGIC, len(h), len(payload)) + h + payload


class MessageReader:
    """Incremental parser: ``feed(bytes)`` -> complete ``(header, payload)`` messages; a bad prefix or
    header raises ProtocolError with the stream offset of the message."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._offset = 0  # stream offset of _buf[0]

    def feed(self, data: bytes) -> list[tuple[dict[str, Any], bytes]]:
        self._buf += data
        out = []
        while len(self._buf) >= PREFIX.size:
            magic, hn, pn = PREFIX.unpack_from(self._buf)
            if magic != MAGIC:
                raise ProtocolError(f"bad message magic {bytes(magic)!r}", offset=self._offset)
            if hn > MAX_HEADER or pn > MAX_PAYLOAD:
                raise ProtocolError(f"message too large (header {hn}, payload {pn} bytes)", offset=self._offset + 4)
            end = PREFIX.size + hn + pn
            if len(self._buf) < end:
                break
            try:
                header = json.loads(bytes(self._buf[PREFIX.size:PREFIX.size + hn]))
            except ValueError:
                raise ProtocolError("message header is not JSON", offset=self._offset + PREFIX.size) from None
            if not isinstance(header, dict):
                raise ProtocolError("message header is not a JSON object", offset=self._offset + PREFIX.size)
            out.append((header, bytes(self._buf[PREFIX.size + hn:end])))
            del self._buf[:end]
            self._offset += end
        return out


def send(sock: socket.socket, header: dict[str, Any], payload: bytes = b"") -> None:
    sock.sendall(pack(header, payload))


def recv(sock: socket.socket, reader: MessageReader) -> tuple[dict[str, Any], bytes]:
    """The next message; ConnectionError if the peer closed. Socket timeouts pass through."""
    while True:
        msgs = reader.feed(b"")
        if msgs:
            return msgs[0]
        data = sock.recv(1 << 20)
        if not data:
            raise ConnectionError("peer closed the connection")
        msgs = reader.feed(data)
        if msgs:
            if len(msgs) > 1:  # request/reply: never more than one in flight
                raise ProtocolError("unexpected extra message", offset=0)
            return msgs[0]


class Server:
    """Serves ``tcp://host:port``: one thread per connection; ``session_factory()`` makes the object
    that answers that connection's requests (``handle(header, payload) -> (header, payload)``) and is
    ``close()``d when the peer goes. ``start()`` / ``stop()`` / ``url``; stop() closes every connection
    (to the driver: the device was unplugged)."""

    def __init__(self, session_factory, host: str = "127.0.0.1", port: int = 0, name: str = "wire"):
        self.session_factory, self.host, self.port, self.name = session_factory, host, port, name
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._conns: set[socket.socket] = set()
        self._threads: list[Any] = []
        self._lock = threading.Lock()

    @property
    def url(self) -> str:
        return f"{URL_SCHEME}://{self.host}:{self.port}"

    def start(self) -> Server:
        self._stop.clear()
        lst = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        lst.bind((self.host, self.port))
        lst.listen(8)
        lst.settimeout(0.05)
        self._listener = lst
        self.port = lst.getsockname()[1]
        t = threading.Thread(target=self._accept_loop, name=f"{self.name}-accept", daemon=True)
        t.start()
        self._threads = [t]
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        with self._lock:
            conns = list(self._conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        for t in self._threads:
            t.join(timeout=5)
        self._threads = []

    def __enter__(self) -> Server:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()  # type: ignore[union-attr]
            except socket.timeout:
                continue
            except (OSError, AttributeError):
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns.add(conn)
            t = threading.Thread(target=self._serve, args=(conn,), name=f"{self.name}-conn", daemon=True)
            t.start()
            self._threads.append(t)

    def _serve(self, conn: socket.socket) -> None:
        session = self.session_factory()
        reader = MessageReader()
        try:
            while not self._stop.is_set():
                try:
                    header, payload = recv(conn, reader)
                except (ConnectionError, OSError, ProtocolError):
                    return
                reply, data = session.handle(header, payload)
                try:
                    send(conn, reply, data)
                except OSError:
                    return
        finally:
            session.close()
            with self._lock:
                self._conns.discard(conn)
            conn.close()
