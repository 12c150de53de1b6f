"""The loopback endpoints of the colour and depth camera fakes (docs/protocols/fake-endpoints.md):
the framing's error offsets, and a served camera that goes away and comes back as a device does."""

from __future__ import annotations

import pytest

from drivers import tagging, wire
from drivers.colour import ColourCamera
from drivers.colour.fake import FakeCaptureFactory
from drivers.colour.stream import CaptureServer
from drivers.depthcam import DepthCamera
from drivers.depthcam.fake import FakeDepthCamBackend
from drivers.depthcam.remote import BackendServer
from drivers.errors import DeviceDisconnected, DeviceError, DeviceNotFound, ProtocolError


def test_framing_round_trip_byte_by_byte():
    data = wire.pack({"op": "grab"}) + wire.pack({"ok": True, "shape": [1, 2, 3]}, b"\x00\x01\x02\x03\x04\x05")
    r = wire.MessageReader()
    got = [m for b in data for m in r.feed(bytes([b]))]
    assert got == [({"op": "grab"}, b""), ({"ok": True, "shape": [1, 2, 3]}, bytes(range(6)))]


def test_framing_errors_name_the_offset():
    first = wire.pack({"a": 1})
    with pytest.raises(ProtocolError) as e:
        wire.MessageReader().feed(first + b"XXXX" + bytes(8))
    assert e.value.offset == len(first)
    bad_json = wire.PREFIX.pack(wire.MAGIC, 3, 0) + b"{x}"
    with pytest.raises(ProtocolError, match="not JSON") as e:
        wire.MessageReader().feed(first + bad_json)
    assert e.value.offset == len(first) + wire.PREFIX.size
    with pytest.raises(ProtocolError, match="too large"):
        wire.MessageReader().feed(wire.PREFIX.pack(wire.MAGIC, 10, wire.MAX_PAYLOAD + 1))


@pytest.mark.parametrize("url", ["tcp://127.0.0.1", "udp://127.0.0.1:5", "tcp://:5", "tcp://h:5/x", "tcp://h:0"])
def test_bad_urls(url):
    with pytest.raises(ValueError, match="expected tcp://HOST:PORT"):
        wire.parse_url(url)


def test_served_colour_camera_unplugged_and_back():
    srv = CaptureServer(FakeCaptureFactory(rig=2)).start()
    try:
        cam = ColourCamera(**srv.endpoint(), timeout_s=2.0, name="c")
        cam.open()
        cam.arm()
        cam.trigger()
        assert tagging.decode_u8(cam.grab(timeout_s=2.0).image) == (0, 2)
        srv.stop()
        with pytest.raises(DeviceError):
            cam.trigger()
            cam.grab(timeout_s=2.0)
        with pytest.raises(DeviceNotFound, match="frame server"):
            cam.reconnect(attempts=1)
        srv.start()  # same port: the camera is back
        assert cam.reconnect(attempts=3) >= 1
        cam.trigger()
        index, rig = tagging.decode_u8(cam.grab(timeout_s=2.0).image)
        assert rig == 2 and index >= 1
        cam.close()
    finally:
        srv.stop()


def test_served_depth_camera_unplugged_and_back():
    srv = BackendServer(FakeDepthCamBackend()).start()
    try:
        cam = DepthCamera(**srv.endpoint(), trigger_mode="software", timeout_s=2.0)
        cam.open()
        cam.arm()
        cam.trigger()
        assert cam.grab(timeout_s=3.0).frame_id == 0
        srv.stop()
        with pytest.raises(DeviceDisconnected):
            cam.trigger()
        with pytest.raises(DeviceNotFound):
            cam.reconnect(attempts=1)
        srv.start()
        assert cam.reconnect(attempts=3) >= 1
        cam.trigger()
        assert cam.grab(timeout_s=3.0).frame_id == 1  # the same camera, its frame counter went on
        cam.close()
    finally:
        srv.stop()
