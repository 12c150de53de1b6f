"""A colour camera on a loopback socket: the ``tcp://HOST:PORT`` capture backend of ColourCamera.

The requests mirror the narrow ``cv2.VideoCapture`` interface ColourCamera uses (see
``docs/protocols/fake-endpoints.md``), each one ``drivers.wire`` message answered by one:

=============================================  ===============================================
request header                                 reply header (+ payload)
=============================================  ===============================================
``{"op": "open", "api": int}``                 ``{"ok": bool, "backend": str}``
``{"op": "set", "prop": int, "value": float}`` ``{"ok": bool}``
``{"op": "get", "prop": int}``                 ``{"value": float}``
``{"op": "grab"}``                             ``{"ok": bool}``
``{"op": "retrieve"}``                         ``{"ok": bool, "shape": [h, w, 3]}`` + BGR uint8 bytes
``{"op": "release"}``                          ``{"ok": true}``
=============================================  ===============================================

Any reply may be ``{"error": str}`` instead (a request the server does not know). A lost
connection reads as a camera that went away: ``isOpened()`` False, ``grab()`` False.
:class:`SocketCapture` is the client (a real capture backend, in the daemon's process);
:class:`CaptureServer` serves any ``cv2.VideoCapture``-like object per connection (the fake's).
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers import wire
from drivers.errors import ProtocolError

BACKEND_NAME = "RIGD-TCP"


class SocketCapture:
    """``cv2.VideoCapture``-like client of a :class:`CaptureServer` at ``url``.

    ``release()`` may be called from another thread while ``grab()`` blocks (ColourCamera does so
    for a stuck read): it shuts the socket down, so the blocked call returns False at once.
    """

    def __init__(self, url: str, api: int = 0, *, connect_timeout_s: float = 2.0, io_timeout_s: float = 30.0):
        self.url = url
        self._lock = threading.Lock()
        self._reader = wire.MessageReader()
        self._open = False
        self._latched_shape: list[int] | None = None
        self.remote_backend = ""
        host, port = wire.parse_url(url)
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError:
            self._sock = None
            return
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.settimeout(io_timeout_s)
        reply, _ = self._call({"op": "open", "api": api})
        self._open = bool(reply.get("ok"))
        self.remote_backend = str(reply.get("backend", ""))

    def _call(self, header: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        with self._lock:
            if self._sock is None:
                return {"ok": False}, b""
            try:
                wire.send(self._sock, header)
                reply, payload = wire.recv(self._sock, self._reader)
            except (OSError, ConnectionError, ProtocolError):
                self._drop()
                return {"ok": False}, b""
        if "error" in reply:
            raise ValueError(f"{self.url}: {reply['error']}")
        return reply, payload

    def _drop(self) -> None:
        self._open = False
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    # --- cv2.VideoCapture interface --------------------------------------------------------------
    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self._open

    def getBackendName(self) -> str:  # noqa: N802
        return BACKEND_NAME + (f"({self.remote_backend})" if self.remote_backend else "")

    def set(self, prop: int, value: float) -> bool:
        return bool(self._call({"op": "set", "prop": int(prop), "value": float(value)})[0].get("ok"))

    def get(self, prop: int) -> float:
        return float(self._call({"op": "get", "prop": int(prop)})[0].get("value", 0.0))

    def grab(self) -> bool:
        return bool(self._call({"op": "grab"})[0].get("ok"))

    def retrieve(self, image=None, flag: int = 0):
        reply, payload = self._call({"op": "retrieve"})
        if not reply.get("ok"):
            return False, None
        shape = tuple(int(n) for n in reply["shape"])
        if int(np.prod(shape)) != len(payload):
            return True, np.frombuffer(payload, np.uint8)  # a malformed frame: the driver's checks catch it
        return True, np.frombuffer(payload, np.uint8).reshape(shape).copy()

    def read(self, image=None):
        if not self.grab():
            return False, None
        return self.retrieve()

    def release(self) -> None:
        sock = self._sock
        self._open = False
        if sock is not None:
            try:  # unblocks a grab() in flight on another thread
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._lock.acquire(timeout=1.0):
            try:
                self._drop()
            finally:
                self._lock.release()


def socket_capture_factory(target: int | str, api: int) -> SocketCapture:
    """``capture_factory`` for ColourCamera's ``tcp://`` devices."""
    return SocketCapture(str(target), api)


class _CaptureSession:
    def __init__(self, open_capture: Callable[[str, int], Any]):
        self.open_capture = open_capture
        self.cap: Any = None

    def handle(self, h: dict[str, Any], payload: bytes) -> tuple[dict[str, Any], bytes]:
        op = h.get("op")
        if op == "open":
            if self.cap is not None:
                self.cap.release()
            self.cap = self.open_capture("stream", int(h.get("api", 0)))
            getter = getattr(self.cap, "getBackendName", None)
            return {"ok": bool(self.cap.isOpened()), "backend": getter() if getter else ""}, b""
        if self.cap is None:
            return {"ok": False}, b""
        if op == "set":
            return {"ok": bool(self.cap.set(int(h["prop"]), float(h["value"])))}, b""
        if op == "get":
            return {"value": float(self.cap.get(int(h["prop"])))}, b""
        if op == "grab":
            return {"ok": bool(self.cap.grab())}, b""
        if op == "retrieve":
            ok, img = self.cap.retrieve()
            if not ok or img is None:
                return {"ok": False}, b""
            img = np.ascontiguousarray(img, dtype=np.uint8)
            return {"ok": True, "shape": list(img.shape)}, img.tobytes()
        if op == "release":
            self.close()
            return {"ok": True}, b""
        return {"error": f"unknown op {op!r}"}, b""

    def close(self) -> None:
        cap, self.cap = self.cap, None
        if cap is not None:
            cap.release()


class CaptureServer(wire.Server):
    """Serves ``open_capture(device, api) -> cv2.VideoCapture-like`` (e.g. a FakeCaptureFactory) at
    ``tcp://host:port``; one capture per connection. ``endpoint()`` points a ColourCamera at it."""

    def __init__(self, open_capture: Callable[[str, int], Any], host: str = "127.0.0.1", port: int = 0,
                 name: str = "colour-stream"):
        super().__init__(lambda: _CaptureSession(open_capture), host, port, name)

    def endpoint(self) -> dict[str, Any]:
        return {"device": self.url}
