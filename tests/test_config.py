from pathlib import Path

import pytest

from rigd.config import load_config, parse_config
from rigd.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[1] / "systemd" / "rigd.example.toml"


def test_example_config_is_valid():
    cfg = load_config(EXAMPLE)
    assert [r.name for r in cfg.rigs] == ["rig0", "rig1", "rig2", "rig3"]
    assert cfg.trigger.mode == "distance"
    assert cfg.trigger.interval_ticks == 200
    assert cfg.depthcam is not None and cfg.depthcam.vid == 0x04B4


def _rigs(n=4):
    return [{"height_cm": 40 + 70 * i, "tof": {"host": f"10.0.0.{i + 1}", "modulation_frequency": i % 3,
                                                 "exposure_slot": i // 3}, "flash": {"channel": i}}
            for i in range(n)]


def test_bad_ip_names_dotted_path_and_value():
    rigs = _rigs()
    rigs[2]["tof"]["host"] = "abc"
    with pytest.raises(ConfigError) as exc:
        parse_config({"rigs": rigs})
    assert exc.value.problems == ["rigs[2].tof.host: 'abc' is not an IP address"]


def test_every_problem_gets_its_own_line():
    rigs = _rigs()
    rigs[0]["height_cm"] = "tall"
    rigs[1]["colr"] = {}
    with pytest.raises(ConfigError) as exc:
        parse_config({"rigs": rigs, "trigger": {"mode": "time", "interval_s": -1}})
    probs = exc.value.problems
    assert len(probs) == 3
    assert any(p.startswith("rigs[0].height_cm: 'tall'") for p in probs)
    assert "rigs[1].colr: unknown setting (check the spelling)" in probs
    assert any(p.startswith("trigger.interval_s: -1") for p in probs)


def test_crosstalk_is_refused():
    rigs = _rigs()
    rigs[3]["tof"]["modulation_frequency"] = 0
    rigs[3]["tof"]["exposure_slot"] = 0
    with pytest.raises(ConfigError) as exc:
        parse_config({"rigs": rigs})
    assert "modulation frequency" in str(exc.value)


def test_cli_config_check_exit_codes(cli, tmp_path):
    good = cli("config", "check", str(EXAMPLE))
    assert good.returncode == 0, good.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(EXAMPLE.read_text().replace('"192.168.0.71"', '"abc"'))
    r = cli("config", "check", str(bad))
    assert r.returncode == 2
    assert "rigs[2].tof.host: 'abc' is not an IP address" in r.stderr
    assert "Traceback" not in r.stderr
    broken = tmp_path / "broken.toml"
    broken.write_text("rigs = [\n")
    r = cli("config", "check", str(broken))
    assert r.returncode == 2 and "not valid TOML" in r.stderr and "Traceback" not in r.stderr
    r = cli("config", "check", env={"RIGD_CONFIG": str(tmp_path / "missing.toml")})
    assert r.returncode == 2 and "file not found" in r.stderr
