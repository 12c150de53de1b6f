"""Control socket, protocol, peer-credential checks, state machine and sd_notify, standalone."""

import json
import os
import socket
import stat
import threading

import pytest

from rigd.daemon import protocol as P
from rigd.daemon.client import Client, ClientError
from rigd.daemon.control import CommandError, ControlServer, PeerPolicy
from rigd.daemon.notify import Notifier
from rigd.daemon.state import IllegalTransition, State, StateMachine


def _handler(req):
    if req.cmd == "status":
        return {"state": "idle", "echo": req.args}
    if req.cmd == "scan.start":
        raise CommandError(P.ILLEGAL_STATE, "a scan is already running (row R1); run `rigd scan stop` first")
    raise CommandError(P.UNKNOWN_COMMAND, req.cmd)


@pytest.fixture
def server(tmp_path):
    srv = ControlServer(tmp_path / "run" / "rigd.sock", _handler, mode=0o660, group=None,
                        status=lambda: {"state": "idle"}, subscribe_interval_s=0.05)
    srv.start()
    yield srv
    srv.stop()


def _raw(path, data: bytes, timeout=5.0) -> list[dict]:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(str(path))
    s.sendall(data)
    s.shutdown(socket.SHUT_WR)
    buf = b""
    while chunk := s.recv(65536):
        buf += chunk
    s.close()
    return [json.loads(x) for x in buf.splitlines() if x.strip()]


def test_roundtrip_and_socket_mode(server):
    st = os.stat(server.path)
    assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o660
    c = Client(server.path, timeout_s=5)
    assert c.call("status") == {"state": "idle", "echo": {}}
    with pytest.raises(ClientError) as e:
        c.call("scan.start", row="R2")
    assert "already running" in str(e.value) and e.value.code == P.ILLEGAL_STATE and e.value.exit_code == 1


def test_bad_lines_get_typed_errors_and_connection_survives(server):
    replies = _raw(server.path, b'{"id": 1, "cmd": "status"}\nnot json\n[1]\n{"id": 2, "cmd": "nope"}\n'
                                b'{"id": 3, "cmd": "status", "args": 5}\n{"id": 4, "cmd": "status"}\n')
    assert [r.get("ok") for r in replies] == [True, False, False, False, False, True]
    assert replies[1]["error"]["code"] == P.BAD_REQUEST and "byte 0" in replies[1]["error"]["message"]
    assert replies[3]["error"]["code"] == P.UNKNOWN_COMMAND and replies[3]["id"] == 2
    assert replies[4]["error"]["message"] == "args must be an object"
    assert replies[5]["id"] == 4


def test_overlong_request_refused(server):
    replies = _raw(server.path, b"x" * (P.MAX_LINE + 10))
    assert replies and replies[0]["error"]["code"] == P.BAD_REQUEST


def test_subscribe_streams_status(server):
    it = Client(server.path, timeout_s=5).subscribe(interval_s=0.05)
    got = [next(it) for _ in range(3)]
    it.close()
    assert got == [{"state": "idle"}] * 3


def test_client_messages_when_no_daemon(tmp_path):
    with pytest.raises(ClientError) as e:
        Client(tmp_path / "absent.sock").call("status")
    assert str(e.value) == f"is rigd daemon running? socket {tmp_path / 'absent.sock'} not found"
    # A stale socket file nobody listens on.
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(tmp_path / "stale.sock"))
    s.close()
    with pytest.raises(ClientError, match="exists but nobody answers"):
        Client(tmp_path / "stale.sock").call("status")


def test_stale_socket_replaced_and_live_one_refused(tmp_path):
    path = tmp_path / "rigd.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()  # stale
    a = ControlServer(path, _handler, group=None)
    a.start()
    try:
        assert Client(path, timeout_s=5).call("status")["state"] == "idle"
        b = ControlServer(path, _handler, group=None)
        from rigd.errors import UserError

        with pytest.raises(UserError, match="already listening"):
            b.start()
    finally:
        a.stop()
    assert not path.exists()


def test_peer_policy_refuses_client_outside_group(tmp_path):
    # We are the peer: make the daemon's owner someone else, refuse root, and require a group we are not in.
    mine = set(os.getgroups()) | {os.getgid()}
    other_gid = max(mine) + 1000
    pol = PeerPolicy(owner_uid=os.getuid() + 4242, allowed_gids=frozenset({other_gid}), group_name="rigd",
                     allow_root=False)
    srv = ControlServer(tmp_path / "rigd.sock", _handler, group=None, policy=pol)
    srv.start()
    try:
        with pytest.raises(ClientError) as e:
            Client(srv.path, timeout_s=5).call("status")
        assert e.value.code == P.FORBIDDEN
        assert "not in group 'rigd'" in str(e.value) and f"uid {os.getuid()}" in str(e.value)
        assert srv.refused == 1
        # The same client is served once its (real, /proc-read) groups include an allowed one.
        srv.policy = PeerPolicy(owner_uid=os.getuid() + 4242, allowed_gids=frozenset({os.getgid()}),
                                group_name="rigd", allow_root=False)
        assert Client(srv.path, timeout_s=5).call("status")["state"] == "idle"
    finally:
        srv.stop()


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to run a client as another uid")
def test_real_other_uid_refused_by_peercred_and_by_mode():
    import shutil
    import tempfile
    from pathlib import Path

    d = Path(tempfile.mkdtemp(prefix="rigd-peer-"))  # pytest's tmp_path is 0700 under root's dir
    os.chmod(d, 0o755)
    path = d / "rigd.sock"
    srv = ControlServer(path, _handler, mode=0o666, group=None)  # kernel lets anyone connect; SO_PEERCRED decides
    srv.start()
    try:
        assert _as_nobody(path) == ("reply", P.FORBIDDEN)
        assert "may not control rigd" in _client_as_nobody(path)
        os.chmod(path, 0o660)  # now the kernel refuses before we ever see the peer
        assert _as_nobody(path) == ("error", "PermissionError")
        assert _client_as_nobody(path).startswith(f"permission denied on {path}: you are not in the socket's group")
    finally:
        srv.stop()
        shutil.rmtree(d, ignore_errors=True)


