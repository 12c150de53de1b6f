"""O3D201 faults: every one ends in a typed error, quickly, and the driver recovers."""

import time

import pytest

from drivers import tagging
from drivers.errors import DeviceDisconnected, DeviceError, DeviceNotFound, DeviceRefused, DeviceTimeout, ProtocolError
from drivers.o3d201 import O3D201Camera
from drivers.o3d201 import protocol as p
from drivers.o3d201.fake import NAN_PIXEL, TRUNCATE_AT, FakeO3D201, Faults


@pytest.fixture
def fake():
    f = FakeO3D201().start()
    yield f
    f.stop()


def _cam(fake, timeout_s=1.0):
    c = O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, timeout_s=timeout_s, heartbeat_s=0,
                     name="rig1.tof")
    c.open()
    c.configure(trigger_mode="software")
    c.arm()
    return c


def _shot(cam, timeout_s=1.0):
    cam.trigger()
    return cam.grab(timeout_s)


def test_drop_mid_image_then_reconnect(fake):
    fake.faults.drop_after_frames = 2
    cam = _cam(fake)
    try:
        assert [tagging.decode_tof(_shot(cam).amplitude)[0] for _ in range(2)] == [0, 1]
        with pytest.raises(DeviceDisconnected):
            _shot(cam)
        cam.reconnect()
        assert fake.trigger_mode == 4  # settings re-applied after reconnect
        assert tagging.decode_tof(_shot(cam).amplitude)[0] == 3  # trigger 2 was lost with the link
    finally:
        cam.close()


def test_stall_past_timeout_is_device_timeout_and_fast(fake):
    fake.faults.stall_after_frames = 1
    fake.faults.stall_s = 5.0
    cam = _cam(fake)
    try:
        _shot(cam)
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout):
            _shot(cam, timeout_s=0.2)
        assert time.monotonic() - t0 < 1.5
        # the stalled (late) frame is discarded with the channel; the next trigger comes through
        assert tagging.decode_tof(_shot(cam).amplitude)[0] == 2
    finally:
        cam.close()


def test_truncated_header(fake):
    cam = _cam(fake)
    try:
        _shot(cam)
        fake.faults.truncate_header = True
        with pytest.raises(ProtocolError) as ei:
            _shot(cam)
        assert "truncated header" in str(ei.value)
        assert ei.value.offset == 2 * p.BLOCK_BYTES + TRUNCATE_AT  # second frame's distance block on this link
    finally:
        cam.close()


def test_wrong_image_size(fake):
    fake.faults.wrong_size = True
    cam = _cam(fake)
    try:
        with pytest.raises(ProtocolError) as ei:
            _shot(cam)
        assert "data size" in str(ei.value) and ei.value.offset == 0
        assert tagging.decode_tof(_shot(cam).amplitude)[0] == 1  # next grab reopens the channel
    finally:
        cam.close()


def test_nan_pixels(fake):
    fake.faults.nan_pixels = True
    cam = _cam(fake)
    try:
        with pytest.raises(ProtocolError) as ei:
            _shot(cam)
        r, c = NAN_PIXEL
        assert ei.value.offset == p.HEADER_BYTES + 4 * (r * 64 + c)
        assert f"row {r}, col {c}" in str(ei.value)
    finally:
        cam.close()


def test_corrupt_byte_in_header(fake):
    fake.faults.corrupt_byte_at = 9  # inside the image-type float
    cam = _cam(fake)
    try:
        with pytest.raises(ProtocolError) as ei:
            _shot(cam)
        assert 8 <= ei.value.offset <= 12
    finally:
        cam.close()


@pytest.mark.parametrize("method", ["MDAXMLTriggerImage", "MDAXMLSetFrontendData", "MDAXMLConnectCP"])
def test_refused_command(fake, method):
    fake.faults.refuse = {method}
    cam = O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, timeout_s=1.0, heartbeat_s=0)
    try:
        with pytest.raises(DeviceRefused) as ei:
            cam.open()
            cam.configure(trigger_mode="software")
            cam.trigger()
        assert ei.value.code == p.ERR_REFUSED and method in str(ei.value)
    finally:
        cam.close()


def test_slow_replies_beyond_timeout(fake):
    cam = _cam(fake, timeout_s=0.2)
    try:
        fake.faults.slow_s = 0.5
        with pytest.raises(DeviceTimeout):
            cam.trigger()
    finally:
        fake.faults.slow_s = 0.0
        cam.close()


def test_camera_away_and_back(fake):
    cam = _cam(fake)
    try:
        _shot(cam)
        fake.stop()
        with pytest.raises(DeviceError):
            _shot(cam)
        with pytest.raises(DeviceNotFound):
            O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, timeout_s=0.5, heartbeat_s=0).open()
        fake.start()  # same ports
        cam.reconnect()
        assert tagging.decode_tof(_shot(cam).amplitude)[0] == 1  # the fake's trigger count survived
    finally:
        cam.close()


def test_reconnect_gives_up_with_last_error(fake):
    cam = _cam(fake)
    cam.reconnect_attempts = 2
    fake.stop()
    t0 = time.monotonic()
    with pytest.raises(DeviceNotFound):
        cam.reconnect()
    assert time.monotonic() - t0 < 3
    cam.close()


def test_nothing_listening_is_device_not_found():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(DeviceNotFound):
        O3D201Camera("127.0.0.1", port, port, timeout_s=0.5, heartbeat_s=0).open()


def test_faults_dataclass_defaults_are_off():
    f = Faults()
    assert f.drop_after_frames is None and not f.refuse and not f.nan_pixels and f.slow_s == 0


def test_garbage_on_the_image_channel_drops_only_that_client(fake):
    import socket

    cam = _cam(fake)
    try:
        with socket.create_connection(("127.0.0.1", fake.data_port), timeout=5) as s:
            s.sendall(b"D\x00\xffZZ?")
            s.settimeout(5)
            assert s.recv(100) == b""  # the fake hung up on the nonsense, sending no image
        assert tagging.decode_tof(_shot(cam).amplitude)[0] == 0  # the real client is unaffected
    finally:
        cam.close()
