"""`rigd devices probe o3d201` and `rigd fake o3d201` as a user runs them (subprocesses, loopback)."""

import json
import os
import select
import signal
import subprocess
import sys

import numpy as np

from drivers.o3d201.fake import FakeO3D201
from drivers.o3d201.synthetic import PlaneBoxScene
from tests.conftest import ROOT, run_cli


def _expected_summary(scene: PlaneBoxScene) -> dict:
    v, u = np.mgrid[0:48, 0:64].astype(np.float64)
    z = np.full((48, 64), scene.plane_z_m)
    z[slice(*scene.box_rows), slice(*scene.box_cols)] = scene.box_z_m
    d = (z * np.sqrt(1 + ((u - scene.cx) ** 2 + (v - scene.cy) ** 2) / scene.f_px ** 2)).astype(np.float32)
    d[slice(*scene.dark_rows), slice(*scene.dark_cols)] = -1
    valid = d[d > 0]
    return {"valid_pixels": int(valid.size), "min_m": float(valid.min()), "median_m": float(np.median(valid)),
            "max_m": float(valid.max())}


def test_probe_json_against_fake():
    scene = PlaneBoxScene(plane_z_m=1.4, box_z_m=0.9)
    with FakeO3D201(source=scene, device_type="O3D201AB", firmware="4041") as fake:
        fake.frontend = fake.frontend.__class__(modulation_frequency=2)
        r = run_cli("devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", str(fake.xmlrpc_port),
                    "--data-port", str(fake.data_port), "--json", "--timeout", "5")
        assert fake.frontend.modulation_frequency == 2  # probing kept the camera's frequency
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["identity"]["device_type"] == "O3D201AB" and doc["identity"]["firmware"] == "4041"
    assert doc["frame"]["shape"] == [50, 64]
    want = _expected_summary(scene)
    assert doc["frame"]["valid_pixels"] == want["valid_pixels"] == 48 * 64 - 3 * 4
    for k in ("min_m", "median_m", "max_m"):
        assert abs(doc["frame"][k] - want[k]) < 1e-6, k


def test_probe_human_output_asks_camera_for_data_port():
    with FakeO3D201() as fake:
        r = run_cli("devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", str(fake.xmlrpc_port))
    assert r.returncode == 0, r.stderr
    assert "O3D201AB" in r.stdout and "valid pixels" in r.stdout


def test_probe_nothing_there_is_one_line_exit_1():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    r = run_cli("devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", str(port), "--timeout", "1")
    assert r.returncode == 1
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "address" in r.stderr and "port" in r.stderr


def test_probe_refused_is_exit_1():
    with FakeO3D201() as fake:
        fake.faults.refuse = {"MDAXMLConnectCP"}
        r = run_cli("devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", str(fake.xmlrpc_port))
    assert r.returncode == 1 and "refused" in r.stderr and "Traceback" not in r.stderr


def test_probe_bad_args_exit_2():
    assert run_cli("devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", "nope").returncode == 2
    assert run_cli("devices", "probe", "o3d201").returncode == 2  # --host missing


def test_fake_cli_bad_fixture_exit_2(tmp_path):
    r = run_cli("fake", "o3d201", "--fixture", str(tmp_path))
    assert r.returncode == 2 and "not an O3D201 fixture" in r.stderr and "Traceback" not in r.stderr


def test_fake_cli_serves_fixture_until_terminated():
    fixture = ROOT / "fixtures" / "o3d201" / "plane_box"
    proc = subprocess.Popen([sys.executable, "-m", "rigd", "fake", "o3d201", "--fixture", str(fixture)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=dict(os.environ))
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 30)
        assert ready, "fake printed no ports"
        ports = json.loads(proc.stdout.readline())
        r = run_cli("devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", str(ports["xmlrpc_port"]),
                    "--data-port", str(ports["data_port"]), "--json")
        assert r.returncode == 0, r.stderr
        truth = json.loads((fixture / "truth.json").read_text())
        assert abs(json.loads(r.stdout)["frame"]["min_m"] - truth["box_z_m"]) < 0.01
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10)
    assert rc == 0


def test_fake_cli_fault_knobs():
    proc = subprocess.Popen([sys.executable, "-m", "rigd", "fake", "o3d201", "--refuse", "MDAXMLTriggerImage",
                             "--rig", "3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 30)
        assert ready, "fake printed no ports"
        ports = json.loads(proc.stdout.readline())
        r = run_cli("devices", "probe", "o3d201", "--host", "127.0.0.1", "--xmlrpc-port", str(ports["xmlrpc_port"]))
        assert r.returncode == 1 and "MDAXMLTriggerImage refused" in r.stderr
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
