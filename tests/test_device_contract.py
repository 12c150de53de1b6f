"""The device contract (drivers/contract.py), checked at run time against every real driver and
every fake, each real driver pointed at its fake through the one plug-in point ``fake.endpoint()``;
and the one reconnect template the drivers and the daemon's capture workers share."""

from __future__ import annotations

import threading

import pytest

from drivers import tagging
from drivers.colour.fake import FakeCaptureFactory
from drivers.colour.stream import CaptureServer
from drivers.contract import Camera, Controller, Device, FakeEndpoint, reconnect
from drivers.depthcam.fake import FakeDepthCamBackend
from drivers.depthcam.remote import BackendServer
from drivers.errors import DeviceDisconnected, DeviceError, DeviceNotFound
from drivers.o3d201.fake import FakeO3D201
from drivers.trigger.fake import FakeController
from rigd.config import parse_config
from rigd.daemon.rigs import default_factory, device_specs


def _specs():
    cfg = parse_config({"rigs": [{"height_cm": 35, "tof": {"host": "127.0.0.1"}}], "depthcam": {}})
    return {s.kind: s for s in device_specs(cfg)}


# (kind, make the fake, how the frame's trigger tag is read)
CAMERAS = [
    ("tof", lambda: FakeO3D201(rig=0), lambda f: tagging.decode_tof(f.amplitude)),
    ("colour", lambda: FakeCaptureFactory(rig=0), lambda f: tagging.decode_u8(f.image)),
    ("colour", lambda: CaptureServer(FakeCaptureFactory(rig=0)), lambda f: tagging.decode_u8(f.image)),
    ("depthcam", lambda: FakeDepthCamBackend(), lambda f: tagging.decode_u8(f.rgb)),
    ("depthcam", lambda: BackendServer(FakeDepthCamBackend()), lambda f: tagging.decode_u8(f.rgb)),
]


@pytest.mark.parametrize("kind,make_fake,tag", CAMERAS,
                         ids=["o3d201", "colour", "colour-served", "depthcam", "depthcam-served"])
def test_every_camera_and_its_fake_keep_the_contract(kind, make_fake, tag):
    fake = make_fake()
    assert isinstance(fake, FakeEndpoint)
    spec = _specs()[kind]
    fake.start()
    try:
        cam = default_factory(spec, **fake.endpoint())
        assert isinstance(cam, Camera) and isinstance(cam, Device) and not isinstance(cam, Controller)
        with cam:
            cam.configure(**spec.settings)
            cam.arm()
            indexes = []
            for _ in range(2):
                cam.trigger()
                indexes.append(tag(cam.grab(timeout_s=5.0))[0])
            # The template reconnect: closed, opened, re-armed; grabbing goes on with the next index.
            assert cam.reconnect() == 1
            assert cam.is_open
            cam.trigger()
            indexes.append(tag(cam.grab(timeout_s=5.0))[0])
        assert not cam.is_open
        assert indexes == sorted(indexes) and len(set(indexes)) == 3
    finally:
        fake.stop()


def test_the_controller_and_its_fake_keep_the_contract():
    fake = FakeController()
    assert isinstance(fake, FakeEndpoint)
    fake.start()
    try:
        ctl = default_factory(_specs()["controller"], **fake.endpoint())
        assert isinstance(ctl, Controller) and isinstance(ctl, Device) and not isinstance(ctl, Camera)
        with ctl:
            ctl.set_time_mode(100_000)
            assert ctl.fire().seq == 0
            assert ctl.reconnect(attempts=2) == 1
            assert ctl.fire().seq == 1  # the same controller, its settings re-applied
        assert [e.trig_seq for e in fake.sent_events] == [0, 1]
    finally:
        fake.stop()


def test_contract_rejects_an_object_without_the_api():
    class NotADevice:
        name = "x"

        def open(self):
            pass

    assert not isinstance(NotADevice(), Device)
    assert not isinstance(object(), FakeEndpoint)


class _Flaky:
    """Fails ``fail`` opens, then works; counts closes (the template closes after each failure)."""

    name = "flaky"

    def __init__(self, fail: int):
        self.fail, self.opens, self.closes, self.is_open = fail, 0, 0, False

    def open(self):
        self.opens += 1
        if self.opens <= self.fail:
            raise DeviceNotFound("not yet", device=self.name)
        self.is_open = True

    def close(self):
        self.closes += 1
        self.is_open = False


def test_reconnect_template_counts_attempts_and_closes_between_them():
    from drivers.backoff import Backoff

    dev = _Flaky(fail=2)
    errors = []
    assert reconnect(dev, attempts=5, backoff=Backoff(initial_s=0.001, max_s=0.001),
                     on_error=errors.append) == 3
    assert dev.is_open and dev.opens == 3 and dev.closes == 3  # once before, once after each failure
    assert [type(e) for e in errors] == [DeviceNotFound, DeviceNotFound]


def test_reconnect_template_gives_up_with_the_last_error():
    from drivers.backoff import Backoff

    dev = _Flaky(fail=10)
    with pytest.raises(DeviceNotFound):
        reconnect(dev, attempts=3, backoff=Backoff(initial_s=0.001, max_s=0.001))
    assert dev.opens == 3 and not dev.is_open


def test_reconnect_template_unbounded_stops_on_the_stop_event():
    from drivers.backoff import Backoff

    dev = _Flaky(fail=10 ** 9)
    stop = threading.Event()
    errors: list[DeviceError] = []

    def on_error(exc):
        errors.append(exc)
        if len(errors) == 4:
            stop.set()

    with pytest.raises(DeviceNotFound):
        reconnect(dev, attempts=None, backoff=Backoff(initial_s=0.001, max_s=0.001), stop=stop, on_error=on_error)
    assert dev.opens == 4
    with pytest.raises(DeviceDisconnected, match="cancelled"):
        reconnect(dev, attempts=None, stop=stop)  # already stopped: no attempt at all
    assert dev.opens == 4


def test_the_controller_reports_its_line_faults_through_the_contract():
    from drivers.contract import FaultReporting

    fake = FakeController()
    fake.start()
    try:
        ctl = default_factory(_specs()["controller"], **fake.endpoint())
        assert isinstance(ctl, FaultReporting)
        with ctl:
            ctl.set_time_mode(100_000)
            ctl.fire()
            assert ctl.take_faults() == [] and ctl.counters["garbled"] == 0
    finally:
        fake.stop()
    assert not isinstance(object(), FaultReporting)