def _run_as_nobody(fn) -> str:
    """Fork a child that drops to uid/gid 65534, runs ``fn() -> str`` and sends back what it returned."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: no Python-level cleanup, only raw calls
        try:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            os.write(w, fn().encode())
        finally:
            os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 4096):
        data += chunk
    os.close(r)
    os.waitpid(pid, 0)
    return data.decode()


def _client_as_nobody(path) -> str:
    """The message rigd's own client gives a user outside the group."""
    def attempt() -> str:
        try:
            Client(path, timeout_s=5).call("status")
            return "served"
        except ClientError as exc:
            return exc.message
    return _run_as_nobody(attempt)


def _as_nobody(path):
    """A raw socket client as uid 65534: ("reply", error code) or ("error", exception name)."""
    def attempt() -> str:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(5)
        try:
            s.connect(str(path))
            try:
                s.sendall(P.request(1, "status"))
            except BrokenPipeError:
                pass  # refused and hung up already; its reply is still queued for us
            data = s.recv(65536)
            return json.dumps(["reply", json.loads(data)["error"]["code"]])
        except OSError as exc:
            return json.dumps(["error", type(exc).__name__])
    return tuple(json.loads(_run_as_nobody(attempt)))


# -- state machine ------------------------------------------------------------------------------

def test_state_machine_paths_and_refusals():
    sm = StateMachine()
    sm.check("scan.start")
    for s in (State.STARTING, State.SCANNING, State.PAUSED, State.SCANNING, State.STOPPING, State.IDLE):
        sm.to(s)
    sm.to(State.STARTING)
    sm.to(State.SCANNING)
    with pytest.raises(IllegalTransition, match=r"already running \(row R12\); run `rigd scan stop` first"):
        sm.check("scan.start", row="R12")
    with pytest.raises(IllegalTransition, match="not paused"):
        sm.check("scan.resume")
    sm.to(State.FAULT, "controller not answering")
    assert sm.reason == "controller not answering"
    with pytest.raises(IllegalTransition, match=r"fault: controller not answering"):
        sm.check("scan.stop")
    sm.check("scan.start")  # from fault: allowed (devices are re-checked)
    with pytest.raises(IllegalTransition):
        sm.to(State.PAUSED)


def test_state_wait_for():
    sm = StateMachine()
    assert not sm.wait_for({State.SCANNING}, 0.05)
    threading.Timer(0.05, lambda: sm.to(State.STARTING)).start()
    assert sm.wait_for({State.STARTING}, 5)


# -- sd_notify -----------------------------------------------------------------------------------

@pytest.mark.parametrize("abstract", [False, True])
def test_notify_datagrams(tmp_path, abstract):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = f"rigd-test-{os.getpid()}-{id(s)}"
        s.bind("\0" + name)
        addr = "@" + name
    else:
        addr = str(tmp_path / "notify")
        s.bind(addr)
    s.settimeout(5)
    n = Notifier(env={"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())})
    assert n.enabled and n.watchdog_interval_s() == 2.0
    assert n.ready("idle") and n.watchdog() and n.stopping()
    got = [s.recv(4096).decode() for _ in range(3)]
    assert got == ["READY=1\nSTATUS=idle", "WATCHDOG=1", "STOPPING=1"]
    n.close()
    s.close()


def test_notify_disabled_outside_systemd():
    n = Notifier(env={"WATCHDOG_USEC": "100", "WATCHDOG_PID": "1"})
    assert not n.enabled and not n.ready() and n.watchdog_interval_s() is None  # PID mismatch -> no watchdog


# -- QR worker process ---------------------------------------------------------------------------

def test_qr_worker_process_decodes_and_survives_a_crash():
    from rigd.daemon.qrproc import QRDecoder
    from rigd.qr.synth import LabelScene, render

    img = render(LabelScene(text="P-042", distance_cm=70.0, seed=3))[0]
    q = QRDecoder(timeout_s=30)
    try:
        assert [t for t, _ in q.decode(img).codes] == ["P-042"]
        q._proc.kill()  # the worker dies (OOM, bug): the next frame fails over to a fresh worker
        q._proc.wait(5)
        assert [t for t, _ in q.decode(img).codes] == ["P-042"] and q.restarts == 1
    finally:
        q.close()
    assert q._proc is None
