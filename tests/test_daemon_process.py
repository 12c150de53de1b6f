"""The daemon as a process: sd_notify over a real datagram socket, signals, SIGKILL, CLI exit codes."""

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from daemon_trolley import wait_until
from drivers import tagging
from rigd.daemon.client import Client, ClientError
from rigd.session import open_session

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


def _toml(tmp: Path, **over) -> Path:
    sock = over.get("socket", tmp / "rigd.sock")
    rigs = "\n".join(textwrap.dedent(f"""
        [[rigs]]
        height_cm = {35 + 75 * i}
        tof = {{ host = "127.0.0.1", modulation_frequency = {[0, 1, 2, 0][i]}, exposure_slot = {[0, 0, 0, 1][i]} }}
        flash = {{ channel = {i} }}
        """) for i in range(4))
    p = tmp / "rigd.toml"
    p.write_text(textwrap.dedent(f"""
        [trigger]
        mode = "time"
        interval_s = 0.1
        [storage]
        directory = "{tmp / 'sessions'}"
        min_free_mb = 1
        [control]
        socket = "{sock}"
        group = "rigd-no-such-group"
        """) + rigs)
    return p


def _env(**kw):
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(TESTS), str(ROOT), e.get("PYTHONPATH", "")])
    e.update(kw)
    return e


