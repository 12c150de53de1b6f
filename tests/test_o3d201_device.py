"""The real O3D201 driver against the wire-level fake over loopback TCP."""

import numpy as np
import pytest

from drivers import tagging
from drivers.clock import VirtualClock
from drivers.errors import DeviceRefused
from drivers.o3d201 import O3D201Camera
from drivers.o3d201 import protocol as p
from drivers.o3d201.fake import FakeO3D201
from drivers.o3d201.synthetic import PlaneBoxScene


def radial_truth(t: dict, index: int = 0) -> np.ndarray:
    """Distance the scene must produce, written from the truth's own description (not the renderer)."""
    v, u = np.mgrid[0:50, 0:64].astype(np.float64)
    z = np.full((50, 64), t["plane_z_m"] + t["step_z_m"] * index)
    (r0, r1), (c0, c1) = t["box_rows"], t["box_cols"]
    z[r0:r1, c0:c1] = t["box_z_m"]
    d = z * np.sqrt(1 + ((u - t["cx"]) ** 2 + (v - t["cy"]) ** 2) / t["f_px"] ** 2)
    (r0, r1), (c0, c1) = t["dark_rows"], t["dark_cols"]
    d[r0:r1, c0:c1] = -1.0
    return d


@pytest.fixture
def scene():
    return PlaneBoxScene(plane_z_m=1.1, box_z_m=0.8, step_z_m=-0.01)


@pytest.fixture
def fake(scene):
    f = FakeO3D201(source=scene).start()
    yield f
    f.stop()


@pytest.fixture
def cam(fake):
    c = O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, timeout_s=2.0, name="rig0.tof", heartbeat_s=0)
    c.open()
    yield c
    c.close()


def test_identity(cam):
    ident = cam.identity()
    assert (ident.kind, ident.model, ident.firmware) == ("o3d201", "O3D201AB", "4041")


def test_configure_round_trip(cam, fake):
    cam.configure(modulation_frequency=2, integration_time_us=700, integration_time2_us=1900,
                  trigger_mode="software", median_filter=True, mean_filter=False)
    assert fake.frontend.modulation_frequency == 2 and fake.frontend.integration_time_us == 700
    assert fake.trigger_mode == 4 and fake.median_filter == 1 and fake.mean_filter == 0
    assert cam.modulation_frequency == 2
    # an independent read of the camera's state
    fresh = O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, heartbeat_s=0)
    with fresh:
        s = fresh.read_settings()
    assert (s["modulation_frequency"], s["integration_time2_us"], s["trigger_mode"], s["median_filter"]) == \
        (2, 1900, "software", True)


def test_configure_rejects_bad_values_before_sending(cam, fake):
    n = len(fake.calls)
    for bad in ({"modulation_frequency": 4}, {"trigger_mode": "sometimes"}, {"integration_time_us": 0},
                {"exposure": 3}):
        with pytest.raises(ValueError):
            cam.configure(**bad)
    assert len(fake.calls) == n


def test_triggered_grabs_match_truth_and_trigger_index(cam, fake, scene):
    cam.configure(modulation_frequency=1, integration_time_us=600, trigger_mode="software")
    cam.arm()
    truth = scene.truth()
    seen = []
    for i in range(5):
        cam.trigger()
        frame = cam.grab(timeout_s=2.0)
        assert frame.distance.shape == (50, 64) and frame.distance.dtype == np.float32
        np.testing.assert_allclose(frame.distance, radial_truth(truth, i), rtol=1e-6, atol=1e-6)
        h = p.Header.from_array(frame.header)
        assert h.image_type == p.DISTANCE and h.frequency_mode == 1 and h.integration_time_1 == 600
        assert h.trigger_mode == 4 and h.unambiguous_range == pytest.approx(7.348, abs=1e-3)
        seen.append(tagging.decode_tof(frame.amplitude)[0])
        # without a clock the fake's device time is index * frame period
        assert frame.t_device_us == seen[-1] * fake.frame_period_us
    assert seen == list(range(5)) == list(range(fake.triggers))


def test_t_host_ns_is_monotonic_arrival_time(cam):
    import time

    cam.configure(trigger_mode="software")
    cam.arm()
    before = time.monotonic_ns()
    cam.trigger()
    frame = cam.grab()
    assert before <= frame.t_host_ns <= time.monotonic_ns()


def test_grab_before_trigger_times_out_then_next_trigger_is_delivered(cam):
    from drivers.errors import DeviceTimeout

    cam.configure(trigger_mode="software")
    cam.arm()
    with pytest.raises(DeviceTimeout):
        cam.grab(timeout_s=0.15)
    cam.trigger()
    assert tagging.decode_tof(cam.grab().amplitude)[0] == 0


def test_virtual_clock_timestamps(scene):
    clock = VirtualClock(start_ns=5_000_000_000)
    with FakeO3D201(source=scene, clock=clock) as fake:
        with O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, heartbeat_s=0) as cam:
            cam.configure(trigger_mode="software")
            cam.arm()
            stamps = []
            for _ in range(3):
                cam.trigger()
                stamps.append(cam.grab().t_device_us)
                clock.advance(40_000_000)
    assert stamps == [5_000_000, 5_040_000, 5_080_000]


