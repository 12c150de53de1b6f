"""O3D201 record mode and fixtures: recorded bytes, replay through the fake, and the checked-in fixtures' truth."""

import json

import numpy as np
import pytest

from drivers import tagging
from drivers.errors import ProtocolError
from drivers.o3d201 import O3D201Camera
from drivers.o3d201 import protocol as p
from drivers.o3d201.fake import FakeO3D201
from drivers.o3d201.record import RecordingProxy, load_fixture, main, record_fake
from drivers.o3d201.synthetic import PlaneBoxScene
from tests.conftest import ROOT
from tests.test_o3d201_device import radial_truth

FIX = ROOT / "fixtures" / "o3d201"


@pytest.mark.parametrize("name", ["plane_box", "plane_box_moving"])
def test_synthetic_fixtures_match_their_truth(name):
    fx = load_fixture(FIX / name)
    truth = fx.truth
    assert fx.meta["format"] == "o3d201-fixture/1" and len(fx.frames) == fx.meta["frames"]
    for i, (dist, amp, hd, ha) in enumerate(fx.frames):
        np.testing.assert_allclose(dist, radial_truth(truth, i), rtol=1e-6, atol=1e-6)
        assert tagging.decode_tof(amp) == (i, 0)
        assert (hd.image_type, ha.image_type) == (p.DISTANCE, p.AMPLITUDE)
        assert hd.frequency_mode == fx.meta["settings"]["modulation_frequency"]
        assert hd.timestamp_total_us == i * 50_000
    methods = [c["method"] for c in fx.calls]
    assert methods[:2] == ["MDAXMLConnectCP", "MDAXMLSetWorkingMode"] and methods[-1] == "MDAXMLDisconnectCP"
    assert methods.count("MDAXMLTriggerImage") == len(fx.frames)
    assert (FIX / name / "requests.bin").read_bytes() == b"Di" * (len(fx.frames) + 1) + b"q"


def test_sim_fixture_matches_simulator_truth():
    fx = load_fixture(FIX / "sim_rig0")
    t = fx.truth
    z = np.load(FIX / "sim_rig0" / "truth_z.npy")
    assert z.shape == (len(fx.frames), 48, 64)
    for i, (dist, amp, _, _) in enumerate(fx.frames):
        d = dist[:48]
        valid = d > 0
        assert valid.sum() > 500 and np.all(dist[48:] == -1)
        want = (z[i] - t["tof_offset_cm"]) / t["tof_gain"] / 100.0
        err = np.abs(d - want)[valid]
        assert np.median(err) < 1e-4  # pixel-centre truth; edge pixels mix depths (flying pixels)
        assert np.mean(err < 1e-3) > 0.7
        assert tagging.decode_tof(amp)[0] == i


def test_regenerating_synthetic_fixture_is_byte_identical(tmp_path):
    assert main([str(tmp_path / "fx"), "--synthetic", "--frames", "6"]) == 0
    for f in ("images.bin", "requests.bin", "truth.json"):
        assert (tmp_path / "fx" / f).read_bytes() == (FIX / "plane_box" / f).read_bytes(), f


def test_fake_replays_fixture_through_the_driver():
    fx = load_fixture(FIX / "plane_box_moving")
    n = len(fx.frames)
    with FakeO3D201(fixture=FIX / "plane_box_moving", device_type="ignored") as fake:
        with O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, heartbeat_s=0) as cam:
            assert cam.identity().model == fx.device_type
            cam.configure(trigger_mode="software", modulation_frequency=3)
            cam.arm()
            for i in range(n + 2):  # past the end it loops, the tag keeps counting
                cam.trigger()
                frame = cam.grab()
                np.testing.assert_array_equal(frame.distance, fx.frames[i % n][0])
                assert tagging.decode_tof(frame.amplitude)[0] == i
                assert p.Header.from_array(frame.header).frequency_mode == 3  # header reflects live settings


def test_tap_records_refusals_and_bytes(tmp_path):
    scene = PlaneBoxScene()
    with FakeO3D201(source=scene) as fake:
        fake.faults.refuse = {"MDAXMLSetMeanFilterStatus"}
        tap = RecordingProxy("127.0.0.1", fake.xmlrpc_port, fake.data_port, tmp_path).start()
        try:
            cam = O3D201Camera("127.0.0.1", tap.xmlrpc_port, None, heartbeat_s=0)
            with cam:
                from drivers.errors import DeviceRefused

                with pytest.raises(DeviceRefused):
                    cam.configure(trigger_mode="software", mean_filter=True)
        finally:
            tap.stop()
    lines = [json.loads(x) for x in (tmp_path / "session.jsonl").read_text().splitlines()]
    refused = [x for x in lines if x["method"] == "MDAXMLSetMeanFilterStatus"]
    assert refused and refused[0]["reply"] == [p.ERR_REFUSED] and refused[0]["params"] == [1]
    port_reply = [x for x in lines if x["method"] == "MDAXMLGetTCPPortCP"][0]["reply"]
    assert port_reply == [0, fake.data_port]  # logged as the camera sent it (the client got the tap's port)


def test_record_fake_and_corrupt_fixture(tmp_path):
    out = record_fake(PlaneBoxScene(plane_z_m=2.0), tmp_path / "fx", frames=2)
    fx = load_fixture(out)
    assert len(fx.frames) == 2 and fx.frames[0][0][40, 2] > 2.0
    raw = bytearray((out / "images.bin").read_bytes())
    raw[p.BLOCK_BYTES + 8] ^= 0x40  # second block's image type
    (out / "images.bin").write_bytes(bytes(raw))
    with pytest.raises(ProtocolError) as ei:
        load_fixture(out)
    assert ei.value.offset == p.BLOCK_BYTES + 8
