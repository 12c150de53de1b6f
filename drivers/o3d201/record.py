"""Record mode: a tap between a driver and a camera (real or fake) that writes a fixture.

The fixture format and its reader are in ``drivers.o3d201.fixture``.

Regenerate the checked-in fixtures: ``python -m drivers.o3d201.record --synthetic fixtures/o3d201/<name>``
(see ``fixtures/o3d201/README.md``); record a real camera: ``--host 192.168.0.69``.
"""

from __future__ import annotations

import argparse
import json
import select
import socket
import sys
import threading
import time
import xmlrpc.client
from pathlib import Path


from drivers.o3d201.fixture import FORMAT, Fixture, load_fixture  # noqa: F401 - re-exported (the reader lives there)
from drivers.o3d201.rpcserver import serve_xmlrpc
from drivers.o3d201.transport import TimeoutTransport

# ------------------------------------------------------------------ recording


class RecordingProxy:
    """Listens on loopback like a camera, forwards to the target camera, writes everything to ``out_dir``."""

    def __init__(self, target_host: str, target_xmlrpc_port: int, target_data_port: int, out_dir: str | Path,
                 host: str = "127.0.0.1", timeout_s: float = 5.0):
        self.target = (target_host, target_xmlrpc_port, target_data_port)
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.host, self.timeout_s = host, timeout_s
        self._lock = threading.Lock()
        self._seq = 0
        self._t0 = time.monotonic()
        self._log = open(self.out / "session.jsonl", "w")  # noqa: SIM115 - closed in stop()
        self._images = open(self.out / "images.bin", "wb")  # noqa: SIM115
        self._requests = open(self.out / "requests.bin", "wb")  # noqa: SIM115
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._clients: list[socket.socket] = []
        self._forwarded = threading.Condition()
        self.xmlrpc_port = self.data_port = 0

    def start(self) -> RecordingProxy:
        self._rpc = serve_xmlrpc(self.host, 0, self)
        self.xmlrpc_port = self._rpc.server_address[1]
        self._listener = socket.create_server((self.host, 0))
        self._listener.settimeout(0.05)
        self.data_port = self._listener.getsockname()[1]
        for target in (lambda: self._rpc.serve_forever(poll_interval=0.05), self._accept_loop):
            t = threading.Thread(target=target, daemon=True, name="o3d201-record")
            t.start()
            self._threads.append(t)
        return self

    def _drain_requests(self, limit_s: float = 0.5) -> None:
        # Keep the order the client used: request letters it sent before this call must reach
        # the camera before the call does (a synchronous request waits for the *next* trigger).
        def pending() -> bool:
            for c in self._clients:
                try:
                    if select.select([c], [], [], 0)[0] and c.recv(1, socket.MSG_PEEK):
                        return True
                except (OSError, ValueError):  # closed meanwhile
                    continue
            return False

        with self._forwarded:
            self._forwarded.wait_for(lambda: not pending(), timeout=limit_s)

    def _dispatch(self, method: str, params: tuple):
        self._drain_requests()
        host, port, data_port = self.target
        proxy = xmlrpc.client.ServerProxy(f"http://{host}:{port}/RPC2", allow_none=True,
                                          transport=TimeoutTransport(self.timeout_s))
        entry: dict = {"seq": self._seq, "t_s": round(time.monotonic() - self._t0, 6), "method": method,
                       "params": list(params)}
        self._seq += 1
        try:
            reply = getattr(proxy, method)(*params)
        except Exception as exc:  # noqa: BLE001 - logged, then passed on to the client as a fault
            entry["error"] = f"{exc.__class__.__name__}: {exc}"
            self._write_log(entry)
            raise
        entry["reply"] = reply
        self._write_log(entry)
        # The client must reach the camera's image server through this tap.
        if method in ("MDAXMLSetWorkingMode", "MDAXMLGetTCPPortCP") and isinstance(reply, list) \
                and len(reply) > 1 and reply[1] == data_port:
            reply = [reply[0], self.data_port, *reply[2:]]
        return reply

    def _write_log(self, entry: dict) -> None:
        with self._lock:
            self._log.write(json.dumps(entry) + "\n")
            self._log.flush()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.target[::2], timeout=self.timeout_s)
            except OSError:
                client.close()
                continue
            self._clients = [c for c in self._clients if c.fileno() >= 0] + [client]
            for src, dst, sink in ((upstream, client, self._images), (client, upstream, self._requests)):
                t = threading.Thread(target=self._pump, args=(src, dst, sink), daemon=True, name="o3d201-pump")
                t.start()
                self._threads.append(t)

    def _pump(self, src: socket.socket, dst: socket.socket, sink) -> None:
        src.settimeout(0.05)
        try:
            while not self._stop.is_set():
                try:
                    data = src.recv(65536)
                except socket.timeout:
                    continue
                if not data:
                    break
                with self._lock:
                    sink.write(data)
                dst.sendall(data)
                with self._forwarded:
                    self._forwarded.notify_all()
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def stop(self) -> None:
        self._rpc.shutdown()
        self._rpc.server_close()
        self._listener.close()
        for t in self._threads:  # let the pumps pass on the last bytes (q, the camera's close) first
            if t.name == "o3d201-pump":
                t.join(timeout=1)
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        with self._lock:
            for f in (self._log, self._images, self._requests):
                f.close()


