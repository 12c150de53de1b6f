"""The depth camera's USB forwarded over a loopback socket: a pyusb backend in the driver's process
whose every call runs on a backend (the fake's) in another process.

``RemoteBackend(url)`` is a ``usb.backend.IBackend``: ``DepthCamera(url="tcp://HOST:PORT")`` passes
it to ``usb.core.find``, so the real pyusb driver code — enumeration, descriptors, string
descriptors, control and bulk transfers, error translation — runs unchanged. ``BackendServer``
serves any IBackend (``FakeDepthCamBackend``) at that URL. Protocol (``drivers.wire`` messages;
``docs/protocols/fake-endpoints.md``): request ``{"call": <IBackend method>, "args": [...]}``,
device and handle objects as ``{"ref": n}``; reply ``{"value": …}`` (descriptors as field dicts,
IN transfers as the payload) or ``{"raise": {"type", "message", "code", "errno"}}``.
A lost connection reads as an unplugged camera (``USBError`` ENODEV).
"""

from __future__ import annotations

import itertools
import socket
import threading
from types import SimpleNamespace
from typing import Any

import usb.backend
import usb.core

from drivers import wire
from drivers.depthcam.usb_errors import no_device_error
from drivers.errors import ProtocolError

# IBackend methods forwarded as they are (arguments are ints, refs, or None)
_PLAIN = ("get_parent", "get_device_descriptor", "get_configuration_descriptor", "get_interface_descriptor",
          "get_endpoint_descriptor", "open_device", "set_configuration", "get_configuration",
          "set_interface_altsetting", "claim_interface", "release_interface", "clear_halt", "reset_device",
          "is_kernel_driver_active", "detach_kernel_driver", "attach_kernel_driver")
_ERRORS = {"USBTimeoutError": usb.core.USBTimeoutError, "USBError": usb.core.USBError}
_PASSED = {"IndexError": IndexError, "NotImplementedError": NotImplementedError, "ValueError": ValueError}


class _Ref:
    """A device or handle that lives in the serving process."""

    __slots__ = ("ref",)

    def __init__(self, ref: int):
        self.ref = ref

    def __repr__(self) -> str:
        return f"<remote usb object {self.ref}>"


def _encode(v: Any) -> Any:
    if isinstance(v, _Ref):
        return {"ref": v.ref}
    if hasattr(v, "__dict__"):  # a descriptor (SimpleNamespace in the fake)
        return {"ns": {k: _encode(x) for k, x in vars(v).items()}}
    if isinstance(v, (bytes, bytearray)):
        return {"hex": bytes(v).hex()}
    if isinstance(v, tuple):
        return {"tuple": [_encode(x) for x in v]}
    if isinstance(v, list):
        return [_encode(x) for x in v]
    return v


def _decode(v: Any) -> Any:
    if isinstance(v, dict):
        if "ns" in v:
            return SimpleNamespace(**{k: _decode(x) for k, x in v["ns"].items()})
        if "hex" in v:
            return bytes.fromhex(v["hex"])
        if "tuple" in v:
            return tuple(_decode(x) for x in v["tuple"])
    if isinstance(v, list):
        return [_decode(x) for x in v]
    return v


class RemoteBackend(usb.backend.IBackend):
    """pyusb backend forwarding to a :class:`BackendServer`; one connection per calling thread, so a
    bulk read blocked on one thread does not hold up a control transfer on another."""

    def __init__(self, url: str, *, connect_timeout_s: float = 2.0, io_timeout_s: float = 60.0):
        super().__init__()
        self.url = url
        self.address = wire.parse_url(url)
        self.connect_timeout_s, self.io_timeout_s = connect_timeout_s, io_timeout_s
        self._local = threading.local()
        for name in _PLAIN:
            setattr(self, name, self._forwarder(name))

    def _conn(self) -> tuple[socket.socket, wire.MessageReader]:
        c = getattr(self._local, "conn", None)
        if c is None:
            try:
                s = socket.create_connection(self.address, timeout=self.connect_timeout_s)
            except OSError:
                raise no_device_error() from None  # nothing listening: no camera on the bus
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(self.io_timeout_s)
            c = self._local.conn = (s, wire.MessageReader())
        return c

    def _call(self, name: str, *args: Any, payload: bytes = b"") -> tuple[Any, bytes]:
        sock, reader = self._conn()
        try:
            wire.send(sock, {"call": name, "args": [_encode(a) for a in args]}, payload)
            reply, data = wire.recv(sock, reader)
        except (OSError, ConnectionError, ProtocolError):
            self._local.conn = None
            sock.close()
            raise no_device_error() from None  # the serving process went away: unplugged
        if "raise" in reply:
            e = reply["raise"]
            if e["type"] in _ERRORS:
                raise _ERRORS[e["type"]](e["message"], e.get("code"), e.get("errno"))
            raise _PASSED.get(e["type"], RuntimeError)(e["message"])
        return _decode(reply.get("value")), data

    def _forwarder(self, name: str):
        def call(*args: Any) -> Any:
            return self._call(name, *args)[0]

        call.__name__ = name
        return call

    def close_device(self, dev_handle):
        try:
            self._call("close_device", dev_handle)
        except usb.core.USBError:
            pass  # closing a handle of a device that is gone succeeds, as with libusb

    def enumerate_devices(self):
        try:
            refs = self._call("enumerate_devices")[0]
        except usb.core.USBError:
            return iter(())  # no server: an empty bus
        return iter([_Ref(r["ref"]) for r in refs])

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        if bmRequestType & 0x80:
            n, reply = self._call("ctrl_transfer", dev_handle, bmRequestType, bRequest, wValue, wIndex,
                                  len(data), timeout)
            memoryview(data).cast("B")[:len(reply)] = reply
            return n
        return self._call("ctrl_transfer", dev_handle, bmRequestType, bRequest, wValue, wIndex, None, timeout,
                          payload=bytes(data) if data is not None else b"")[0]

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        n, data = self._call("bulk_read", dev_handle, ep, intf, len(buff), timeout)
        memoryview(buff).cast("B")[:len(data)] = data
        return n

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        return self._call("bulk_write", dev_handle, ep, intf, None, timeout, payload=bytes(data))[0]


