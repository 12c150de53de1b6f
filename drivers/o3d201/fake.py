"""``FakeO3D201``: a wire-level fake camera (real XML-RPC server + real TCP image server on loopback).

It keeps the camera's state machine (connected client, working mode, trigger
mode, frontend data, filters) and answers error statuses for calls made in the
wrong state. Frames come from ``source(index) -> (distance, amplitude)`` or a
recorded fixture; every served frame carries its trigger index in amplitude row
49 (``drivers.tagging``) and, without a clock, in the header timestamp
(``index * frame_period_us``).
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers import tagging
from drivers.clock import Clock
from drivers.o3d201 import protocol as p
from drivers.o3d201.fixture import load_fixture
from drivers.o3d201.rpcserver import XmlRpcServer, serve_xmlrpc

Source = Callable[[int], tuple[np.ndarray, np.ndarray]]


@dataclass
class Faults:
    """Fault knobs. The one-shot ones fire once (on the frame they name) and then clear themselves."""

    drop_after_frames: int | None = None  # after N served frames, reset the link halfway through the next
    stall_after_frames: int | None = None  # after N served frames, hold the next one back for stall_s
    stall_s: float = 5.0
    corrupt_byte_at: int | None = None  # flip (xor 0xFF) this byte of the next block sent
    slow_s: float = 0.0  # added latency per XML-RPC reply and per image answer
    refuse: set[str] = field(default_factory=set)  # method names answered with ERR_REFUSED
    truncate_header: bool = False  # next frame: send 200 header bytes, then close the link
    wrong_size: bool = False  # next frame: a 64x48 block whose data size says so
    nan_pixels: bool = False  # next frame: NaN in distance pixel (10, 20)


NAN_PIXEL = (10, 20)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux value; Python does not export it
TRUNCATE_AT = 200


class FakeO3D201:
    def __init__(self, source: Source | None = None, fixture: str | Path | None = None, host: str = "127.0.0.1",
                 xmlrpc_port: int = 0, data_port: int = 0, faults: Faults | None = None, clock: Clock | None = None,
                 rig: int = 0, firmware: str = "4041", device_type: str = "O3D201AB", frame_period_us: int = 50_000,
                 sync_wait_s: float = 10.0, history: int = 16, heartbeat_timeout_s: float | None = None):
        if source is not None and fixture is not None:
            raise ValueError("give source or fixture, not both")
        if fixture is not None:
            fx = load_fixture(fixture)
            source = fx.source
            firmware, device_type = fx.firmware or firmware, fx.device_type or device_type
        if source is None:
            from drivers.o3d201.synthetic import PlaneBoxScene

            source = PlaneBoxScene()
        self.source = source
        self.host = host
        self.xmlrpc_port, self.data_port = xmlrpc_port, data_port
        self.faults = faults or Faults()
        self.clock = clock
        self.rig = rig
        self.firmware, self.device_type = firmware, device_type
        self.frame_period_us = frame_period_us
        self.sync_wait_s = sync_wait_s
        self.history = history
        # camera state
        self._cond = threading.Condition()
        self.client: str | None = None
        self.heartbeat_enabled = False
        self.working_mode = 0
        self.trigger_mode = p.TRIGGER_MODES["free"]
        self.frontend = p.FrontendData()
        self.median_filter = 0
        self.mean_filter = 0
        self.program = 7
        self.average = 1
        self.triggers = 0  # triggered frames produced so far
        self._frames: dict[int, tuple[np.ndarray, np.ndarray, int, p.FrontendData]] = {}
        self._captured_at: dict[int, int] = {}  # trigger index -> time.time_ns() of capture
        self._free_index = 0
        self.frames_served = 0
        self.heartbeats = 0
        self.calls: deque[tuple[str, tuple]] = deque(maxlen=10_000)  # (method, params), newest last
        self.heartbeat_seen = threading.Event()
        # A client that asked for the heartbeat (ConnectCP(ip, 1)) and then stays silent longer
        # than this is dropped, as the camera does (its real timeout is not public). None = never.
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._last_heartbeat = 0.0
        self.client_dropped = threading.Event()
        self.sync_expired = 0  # synchronous requests dropped after waiting sync_wait_s for a trigger
        # servers
        self._stop = threading.Event()
        self._rpc: XmlRpcServer | None = None
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._conns: set[socket.socket] = set()
        self.image_connections = 0

    # ------------------------------------------------------------ lifecycle

    def start(self) -> FakeO3D201:
        """Bind and serve. After ``stop()``, ``start()`` again binds the same ports (camera back on the network)."""
        self._stop = threading.Event()
        self._rpc = serve_xmlrpc(self.host, self.xmlrpc_port, _Dispatcher(self))
        self.xmlrpc_port = self._rpc.server_address[1]
        lst = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:  # inherited by accepted sockets, so letters queued before accept() are stamped too
            lst.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        except OSError:
            pass
        lst.bind((self.host, self.data_port))
        lst.listen(8)
        lst.settimeout(0.05)
        self._listener = lst
        self.data_port = lst.getsockname()[1]
        self._threads = [
            threading.Thread(target=self._rpc.serve_forever, kwargs={"poll_interval": 0.05},
                             name="fake-o3d201-rpc", daemon=True),
            threading.Thread(target=self._accept_loop, name="fake-o3d201-accept", daemon=True),
            threading.Thread(target=self._watchdog, name="fake-o3d201-heartbeat", daemon=True),
        ]
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        """Take the camera off the network: close both servers and every connection. Idempotent."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._rpc is not None:
            self._rpc.shutdown()
            self._rpc.server_close()
            self._rpc = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        for c in list(self._conns):
            _hard_close(c)
        for t in self._threads:
            t.join(timeout=2)
        self._threads = []
        with self._cond:
            self.client = None
            self.working_mode = 0

    def endpoint(self) -> dict[str, object]:
        """``O3D201Camera`` keyword arguments that reach this camera (``drivers.contract.FakeEndpoint``)."""
        return {"host": self.host, "xmlrpc_port": self.xmlrpc_port, "data_port": self.data_port}

    def __enter__(self) -> FakeO3D201:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Block until KeyboardInterrupt or SIGTERM (the CLI's foreground mode)."""
        import signal

        if self._rpc is None:
            self.start()
        stop = self._stop
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, lambda *_: stop.set())
        try:
            while not stop.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def wait_heartbeats(self, n: int, timeout_s: float) -> bool:
        """Wait until at least ``n`` heartbeats arrived; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self.heartbeats >= n, timeout_s)

    def _now_s(self) -> float:
        """The camera's own time for its timeouts: the injected clock when there is one."""
        return self.clock.monotonic_ns() / 1e9 if self.clock is not None else time.monotonic()

    def _watchdog(self) -> None:
        stop = self._stop
        while not stop.wait(0.05):
            limit = self.heartbeat_timeout_s
            with self._cond:
                if limit is None or self.client is None or not self.heartbeat_enabled:
                    continue
                if self._now_s() - self._last_heartbeat <= limit:
                    continue
                self.client, self.working_mode = None, 0
                conns = list(self._conns)
            for c in conns:
                _hard_close(c, reset=True)
            self.client_dropped.set()

    # ------------------------------------------------------------ hardware line (tests/demo)

    def hardware_trigger(self) -> int:
        """A pulse on the trigger input; honoured in the edge trigger modes only. Returns the index or -1."""
        with self._cond:
            if self.working_mode != 1 or self.trigger_mode not in (1, 2):
                return -1
            return self._capture_locked()

    # ------------------------------------------------------------ state machine (called by _Dispatcher)

    def _device_time_us(self, index: int) -> int:
        if self.clock is not None:
            return self.clock.monotonic_ns() // 1000
        return index * self.frame_period_us

    def _render(self, index: int) -> tuple[np.ndarray, np.ndarray, int, p.FrontendData]:
        dist, amp = self.source(index)
        dist = np.array(dist, dtype=np.float32, copy=True).reshape(p.ROWS, p.COLS)
        amp = np.array(amp, dtype=np.float32, copy=True).reshape(p.ROWS, p.COLS)
        tagging.encode_tof(amp, index, self.rig)
        return dist, amp, self._device_time_us(index), self.frontend

    def _capture_locked(self) -> int:
        index = self.triggers
        self._frames[index] = self._render(index)
        self._captured_at[index] = time.time_ns()
        self._frames.pop(index - self.history, None)
        self._captured_at.pop(index - self.history, None)
        self.triggers += 1
        self._cond.notify_all()
        return index

    def header_for(self, image_type: int, t_us: int, fe: p.FrontendData) -> p.Header:
        return p.Header(
            data_size=float(p.BLOCK_BYTES), header_size=float(p.HEADER_BYTES), image_type=float(image_type),
            version=2.0, sampling_mode=float(fe.sampling_mode), illumination_mode=3.0,
            frequency_mode=float(fe.modulation_frequency),
            unambiguous_range=p.unambiguous_range_m(fe.modulation_frequency), evaluation_time=20.0,
            integration_time_1=float(fe.integration_time_us), integration_time_2=float(fe.integration_time2_us),
            timestamp_s=float(t_us // 1_000_000), timestamp_us=float(t_us % 1_000_000),
            median_filter=float(self.median_filter), mean_filter=float(self.mean_filter), error_code=0.0,
            trigger_mode=float(self.trigger_mode))

    # ------------------------------------------------------------ image server

    def _accept_loop(self) -> None:
        lst = self._listener
        stop = self._stop
        while not stop.is_set() and lst is not None:
            try:
                conn, _ = lst.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conns.add(conn)
            self.image_connections += 1
            t = threading.Thread(target=self._serve_conn, args=(conn, stop), name="fake-o3d201-img", daemon=True)
            t.start()
            self._threads = [x for x in self._threads if x.is_alive()] + [t]

    def _serve_conn(self, conn: socket.socket, stop: threading.Event) -> None:
        # A synchronous request is answered with the first trigger captured after the request
        # reached this host. The kernel's receive timestamp makes that independent of how late
        # this thread gets to read the letters (the driver posts them before it triggers).
        try:
            conn.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            stamped = True
        except OSError:
            stamped = False
        cursor = 0  # lowest trigger index this connection may still be given
        offset = 0
        try:
            conn.settimeout(0.05)
            while not stop.is_set():
                try:
                    if stamped:
                        data, anc, _, _ = conn.recvmsg(4096, socket.CMSG_SPACE(16))
                    else:
                        data, anc = conn.recv(4096), []
                except socket.timeout:
                    continue
                t_arrival = time.time_ns()
                for level, kind, payload in anc:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= 16:
                        sec, nsec = struct.unpack("qq", payload[:16])
                        t_arrival = sec * 1_000_000_000 + nsec
                if not data:
                    return
                try:
                    requests, quit_seen = p.split_requests(data, offset)
                except p.ProtocolError:
                    return  # a real camera would drop a client speaking nonsense
                offset += len(data)
                for req in requests:
                    with self._cond:
                        if self.working_mode != 1:
                            return
                    frame, cursor = self._frame_for(req, cursor, t_arrival, conn, stop)
                    if frame is None:
                        if stop.is_set() or _peer_closed(conn):
                            return
                        continue  # bounded wait ran out: the request is dropped, as a camera would
                    if not self._send_frame(conn, req, frame, stop):
                        return
                if quit_seen:
                    return
        except OSError:
            return
        finally:
            self._conns.discard(conn)
            _hard_close(conn, reset=False)

    def _next_sync_locked(self, cursor: int, t_request: int) -> int | None:
        for idx in sorted(self._frames):
            if idx >= cursor and self._captured_at[idx] >= t_request:
                return idx
        return None

    def _frame_for(self, req: p.Request, cursor: int, t_request: int, conn: socket.socket, stop: threading.Event):
        with self._cond:
            if self.trigger_mode == p.TRIGGER_MODES["free"]:
                idx = self._free_index
                self._free_index += 1
                return self._render(idx) + (idx,), cursor
            if not req.sync:
                if self._frames:
                    last = max(self._frames)
                    return self._frames[last] + (last,), cursor
                return self._render(0) + (0,), cursor
            deadline = self._now_s() + self.sync_wait_s
            while (idx := self._next_sync_locked(cursor, t_request)) is None:
                if stop.is_set() or _peer_closed(conn):
                    return None, cursor
                if self._now_s() >= deadline:
                    self.sync_expired += 1
                    self._cond.notify_all()
                    return None, cursor
                self._cond.wait(0.05)
            return self._frames[idx] + (idx,), idx + 1

    def _send_frame(self, conn: socket.socket, req: p.Request, frame, stop: threading.Event) -> bool:
        dist, amp, t_us, fe, _idx = frame
        f = self.faults
        n = self.frames_served
        if f.slow_s:
            stop.wait(f.slow_s)
        if f.stall_after_frames is not None and n >= f.stall_after_frames:
            f.stall_after_frames = None
            if stop.wait(f.stall_s):
                return False
        images = {p.DISTANCE: dist, p.AMPLITUDE: amp}
        blocks = []
        for t in req.types:
            data = images.get(t)
            if data is None:  # cartesian / normals: this fake serves distance-derived placeholders
                data = dist
            blocks.append(p.encode_image(self.header_for(t, t_us, fe), data))
        payload = bytearray(b"".join(blocks))
        if f.nan_pixels:
            f.nan_pixels = False
            r, c = NAN_PIXEL
            at = p.HEADER_BYTES + 4 * (r * p.COLS + c)
            payload[at:at + 4] = struct.pack(">f", float("nan"))
        if f.wrong_size:
            f.wrong_size = False
            h = self.header_for(req.types[0], t_us, fe)
            h.data_size = float(p.HEADER_BYTES + 48 * p.COLS * 4)
            payload = bytearray(h.to_bytes() + np.asarray(dist[:48], ">f4").tobytes())
        if f.corrupt_byte_at is not None and f.corrupt_byte_at < len(payload):
            payload[f.corrupt_byte_at] ^= 0xFF
            f.corrupt_byte_at = None
        if f.truncate_header:
            f.truncate_header = False
            conn.sendall(bytes(payload[:TRUNCATE_AT]))
            _hard_close(conn, reset=False)
            return False
        if f.drop_after_frames is not None and n >= f.drop_after_frames:
            f.drop_after_frames = None
            conn.sendall(bytes(payload[: p.BLOCK_BYTES // 2]))
            _hard_close(conn, reset=True)
            return False
        conn.settimeout(5.0)
        conn.sendall(bytes(payload))
        conn.settimeout(0.05)
        self.frames_served += 1
        return True


def _peer_closed(conn: socket.socket) -> bool:
    try:
        r, _, _ = select.select([conn], [], [], 0)
        if not r:
            return False
        return conn.recv(1, socket.MSG_PEEK) == b""
    except OSError:
        return True


def _hard_close(conn: socket.socket, reset: bool = False) -> None:
    """Close a client link; ``reset`` sends RST instead of FIN (what a crashed camera looks like)."""
    try:
        if reset:
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        else:
            conn.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass  # already closed / not connected
    try:
        conn.close()
    except OSError:
        pass


class _Dispatcher:
    """XML-RPC methods, answered from the fake's state with the camera's ``[status, …]`` arrays."""

    def __init__(self, fake: FakeO3D201):
        self.f = fake

    def _dispatch(self, method: str, params: tuple):
        f = self.f
        f.calls.append((method, params))
        if f.faults.slow_s:
            f._stop.wait(f.faults.slow_s)
        if method in f.faults.refuse:
            return [p.ERR_REFUSED]
        handler = getattr(self, method, None)
        if handler is None or not method.startswith("MDAXML"):
            raise Exception(f'method "{method}" is not supported')
        with f._cond:
            if method != "MDAXMLConnectCP" and f.client is None:
                return [p.ERR_NOT_CONNECTED]
            try:
                return handler(*params)
            except TypeError:
                return [p.ERR_INVALID_ARGUMENT]

    # connection
    def MDAXMLConnectCP(self, ip, heartbeat):  # noqa: N802 - the camera's method names
        f = self.f
        if f.client is not None and f.client != ip:
            return [p.ERR_WRONG_STATE]
        f.client, f.heartbeat_enabled = str(ip), bool(heartbeat)
        f._last_heartbeat = f._now_s()
        return [0, f.firmware, f.device_type]

    def MDAXMLDisconnectCP(self, ip):  # noqa: N802
        f = self.f
        f.client, f.working_mode = None, 0
        return [0]

    def MDAXMLHeartbeat(self, *args):  # noqa: N802
        self.f.heartbeats += 1
        self.f._last_heartbeat = self.f._now_s()
        self.f.heartbeat_seen.set()
        self.f._cond.notify_all()
        return [0]

    def MDAXMLSetWorkingMode(self, mode):  # noqa: N802
        if mode not in (0, 1):
            return [p.ERR_INVALID_ARGUMENT]
        self.f.working_mode = int(mode)
        return [0, self.f.data_port]

    def MDAXMLGetWorkingMode(self):  # noqa: N802
        return [0, self.f.working_mode]

    def MDAXMLGetTCPPortCP(self):  # noqa: N802
        return [0, self.f.data_port]

    # imager
    def MDAXMLGetFrontendData(self):  # noqa: N802
        return self.f.frontend.to_reply()

    def MDAXMLSetFrontendData(self, *params):  # noqa: N802
        try:
            fe = p.FrontendData.from_params(params)
        except p.ProtocolError:
            return [p.ERR_INVALID_ARGUMENT]
        if fe.validate() is not None or fe.reset_time_us != 20:
            return [p.ERR_INVALID_ARGUMENT]
        self.f.frontend = fe
        return [0]

    def MDAXMLGetTrigger(self):  # noqa: N802
        return [0, self.f.trigger_mode]

    def MDAXMLSetTrigger(self, zero1, zero2, mode):  # noqa: N802
        if mode not in p.TRIGGER_MODE_NAMES:
            return [p.ERR_INVALID_ARGUMENT]
        self.f.trigger_mode = int(mode)
        return [0]

    def MDAXMLTriggerImage(self):  # noqa: N802
        f = self.f
        if f.working_mode != 1 or f.trigger_mode != p.TRIGGER_MODES["software"]:
            return [p.ERR_WRONG_STATE]
        f._capture_locked()
        return [0]

    def MDAXMLGetMedianFilterStatus(self):  # noqa: N802
        return [0, self.f.median_filter]

    def MDAXMLSetMedianFilterStatus(self, on):  # noqa: N802
        if on not in (0, 1):
            return [p.ERR_INVALID_ARGUMENT]
        self.f.median_filter = int(on)
        return [0]

    def MDAXMLGetMeanFilterStatus(self):  # noqa: N802
        return [0, self.f.mean_filter]

    def MDAXMLSetMeanFilterStatus(self, on):  # noqa: N802
        if on not in (0, 1):
            return [p.ERR_INVALID_ARGUMENT]
        self.f.mean_filter = int(on)
        return [0]

    def MDAXMLGetAverageDetermination(self):  # noqa: N802
        return [0, self.f.average]

    def MDAXMLSetAverageDetermination(self, zero1, zero2, n):  # noqa: N802
        if not 1 <= n <= 16:
            return [p.ERR_INVALID_ARGUMENT]
        self.f.average = int(n)
        return [0]

    def MDAXMLGetProgram(self):  # noqa: N802
        return [0, self.f.program]

    def MDAXMLSetProgram(self, zero1, zero2, program):  # noqa: N802
        self.f.program = int(program)
        return [0]