def test_free_running_mode_serves_fresh_frames(cam, fake):
    assert cam.settings["trigger_mode"] == "free" == p.TRIGGER_MODE_NAMES[fake.trigger_mode]  # read at open()
    cam.configure(trigger_mode="free")
    idx = [tagging.decode_tof(cam.grab().amplitude)[0] for _ in range(3)]
    assert idx == sorted(idx) and len(set(idx)) == 3


def test_hardware_trigger_mode(cam, fake):
    cam.configure(trigger_mode="hw_rising")
    cam.arm()
    assert fake.hardware_trigger() == 0
    assert tagging.decode_tof(cam.grab().amplitude)[0] == 0
    with pytest.raises(DeviceRefused) as ei:  # software trigger is refused in an edge mode
        cam.trigger()
    assert ei.value.code == p.ERR_WRONG_STATE


def test_wrong_state_calls_are_refused_by_the_fake(fake):
    import xmlrpc.client

    rpc = xmlrpc.client.ServerProxy(f"http://127.0.0.1:{fake.xmlrpc_port}/RPC2")
    assert rpc.MDAXMLTriggerImage() == [p.ERR_NOT_CONNECTED]
    assert rpc.MDAXMLConnectCP("127.0.0.1", 0)[0] == 0
    assert rpc.MDAXMLSetTrigger(0, 0, 4) == [0]
    assert rpc.MDAXMLTriggerImage() == [p.ERR_WRONG_STATE]  # image server not started
    assert rpc.MDAXMLSetWorkingMode(1) == [0, fake.data_port]
    assert rpc.MDAXMLSetFrontendData(0, 7, 0, 0, 500, 2000, 20, 20) == [p.ERR_INVALID_ARGUMENT]
    assert rpc.MDAXMLSetTrigger(0, 0, 3) == [0]
    assert rpc.MDAXMLTriggerImage() == [p.ERR_WRONG_STATE]  # free running
    assert rpc.MDAXMLSetTrigger(0, 0, 4) == [0]
    assert rpc.MDAXMLTriggerImage() == [0]


def test_heartbeat_thread_calls_heartbeat(fake):
    with O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, heartbeat_s=0.05) as cam:
        assert fake.heartbeat_seen.wait(5.0)
        assert fake.heartbeat_enabled and cam.identity().model == "O3D201AB"
    assert fake.client is None  # close() disconnected


def test_data_port_asked_from_camera(fake):
    with O3D201Camera("127.0.0.1", fake.xmlrpc_port, None, heartbeat_s=0) as cam:
        cam.configure(trigger_mode="software")
        cam.arm()
        cam.trigger()
        assert cam.grab().distance.shape == (50, 64)
    assert ("MDAXMLGetTCPPortCP", ()) in fake.calls


def test_four_rigs_on_distinct_frequencies(scene):
    fakes = [FakeO3D201(source=scene, rig=r).start() for r in range(4)]
    try:
        cams = [O3D201Camera("127.0.0.1", f.xmlrpc_port, f.data_port, heartbeat_s=0, name=f"rig{i}.tof")
                for i, f in enumerate(fakes)]
        for i, c in enumerate(cams):
            c.open()
            c.configure(modulation_frequency=i, trigger_mode="software")
            c.arm()
        for c in cams:
            c.trigger()
        frames = [c.grab() for c in cams]
        assert [p.Header.from_array(f.header).frequency_mode for f in frames] == [0, 1, 2, 3]
        assert [tagging.decode_tof(f.amplitude) for f in frames] == [(0, r) for r in range(4)]
        for c in cams:
            c.close()
    finally:
        for f in fakes:
            f.stop()


def test_close_is_idempotent_and_sends_quit(fake):
    cam = O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, heartbeat_s=0)
    cam.open()
    cam.close()
    cam.close()
    assert fake.calls[-1][0] == "MDAXMLDisconnectCP"


def test_fake_drops_a_client_whose_heartbeat_stops(scene):
    import xmlrpc.client

    with FakeO3D201(source=scene, heartbeat_timeout_s=0.3) as fake:
        with O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, heartbeat_s=0.05) as cam:
            assert fake.wait_heartbeats(12, timeout_s=10)  # > 0.3 s of heartbeats
            assert fake.client is not None and not fake.client_dropped.is_set()
            cam.configure(trigger_mode="software")
            cam.trigger()
            assert tagging.decode_tof(cam.grab().amplitude)[0] == 0
        rpc = xmlrpc.client.ServerProxy(f"http://127.0.0.1:{fake.xmlrpc_port}/RPC2")
        assert rpc.MDAXMLConnectCP("127.0.0.1", 1)[0] == 0  # asks for the heartbeat, never sends one
        assert fake.client_dropped.wait(5)
        assert fake.client is None and rpc.MDAXMLGetWorkingMode() == [p.ERR_NOT_CONNECTED]


def test_trigger_then_grab_without_arm_and_reconfigure_between(cam):
    cam.configure(trigger_mode="software")
    cam.trigger()
    assert tagging.decode_tof(cam.grab().amplitude)[0] == 0
    cam.arm()
    cam.configure(modulation_frequency=3)  # the posted request is replaced, not answered twice
    for i in (1, 2):
        cam.trigger()
        frame = cam.grab()
        assert tagging.decode_tof(frame.amplitude)[0] == i
        assert p.Header.from_array(frame.header).frequency_mode == 3