class _BackendSession:
    def __init__(self, backend: usb.backend.IBackend, refs: dict[int, Any], ids: itertools.count,
                 lock: threading.Lock):
        self.backend, self.refs, self.ids, self.lock = backend, refs, ids, lock

    def _ref(self, obj: Any) -> dict[str, int]:
        with self.lock:
            n = next(self.ids)
            self.refs[n] = obj
            if len(self.refs) > 4096:  # old enumerations nobody holds any more
                for k in sorted(self.refs)[:1024]:
                    del self.refs[k]
        return {"ref": n}

    def _arg(self, a: Any) -> Any:
        if isinstance(a, dict) and "ref" in a:
            with self.lock:
                if a["ref"] not in self.refs:
                    raise no_device_error()
                return self.refs[a["ref"]]
        return _decode(a)

    def handle(self, h: dict[str, Any], payload: bytes) -> tuple[dict[str, Any], bytes]:
        import array

        name = h.get("call")
        try:
            args = [self._arg(a) for a in h.get("args", [])]
            be = self.backend
            if name == "enumerate_devices":
                return {"value": [self._ref(d) for d in be.enumerate_devices()]}, b""
            if name == "open_device":
                return {"value": self._ref(be.open_device(*args))}, b""
            if name == "ctrl_transfer":
                handle, rt, req, value, index, length, timeout = args
                if rt & 0x80:
                    buf = array.array("B", bytes(length))
                    n = be.ctrl_transfer(handle, rt, req, value, index, buf, timeout)
                    return {"value": n}, bytes(buf[:n])
                out = array.array("B", payload)
                return {"value": be.ctrl_transfer(handle, rt, req, value, index, out, timeout)}, b""
            if name == "bulk_read":
                handle, ep, intf, length, timeout = args
                buf = array.array("B", bytes(length))
                n = be.bulk_read(handle, ep, intf, buf, timeout)
                return {"value": n}, bytes(buf[:n])
            if name == "bulk_write":
                handle, ep, intf, _, timeout = args
                return {"value": be.bulk_write(handle, ep, intf, array.array("B", payload), timeout)}, b""
            if name in _PLAIN or name == "close_device":
                value = getattr(be, name)(*args)
                return {"value": _encode(value) if value is not None else None}, b""
            return {"raise": {"type": "NotImplementedError", "message": f"no such call {name!r}"}}, b""
        except usb.core.USBError as exc:
            kind = "USBTimeoutError" if isinstance(exc, usb.core.USBTimeoutError) else "USBError"
            return {"raise": {"type": kind, "message": exc.strerror, "code": exc.backend_error_code,
                              "errno": exc.errno}}, b""
        except (IndexError, NotImplementedError, ValueError) as exc:
            return {"raise": {"type": type(exc).__name__, "message": str(exc)}}, b""

    def close(self) -> None:
        pass


class BackendServer(wire.Server):
    """Serves ``backend`` (any pyusb IBackend, e.g. ``FakeDepthCamBackend``) at ``tcp://host:port``.
    ``endpoint()`` points a DepthCamera at it."""

    def __init__(self, backend: usb.backend.IBackend, host: str = "127.0.0.1", port: int = 0,
                 name: str = "usb-remote"):
        refs: dict[int, Any] = {}
        ids, lock = itertools.count(1), threading.Lock()
        super().__init__(lambda: _BackendSession(backend, refs, ids, lock), host, port, name)
        self.backend = backend
        self._unplugged = False

    def endpoint(self) -> dict[str, Any]:
        return {"url": self.url}

    # The server going away is the cable pulled: a fake that models unplugging is unplugged too,
    # and plugged back in (a new device address, old handles dead) when the server comes back.
    def start(self) -> BackendServer:
        if self._unplugged and hasattr(self.backend, "replug"):
            self.backend.replug()
        self._unplugged = False
        return super().start()

    def stop(self) -> None:
        super().stop()
        if hasattr(self.backend, "unplug"):
            self.backend.unplug()
        self._unplugged = True