def record_session(host: str, xmlrpc_port: int, data_port: int, out_dir: Path, frames: int,
                   settings: dict, meta: dict, timeout_s: float = 5.0) -> Path:
    """Drive a camera through a RecordingProxy: connect, configure, ``frames`` x (trigger, grab), close."""
    from drivers.o3d201.device import O3D201Camera

    tap = RecordingProxy(host, xmlrpc_port, data_port, out_dir, timeout_s=timeout_s).start()
    try:
        cam = O3D201Camera("127.0.0.1", tap.xmlrpc_port, tap.data_port, timeout_s=timeout_s, heartbeat_s=0)
        with cam:
            cam.configure(**settings)
            cam.arm()
            for _ in range(frames):
                cam.trigger()
                cam.grab()
            identity = cam.identity()
    finally:
        tap.stop()
    meta = {"format": FORMAT, "frames": frames, "firmware": identity.firmware, "device_type": identity.model,
            "settings": settings, "recorded_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **meta}
    (out_dir / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return out_dir


def record_fake(source, out_dir: str | Path, frames: int = 6, settings: dict | None = None,
                truth: dict | None = None, origin: str = "") -> Path:
    """Record the fake fed by ``source(index) -> (distance, amplitude)`` into a fixture directory."""
    from drivers.o3d201.fake import FakeO3D201

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    settings = settings or dict(DEFAULT_SETTINGS)
    with FakeO3D201(source=source) as fake:
        record_session("127.0.0.1", fake.xmlrpc_port, fake.data_port, out, frames, settings,
                       {"recorded_from": origin or "FakeO3D201"})
    if truth is not None:
        (out / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    return out


DEFAULT_SETTINGS = {"modulation_frequency": 0, "trigger_mode": "software", "integration_time_us": 500,
                    "integration_time2_us": 2000}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.o3d201.record", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="fixture directory to write")
    what = ap.add_mutually_exclusive_group(required=True)
    what.add_argument("--synthetic", action="store_true", help="record the fake fed with the plane+box scene")
    what.add_argument("--host", help="record a real camera at this address")
    ap.add_argument("--xmlrpc-port", type=int, default=8080)
    ap.add_argument("--data-port", type=int, default=50002)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--modulation-frequency", type=int, default=0, choices=range(4))
    ap.add_argument("--plane-z", type=float, default=1.20, help="synthetic: plane Z in m")
    ap.add_argument("--box-z", type=float, default=0.85, help="synthetic: box top Z in m")
    ap.add_argument("--step-z", type=float, default=0.0, help="synthetic: plane Z change per trigger, m")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error("--frames must be at least 1")
    settings = {**DEFAULT_SETTINGS, "modulation_frequency": args.modulation_frequency}
    args.out.mkdir(parents=True, exist_ok=True)
    if args.host:
        record_session(args.host, args.xmlrpc_port, args.data_port, args.out, args.frames, settings,
                       {"recorded_from": f"camera {args.host}"})
    else:
        from drivers.o3d201.synthetic import PlaneBoxScene

        scene = PlaneBoxScene(plane_z_m=args.plane_z, box_z_m=args.box_z, step_z_m=args.step_z)
        record_fake(scene, args.out, args.frames, settings, scene.truth(),
                    "FakeO3D201 + drivers.o3d201.synthetic.PlaneBoxScene")
    fx = load_fixture(args.out)
    size = sum(f.stat().st_size for f in args.out.iterdir())
    print(f"{args.out}: {len(fx.frames)} frames, {len(fx.calls)} XML-RPC exchanges, {size} bytes", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
