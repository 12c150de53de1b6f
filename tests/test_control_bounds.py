"""Control socket under load and abuse (issue 14, items 6-8): bursts, idle floods, hostile requests."""

import json
import socket
import threading
import time

import pytest

from rigd.daemon import protocol as P
from rigd.daemon.client import Client, ClientError
from rigd.daemon.control import ControlServer


def _handler(req):
    return {"state": "idle", "cmd": req.cmd, "args": req.args}


@pytest.fixture
def make_server(tmp_path):
    made = []

    def make(**kw):
        srv = ControlServer(tmp_path / f"s{len(made)}.sock", _handler, group=None, status=lambda: {"state": "idle"},
                            **kw)
        srv.start()
        made.append(srv)
        return srv

    yield make
    for s in made:
        s.stop()


def _raw_line(path, data: bytes, timeout=5.0) -> dict:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(str(path))
    s.sendall(data)
    buf = b""
    while b"\n" not in buf:
        chunk = s.recv(65536)
        if not chunk:
            break
        buf += chunk
    s.close()
    return json.loads(buf.split(b"\n", 1)[0])


def test_200_concurrent_clients_all_answered(make_server):
    srv = make_server()
    n = 200
    go = threading.Barrier(n)
    results: list = [None] * n

    def one(i):
        go.wait()
        try:
            results[i] = Client(srv.path, timeout_s=30).call("status")["state"]
        except ClientError as exc:
            results[i] = f"error: {exc}"

    threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert results == ["idle"] * n


def test_idle_flood_bounded_threads_status_answers_idle_dropped(make_server):
    srv = make_server(max_connections=64, idle_timeout_s=1.5)
    base = threading.active_count()
    idle = []
    for _ in range(600):  # far more than max_connections: a hostile or buggy client
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(srv.path))
        idle.append(s)
    try:
        # status keeps answering throughout, and quickly: new connections displace the idle ones
        for _ in range(5):
            t0 = time.monotonic()
            assert Client(srv.path, timeout_s=10).call("status")["state"] == "idle"
            assert time.monotonic() - t0 < 5.0
        # no thread per connection: only the command pool may have grown
        assert threading.active_count() - base <= srv.workers + 1
        assert srv.open_connections <= 64
        # an idle connection is told why and closed after the idle timeout
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(10)
        s.connect(str(srv.path))
        t0 = time.monotonic()
        buf = b""
        while chunk := s.recv(4096):
            buf += chunk
        waited = time.monotonic() - t0
        s.close()
        reply = json.loads(buf.splitlines()[-1])
        assert reply["error"]["code"] in (P.IDLE, P.BUSY)
        assert waited < 10
        assert srv.dropped_idle + srv.evicted >= 600 - 64
    finally:
        for s in idle:
            s.close()


def test_huge_id_gets_bad_request_and_connection_survives(make_server):
    srv = make_server()
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(str(srv.path))
    s.sendall(b'{"id": ' + b"7" * 5000 + b', "cmd": "status"}\n{"id": 2, "cmd": "status"}\n')
    buf = b""
    while buf.count(b"\n") < 2:
        buf += s.recv(65536)
    s.close()
    first, second = (json.loads(x) for x in buf.splitlines()[:2])
    assert first["ok"] is False and first["error"]["code"] == P.BAD_REQUEST
    assert first["error"]["message"].startswith("id:") and "5000 digits" in first["error"]["message"]
    assert second == {"id": 2, "ok": True, "result": {"state": "idle", "cmd": "status", "args": {}}}


def test_unknown_argument_and_bad_values_named_by_server_and_client(make_server):
    srv = make_server()
    r = _raw_line(srv.path, b'{"id": 1, "cmd": "scan.start", "args": {"row": "R1", "rows": 3}}\n')
    assert r["error"]["code"] == P.BAD_ARGS and "rows: unknown argument" in r["error"]["message"]
    # the writer's row rule (32 characters) is the socket's: a 40-character row never reaches a handler
    r = _raw_line(srv.path, json.dumps({"id": 2, "cmd": "scan.start", "args": {"row": "R" * 40}}).encode() + b"\n")
    assert r["error"]["code"] == P.BAD_ARGS and "row:" in r["error"]["message"] and "1-32" in r["error"]["message"]
    r = _raw_line(srv.path, b'{"id": 3, "cmd": "scan.start", "args": {"row": "R1", "max_triggers": true}}\n')
    assert r["error"]["code"] == P.BAD_ARGS and "max_triggers" in r["error"]["message"]
    r = _raw_line(srv.path, b'{"id": 4, "cmd": "scan.start", "args": {"row": "R' + b"1" * 31 + b'"}}\n')
    assert r["ok"] is True and r["result"]["args"]["row"] == "R" + "1" * 31
    # the client applies the same models before it connects: exit 2, nothing sent
    with pytest.raises(ClientError) as e:
        Client(srv.path).call("scan.start", row="R1", colour="red")
    assert "colour: unknown argument" in str(e.value) and e.value.exit_code == 2
