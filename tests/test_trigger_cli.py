"""`rigd devices probe trigger` and `rigd fake trigger` as real subprocesses against a pty fake."""

import json
import os
import selectors
import signal
import subprocess
import sys

from drivers.trigger import TriggerController
from drivers.trigger.fake import FakeController, Faults


def test_probe_json_against_fake(cli):
    with FakeController(500, 4.0, faults=Faults(flash_fail={1})) as fake:
        r = cli("devices", "probe", "trigger", "--port", fake.port_path, "--json", timeout=60)
        truth = fake.sent_events[-1]
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["identity"]["model"] == fake.identity.model and out["identity"]["ticks_per_mm"] == 4.0
    assert out["fire"] == {"seq": truth.trig_seq, "t_us": truth.t_us, "ticks": truth.ticks,
                           "flashes": [True, False, True, True]}
    assert out["position_ticks"] <= truth.ticks
    assert out["counters"]["garbled"] == 0


def test_probe_text_warns_about_a_dead_flash(cli):
    with FakeController(500, 4.0, faults=Faults(flash_fail={3})) as fake:
        r = cli("devices", "probe", "trigger", "--port", fake.port_path, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "RTC-4-FAKE" in r.stdout and "flashes ch0..3 1110" in r.stdout
    assert "channel(s) 3 did not confirm" in r.stderr


def test_probe_bad_port_is_one_clear_line_exit_1(cli, tmp_path):
    r = cli("devices", "probe", "trigger", "--port", str(tmp_path / "nope"), timeout=60)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("rigd: error: ") and "No such file" in r.stderr and "99-rigd.rules" in r.stderr
    assert r.stdout == ""


def test_probe_timeout_when_controller_is_silent(cli):
    with FakeController(500, 4.0, faults=Faults(stall_after_events=0)) as fake:
        r = cli("devices", "probe", "trigger", "--port", fake.port_path, "--timeout-s", "0.3", timeout=60)
    assert r.returncode == 1 and "no reply to ID?" in r.stderr and "Traceback" not in r.stderr


def test_fake_cli_serves_until_interrupted(root):
    p = subprocess.Popen([sys.executable, "-m", "rigd", "fake", "trigger", "--speed-mm-s", "250",
                          "--ticks-per-mm", "8"], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        sel = selectors.DefaultSelector()
        sel.register(p.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=30), "fake printed no port path"
        port = p.stdout.readline().strip()
        assert port.startswith("/dev/pts/") and os.path.exists(port)
        with TriggerController(port, timeout_s=2.0) as ctl:
            assert ctl.identity().extra["ticks_per_mm"] == 8.0
            ctl.set_time_mode(10_000)
            ctl.arm()
            ev = ctl.next_event(5.0)
            assert ev is not None and ev.seq == 0
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=20) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


def test_fake_cli_bad_fixture_is_a_user_error(cli, tmp_path):
    r = cli("fake", "trigger", "--fixture", str(tmp_path / "missing.jsonl"), timeout=60)
    assert r.returncode == 2 and "missing.jsonl: no such file" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not json\n")
    r = cli("fake", "trigger", "--fixture", str(bad), timeout=60)
    assert r.returncode == 2 and "header is not JSON" in r.stderr and "Traceback" not in r.stderr