def test_sd_notify_ready_status_watchdog_then_sigterm_stopping(tmp_path):
    ns = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ns.bind(str(tmp_path / "notify"))
    ns.settimeout(20)
    cfg = _toml(tmp_path)
    p = subprocess.Popen([sys.executable, "-m", "rigd", "daemon", "--config", str(cfg)], cwd=ROOT,
                         env=_env(NOTIFY_SOCKET=str(tmp_path / "notify"), WATCHDOG_USEC="200000"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = []

        def recv_until(pred):
            while True:
                msg = ns.recv(4096).decode()
                got.append(msg)
                if pred(msg):
                    return msg

        ready = recv_until(lambda m: "READY=1" in m)
        assert "STATUS=idle" in ready
        recv_until(lambda m: m == "WATCHDOG=1")  # pinged at half of WATCHDOG_USEC
        recv_until(lambda m: m.startswith("STATUS="))
        # The control socket is up with the configured mode; the missing group is reported, not fatal.
        st = Client(tmp_path / "rigd.sock", timeout_s=10).call("status")
        assert st["state"] == "idle" and st["pid"] == p.pid
        assert any("rigd-no-such-group" in e["message"] for e in st["events"])
        assert (os.stat(tmp_path / "rigd.sock").st_mode & 0o777) == 0o660
        p.send_signal(signal.SIGTERM)
        recv_until(lambda m: "STOPPING=1" in m)
        out, err = p.communicate(timeout=20)
        assert p.returncode == 0, err
        assert not (tmp_path / "rigd.sock").exists()  # removed on the way out
    finally:
        _reap(p)
        ns.close()


def test_invalid_config_clear_message_exit_2(tmp_path, cli):
    bad = tmp_path / "bad.toml"
    bad.write_text('[trigger]\nmode = "time"\ninterval_s = -1\n[[rigs]]\nheight_cm = 35\ntof = { host = "abc" }\n')
    r = cli("daemon", "--config", str(bad))
    assert r.returncode == 2
    assert "rigs[0].tof.host: 'abc' is not an IP address" in r.stderr
    assert "trigger.interval_s" in r.stderr and "Traceback" not in r.stderr
    r = cli("status", "--config", str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_client_errors_one_line_exit_1(tmp_path, cli):
    r = cli("status", "--socket", str(tmp_path / "none.sock"))
    assert r.returncode == 1
    assert r.stderr.strip() == f"rigd: error: is rigd daemon running? socket {tmp_path / 'none.sock'} not found"
    r = cli("scan", "start", "--socket", str(tmp_path / "none.sock"))  # --row missing: bad args
    assert r.returncode == 2


DAEMON_SCRIPT = """
import sys, signal
from pathlib import Path
import daemon_trolley as T
tmp = Path(sys.argv[1])
tr = T.build(tmp, interval_s=float(sys.argv[2]), frame_deadline_s=1.5)
d = tr.daemon()
signal.signal(signal.SIGTERM, lambda *a: d.request_stop())
sys.exit(d.run())
"""


def _reap(p: subprocess.Popen) -> None:
    """A daemon subprocess a test is done with: killed if still running, its pipes drained."""
    if p.poll() is None:
        p.kill()
        p.communicate(timeout=10)


def _spawn_trolley_daemon(tmp: Path, interval_s: float = 0.1):
    script = tmp / "daemon_proc.py"
    script.write_text(DAEMON_SCRIPT)
    p = subprocess.Popen([sys.executable, str(script), str(tmp), str(interval_s)], cwd=ROOT, env=_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    c = Client(tmp / "rigd.sock", timeout_s=30)

    def up():
        if p.poll() is not None:
            raise AssertionError(f"daemon died: {p.communicate()[1][-2000:]}")
        try:
            return c.call("ping")
        except ClientError:
            return None

    wait_until(up, 30, "daemon socket")
    return p, c


def test_cli_against_running_daemon_and_second_start_refused(tmp_path, cli):
    p, c = _spawn_trolley_daemon(tmp_path)
    sock = str(tmp_path / "rigd.sock")
    try:
        r = cli("scan", "start", "--row", "R12", "--operator", "ana", "--socket", sock)
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith("scanning row R12 (time mode) -> ")
        r2 = cli("scan", "start", "--row", "R13", "--socket", sock)
        assert r2.returncode == 1
        assert r2.stderr.strip() == ("rigd: error: a scan is already running (row R12); "
                                     "run `rigd scan stop` first")
        wait_until(lambda: c.call("status")["triggers"] >= 3, 30, "3 triggers")
        r = cli("status", "--json", "--socket", sock)
        st = json.loads(r.stdout)
        assert r.returncode == 0 and st["state"] == "scanning" and st["row"] == "R12"
        r = cli("status", "--socket", sock)
        assert "state: scanning" in r.stdout and "rig3.tof" in r.stdout
        r = cli("status", "--watch", "--json", "--count", "2", "--interval", "0.1", "--socket", sock)
        lines = [json.loads(x) for x in r.stdout.splitlines()]
        assert r.returncode == 0 and len(lines) == 2 and lines[1]["triggers"] >= lines[0]["triggers"]
        r = cli("hz", "--json", "--socket", sock)
        hz = json.loads(r.stdout)
        assert set(hz["devices"]) == {f"rig{i}.{k}" for i in range(4) for k in ("colour", "tof")}
        r = cli("jitter", "--socket", sock)
        assert r.returncode == 0 and "trigger lateness" in r.stdout
        r = cli("scan", "stop", "--socket", sock)
        assert r.returncode == 0 and " triggers, 0 dropped" in r.stdout
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=30) == 0
    finally:
        _reap(p)


def test_sigkill_leaves_readable_session(tmp_path):
    p, c = _spawn_trolley_daemon(tmp_path)
    try:
        path = c.call("scan.start", row="R20")["session"]
        wait_until(lambda: c.call("status")["writer"]["committed"] >= 5, 30, "5 committed triggers")
        committed = c.call("status")["writer"]["committed"]
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=10)
    finally:
        _reap(p)
    assert path.endswith(".partial") and Path(path).exists()
    with open_session(path) as s:
        n = s.n_triggers
        assert n >= committed  # every trigger the writer had flushed is there
        assert list(s.triggers["index"]) == list(range(n))
        assert np.all(s.triggers["t_monotonic_ns"] > 0)
        for r in range(4):
            rig = s.rig(f"rig{r}")
            for i in range(n):
                assert tagging.decode_u8(rig.colour(i)) == (i, r)
                assert tagging.decode_tof(rig.tof_amplitude(i)) == (i, r)


def test_sigterm_mid_scan_finishes_the_trigger_and_closes_the_session(tmp_path, cli):
    # 0.3 s between triggers: eight fake devices and the daemon on a busy 2-core machine keep up
    # (at 0.1 s they fell behind by more than the 3 s hard deadline at load 5, frames went missing).
    p, c = _spawn_trolley_daemon(tmp_path, interval_s=0.3)
    try:
        partial = c.call("scan.start", row="R21")["session"]
        wait_until(lambda: c.call("status")["writer"]["committed"] >= 4, 30, "4 committed triggers")
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=30) == 0
    finally:
        _reap(p)
    final = Path(partial.removesuffix(".partial"))
    assert final.exists() and not Path(partial).exists()  # renamed on a clean close
    r = cli("session", "check", str(final))
    assert r.returncode == 0, r.stdout + r.stderr
    with open_session(final) as s:
        n = s.n_triggers
        assert n >= 4 and s.info.stopped_utc  # closed with its stop time
        for r_ in range(4):
            st = s.rig(f"rig{r_}").status_names
            # The trigger in flight was finished, not cut off: every frame is there. "late" (after the
            # soft deadline, kept) is how a busy machine shows, not a lost frame.
            assert len(st) == n and set(st) <= {"ok", "late"}, (r_, " ".join(st))


class _StubDevice:
    """In-memory device for the watchdog test (the point is the daemon's loop, not device I/O)."""

    def __init__(self, kind):
        self.kind = kind
        self.wedged = __import__("threading").Event()
        self.release = __import__("threading").Event()
        self.n = 0

    def open(self):
        return self

    def close(self):
        pass

    def configure(self, **kw):
        pass

    def arm(self):
        pass

    def set_flash(self, ch, us):
        pass

    def identity(self):
        from drivers.frames import Identity

        return Identity(kind=self.kind, model="stub")

    def trigger(self):
        pass

    def fire(self):
        from drivers.frames import TriggerEvent

        if self.wedged.is_set():
            self.release.wait(30)  # a driver bug: a call that does not come back
        self.n += 1
        return TriggerEvent(seq=self.n, t_us=self.n * 1000, ticks=self.n, t_host_ns=time.monotonic_ns(),
                            flashes=(True,))

    def grab(self, timeout_s=None):
        from drivers.frames import ColourFrame, ToFFrame

        t = time.monotonic_ns()
        if self.kind == "colour":
            return ColourFrame(image=np.zeros((480, 1280, 3), np.uint8), t_host_ns=t)
        return ToFFrame(distance=np.zeros((50, 64), np.float32), amplitude=np.zeros((50, 64), np.float32),
                        header=np.zeros(94, np.float32), t_host_ns=t)


def test_watchdog_withheld_while_trigger_loop_is_wedged(tmp_path):
    import threading

    from rigd.config import parse_config
    from rigd.daemon.notify import Notifier
    from rigd.daemon.service import Daemon

    ns = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ns.bind(str(tmp_path / "notify"))
    ns.settimeout(10)
    cfg = parse_config({"rigs": [{"height_cm": 35, "tof": {"host": "127.0.0.1"}}],
                        "trigger": {"mode": "time", "interval_s": 0.02},
                        "storage": {"directory": str(tmp_path / "s"), "min_free_mb": 1}})
    ctl = _StubDevice("trigger")
    devs = {"controller": ctl, "rig0.colour": _StubDevice("colour"), "rig0.tof": _StubDevice("o3d201")}
    d = Daemon(cfg, devices=devs, socket_path=False, qr=False,
               notifier=Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "100000"}))
    d.wedge_limit_s = 0.3
    stop = threading.Event()
    th = threading.Thread(target=d.run, args=(stop,), daemon=True)
    th.start()
    try:
        def next_msgs(n):
            return [ns.recv(4096).decode() for _ in range(n)]

        assert any("READY=1" in m for m in next_msgs(1))
        d.scan_start(row="W1")
        assert "WATCHDOG=1" in next_msgs(6)  # healthy while triggering
        ctl.wedged.set()
        # Once the loop has been silent for wedge_limit_s, the pings stop (STATUS keeps coming).
        window: list[str] = []
        for _ in range(200):
            m = ns.recv(4096).decode()
            window = [] if m == "WATCHDOG=1" else window + [m]
            if len(window) >= 6:
                break
        assert len(window) >= 6 and all(m.startswith("STATUS=") for m in window)
        ctl.release.set()
        ctl.wedged.clear()
        assert "WATCHDOG=1" in next_msgs(10)  # and resume when it recovers
    finally:
        ctl.release.set()
        stop.set()
        th.join(30)
        ns.close()
    assert not th.is_alive()
