"""Device roles from the config, ToF exposure stagger, and `rigd devices list` against the fakes."""

from daemon_trolley import config_dict
from drivers.o3d201.fake import FakeO3D201
from drivers.trigger.fake import FakeController
from rigd.config import parse_config
from rigd.daemon.rigs import device_specs, tof_offset_us


class _P:
    xmlrpc_port, data_port = 8080, 50002


def test_roles_and_stagger(tmp_path):
    cfg = parse_config(config_dict(tmp_path, "/dev/null", [_P()] * 4, depthcam=True))
    specs = {s.role: s for s in device_specs(cfg)}
    assert list(specs) == ["controller", "rig0.colour", "rig0.tof", "rig1.colour", "rig1.tof", "rig2.colour",
                           "rig2.tof", "rig3.colour", "rig3.tof", "depthcam"]
    # rig3 shares 23 MHz with rig0 and sits in slot 1: triggered after rig0's whole double exposure.
    t0, t3 = cfg.rigs[0].tof, cfg.rigs[3].tof
    assert (t0.modulation_frequency, t0.exposure_slot) == (0, 0) and (t3.modulation_frequency, t3.exposure_slot) == (0, 1)
    assert specs["rig0.tof"].offset_us == 0
    assert specs["rig3.tof"].offset_us == t3.integration_time_us + t3.integration_time2_us == tof_offset_us(t3)
    assert specs["rig3.tof"].settings["trigger_mode"] == "software"
    assert specs["rig1.tof"].settings["modulation_frequency"] == 1
    assert specs["depthcam"].settings == {"trigger_mode": "software"}


def test_devices_list_against_fakes(tmp_path, cli):
    ctl = FakeController()
    port = ctl.start()
    tofs = [FakeO3D201(rig=i).start() for i in range(4)]
    try:
        d = config_dict(tmp_path, port, tofs)
        tofs[3].stop()  # one camera off the network
        import json

        toml = tmp_path / "rigd.toml"
        toml.write_text(_to_toml(d))
        r = cli("devices", "list", "--config", str(toml), "--timeout", "1", "--json")
        rows = {x["role"]: x for x in json.loads(r.stdout)}
        assert r.returncode == 1 and "do not answer" in r.stderr
        assert rows["controller"]["answers"] and rows["controller"]["identity"]["model"] == "RTC-4-FAKE"
        assert rows["rig0.tof"]["answers"] and rows["rig0.tof"]["identity"]["model"].startswith("O3D201")
        assert not rows["rig3.tof"]["answers"] and rows["rig3.tof"]["error"]
        assert not rows["rig0.colour"]["answers"]  # no V4L2 device on this machine
        r = cli("devices", "list", "--config", str(toml), "--timeout", "1")
        assert "controller" in r.stdout and "MISSING" in r.stdout
    finally:
        for f in tofs:
            f.stop()
        ctl.stop()


def _to_toml(d: dict) -> str:
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if v is None:
            raise ValueError
        return '"' + str(v) + '"'

    def table(prefix, t):
        lines, subs = [], []
        for k, v in t.items():
            if v is None:
                continue
            if isinstance(v, dict):
                subs.append((f"{prefix}.{k}" if prefix else k, v))
            elif isinstance(v, list):
                for item in v:
                    subs.append(("[" + (f"{prefix}.{k}" if prefix else k) + "]", item))
            else:
                lines.append(f"{k} = {val(v)}")
        out = "\n".join(lines) + "\n"
        for name, sub in subs:
            out += (f"[{name}]\n" if not name.startswith("[") else f"[{name}]\n") + table(name.strip("[]"), sub)
        return out

    return table("", d)
