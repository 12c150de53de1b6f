"""The README's three-terminal walk-through, run as subprocesses: `rigd fake trolley --config-out`,
`rigd daemon --config`, then `rigd scan start`, `status`, `hz`, `jitter`, `scan stop`; the session
file holds every trigger with its frames, each from the right fake (the trigger tag's rig field).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest

from drivers import tagging
from rigd.config import load_config

ROOT = Path(__file__).resolve().parents[1]
TRIGGERS = 10


def _lines(p: subprocess.Popen) -> queue.Queue:
    """``p``'s stderr, line by line, on a queue (a reader thread: a pipe read has no timeout)."""
    q: queue.Queue = queue.Queue()

    def pump() -> None:
        for line in p.stderr:
            q.put(line.rstrip("\n"))
        q.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return q


def _wait_line(q: queue.Queue, want: str, timeout_s: float) -> list[str]:
    """Lines from ``q`` until one equals ``want`` (or fail with what was said)."""
    lines: list[str] = []
    end = time.monotonic() + timeout_s
    while (left := end - time.monotonic()) > 0:
        try:
            line = q.get(timeout=left)
        except queue.Empty:
            break
        if line is None:
            break
        lines.append(line)
        if line == want:
            return lines
    raise AssertionError(f"no {want!r} line within {timeout_s} s; got: {lines}")


def _rigd(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "rigd", *args], capture_output=True, text=True, cwd=ROOT,
                       timeout=timeout)
    assert r.returncode == 0, f"rigd {' '.join(args)}: {r.stderr}"
    return r


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


@pytest.mark.slow
def test_three_terminal_walk_through(tmp_path):
    cfg = tmp_path / "trolley.toml"
    work = tmp_path / "w"
    # Terminal 1: the fake trolley.
    trolley = subprocess.Popen([sys.executable, "-m", "rigd", "fake", "trolley", "--config-out", str(cfg),
                                "--workdir", str(work)], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    daemon = None
    ns = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        said = _wait_line(_lines(trolley), "ready", 60)
        assert any(line.startswith(f"next: rigd daemon --config {cfg}") for line in said)
        conf = load_config(cfg)  # the written config is valid TOML and a valid trolley config
        assert len(conf.rigs) == 4 and conf.depthcam is not None and conf.depthcam.url.startswith("tcp://")
        assert all(r.colour.device.startswith("tcp://127.0.0.1:") for r in conf.rigs)
        assert tomllib.loads(cfg.read_text())["controller"]["port"].startswith("/dev/pts/")

        # Terminal 2: the real daemon, on nothing but that config.
        ns.bind(str(tmp_path / "notify"))
        ns.settimeout(60)
        env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify")}
        with open(tmp_path / "daemon.log", "w") as log:  # the daemon logs a lot: a file, not a pipe to drain
            daemon = subprocess.Popen([sys.executable, "-m", "rigd", "daemon", "--config", str(cfg)], cwd=ROOT,
                                      env=env, stdout=log, stderr=log, text=True)
        while "READY=1" not in ns.recv(4096).decode():
            pass

        # Terminal 3: the operator.
        started = _rigd("scan", "start", "--config", str(cfg), "--row", "R1", "--operator", "test", "--json")
        session_partial = Path(json.loads(started.stdout)["session"])
        end = time.monotonic() + 120
        while json.loads(_rigd("status", "--config", str(cfg), "--json").stdout)["triggers"] < TRIGGERS:
            assert time.monotonic() < end, "the scan did not reach its triggers"
        hz = json.loads(_rigd("hz", "--config", str(cfg), "--json").stdout)
        assert hz["trigger_hz"] > 0 and set(hz["devices"]) >= {"rig0.colour", "rig3.tof", "depthcam"}
        jit = _rigd("jitter", "--config", str(cfg)).stdout
        rows = [line for line in jit.splitlines() if " p50 " in line]
        assert len(rows) >= 4 + 9 and all(line.endswith(" ms") for line in rows)  # one unit throughout
        skew = next(line for line in rows if line.startswith("rig skew")).split()
        skew_json = json.loads(_rigd("jitter", "--config", str(cfg), "--json").stdout)["skew_us"]
        # µs in the data, ms on screen (the scan goes on between the two calls: same order of size)
        assert skew_json["n"] >= int(skew[3]) > 0
        assert float(skew[5]) == pytest.approx(skew_json["p50"] / 1000, rel=0.5, abs=0.05)
        stopped = json.loads(_rigd("scan", "stop", "--config", str(cfg), "--json").stdout)
        n = stopped["triggers"]
        assert n >= TRIGGERS and stopped["dropped"] == 0
    finally:
        if daemon is not None:
            _stop(daemon)
        _stop(trolley)
        ns.close()
    assert daemon.returncode == 0, (tmp_path / "daemon.log").read_text()[-2000:]
    assert trolley.returncode == 0
    assert not session_partial.exists()

    from rigd.session import open_session

    with open_session(Path(stopped["session"])) as r:
        assert r.n_triggers == n
        events = r.event_list()
        for i, name in enumerate(f"rig{k}" for k in range(4)):
            rig = r.rig(name)
            counts = rig.counts()
            # Colour and ToF on loopback within a 2 s frame deadline: on an idle machine every frame is
            # on time; on 2 cores shared with other work a frame may miss its deadline. Then it is
            # recorded as such, one status per trigger, and the session names it in an event.
            assert counts["frames"] == n and counts["corrupt"] == 0, (name, counts)
            assert counts["ok"] >= n // 2, (name, counts)
            if counts["ok"] < n:
                assert any(e["source"].startswith(f"{name}.") and e["level"] == "warning"
                           and "frame" in e["message"] for e in events), (name, counts)
            good = [k for k, code in enumerate(rig.status) if code == 0]
            tags = [tagging.decode_u8(rig.colour(k)) for k in good]
            assert {t[1] for t in tags} == {i}  # each rig's frames came from its own fake camera
            idx = [t[0] for t in tags]
            assert idx == sorted(idx) and len(set(idx)) == len(good)  # a new frame per trigger
        d = r.depthcam.counts()
        # Served across processes on 2 shared cores, the depth camera may fall behind: whatever it
        # missed is recorded as such, one status per trigger, never left out.
        assert d["frames"] == n == d["ok"] + d["late"] + d["missing"] + d["corrupt"]
        assert d["ok"] + d["late"] > 0 and d["corrupt"] == 0
