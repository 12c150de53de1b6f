"""Lint the systemd unit and udev rules: required keys/values, and `systemd-analyze verify` must be silent."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "rigd.service"
RULES = ROOT / "systemd" / "99-rigd.rules"


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """Sections -> key -> every value (systemd keys may repeat, e.g. DeviceAllow)."""
    out: dict[str, dict[str, list[str]]] = {}
    sec = None
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            sec = out.setdefault(line[1:-1], {})
            continue
        assert sec is not None and "=" in line, f"line {n}: {raw!r} is not key=value inside a section"
        k, v = line.split("=", 1)
        assert re.fullmatch(r"[A-Za-z][A-Za-z0-9]*", k), f"line {n}: bad key {k!r}"
        sec.setdefault(k, []).append(v)
    return out


def test_unit_has_required_settings():
    u = parse_unit(UNIT.read_text())
    s = u["Service"]
    one = {k: v[-1] for k, v in s.items()}
    expect = {"Type": "notify", "NotifyAccess": "main", "Restart": "on-failure", "User": "rigd",
              "Group": "rigd", "RuntimeDirectory": "rigd", "StateDirectory": "rigd", "NoNewPrivileges": "yes",
              "ProtectSystem": "strict", "ReadWritePaths": "/var/lib/rigd", "PrivateTmp": "yes",
              "ProtectHome": "yes", "DevicePolicy": "closed", "KillSignal": "SIGTERM"}
    for k, v in expect.items():
        assert one.get(k) == v, f"{k}={one.get(k)!r}, want {v!r}"
    assert int(one["WatchdogSec"]) > 0
    assert re.fullmatch(r"/\S+/rigd daemon --config /etc/rigd/rigd\.toml", one["ExecStart"])
    assert set(one["SupplementaryGroups"].split()) >= {"dialout", "plugdev"}
    assert set(one["RestrictAddressFamilies"].split()) >= {"AF_UNIX", "AF_INET", "AF_INET6"}
    allow = {v.split()[0] for v in s["DeviceAllow"]}
    assert {"char-ttyUSB", "char-ttyACM", "/dev/rigd-trigger", "char-usb_device"} <= allow
    assert u["Install"]["WantedBy"] == ["multi-user.target"]


def _verify(unit_text: str, tmp_path: Path) -> subprocess.CompletedProcess:
    # ExecStart must exist on this machine for verify to be quiet: point it at this checkout's rigd.
    here = Path(sys.executable).with_name("rigd")
    text = re.sub(r"^ExecStart=\S+", f"ExecStart={here}", unit_text, flags=re.M)
    p = tmp_path / "rigd.service"
    p.write_text(text)
    return subprocess.run(["systemd-analyze", "verify", str(p)], capture_output=True, text=True, timeout=60)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_is_silent(tmp_path):
    assert Path(sys.executable).with_name("rigd").exists()
    r = _verify(UNIT.read_text(), tmp_path)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    # The lint can fail: a typo exits 0 but is reported on stderr, and we catch it.
    bad = _verify(UNIT.read_text().replace("Type=notify", "Type=notfy"), tmp_path)
    assert "notfy" in bad.stderr


RULE_KEY = re.compile(r'^(?P<key>[A-Z_]+(\{[^}]+\})?)(?P<op>==|!=|\+=|:=|=)"(?P<val>[^"]*)"$')


def test_udev_rules_well_formed_and_name_the_devices():
    names, groups = set(), {}
    for n, raw in enumerate(RULES.read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        keys = {}
        for p in parts:
            m = RULE_KEY.match(p)
            assert m, f"99-rigd.rules:{n}: cannot parse {p!r}"
            keys[m["key"]] = (m["op"], m["val"])
        assert any(op in ("==", "!=") for op, _ in keys.values()), f"line {n}: no match key"
        if "SYMLINK" in keys:
            assert keys["SYMLINK"][0] == "+="
            names.add(keys["SYMLINK"][1])
            groups[keys["SYMLINK"][1]] = keys["GROUP"][1]
            assert keys["MODE"][1] == "0660"
    assert {"rigd-trigger", "rigd-depthcam"} <= names
    assert groups["rigd-trigger"] == "dialout" and groups["rigd-depthcam"] == "plugdev"
