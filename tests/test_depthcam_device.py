"""The real DepthCamera driver against the fake pyusb backend (through usb.core.find(backend=...))."""

import threading

import numpy as np
import pytest
import usb.core

from drivers import tagging
from drivers.backoff import Backoff
from drivers.depthcam import DepthCamera, levels_to_mm
from drivers.depthcam import protocol as P
from drivers.depthcam.fake import DEPTH_SHAPE, FakeDepthCamBackend, Faults, planes_source, planes_truth_mm
from drivers.errors import DeviceDisconnected, DeviceNotFound, DeviceRefused, DeviceTimeout, ProtocolError

FAST = Backoff(initial_s=0.01, max_s=0.02)


def test_pyusb_enumerates_the_fake_and_print_does_not_hang():
    be = FakeDepthCamBackend(serial="SN-42")
    dev = usb.core.find(idVendor=0x04B4, idProduct=0x1003, backend=be)
    assert dev is not None
    assert (dev.manufacturer, dev.product, dev.serial_number) == ("Percipio (simulated)", "FM810-HD (simulated)",
                                                                  "SN-42")
    assert usb.core.find(idVendor=0x04B4, idProduct=0x9999, backend=be) is None
    out: list[str] = []
    t = threading.Thread(target=lambda: out.append(str(dev)), daemon=True)
    t.start()
    t.join(10)
    assert not t.is_alive(), "print(dev) hangs"
    text = out[0]
    assert "04b4:1003" in text and "0x81 IN" in text and "Bulk" in text and "SN-42" in text
    assert text.count("INTERFACE 0") == 1  # exactly one alternate setting enumerated


def test_identity_through_control_transfers():
    be = FakeDepthCamBackend(serial="SN-7", firmware=(2, 0, 9))
    with DepthCamera(backend=be, serial="SN-7", timeout_s=5) as cam:
        ident = cam.identity()
    assert (ident.kind, ident.model, ident.serial, ident.firmware) == ("depthcam", "FM810-HD (simulated)", "SN-7",
                                                                        "2.0.9")
    assert ident.extra["rgb_shape"] == [960, 1280, 3] and ident.extra["depth_shape"] == [235, 237]
    assert ("GET_INFO", 0) in be.control_log


def test_serial_mismatch_and_absent_device_are_not_found():
    be = FakeDepthCamBackend(serial="SN-1")
    with pytest.raises(DeviceNotFound, match="04b4:1003 serial SN-2.*udev"):
        DepthCamera(backend=be, serial="SN-2").open()
    with pytest.raises(DeviceNotFound, match="04b4:2222"):
        DepthCamera(pid=0x2222, backend=be).open()


def test_frames_match_truth_with_default_mapping_and_trigger_index():
    be = FakeDepthCamBackend(source=planes_source(650.0, 750.0))
    truth = planes_truth_mm(650.0, 750.0)
    with DepthCamera(backend=be, timeout_s=5) as cam:
        cam.arm()
        for i in range(3):
            f = cam.grab()
            assert f.frame_id == i
            assert tagging.decode_u8(f.rgb) == (i, 0)
            assert f.rgb.shape == (960, 1280, 3) and f.levels.shape == DEPTH_SHAPE
            assert f.depth_mm.dtype == np.float32
            assert np.array_equal(np.isnan(f.depth_mm), np.isnan(truth))
            np.testing.assert_allclose(f.depth_mm[~np.isnan(truth)], truth[~np.isnan(truth)], atol=0.4)
            assert tuple(f.rgb[500, 100]) == (60, 150, 50)  # scene content below the tag
            assert f.t_host_ns > 0 and f.t_device_us >= 0


def test_non_default_calibrated_mapping():
    # A camera whose levels mean 550 mm + 1.25 mm per level (a calibration, not the datasheet constant).
    be = FakeDepthCamBackend(source=planes_source(620.0, 790.0, offset_mm=550.0, mm_per_level=1.25))
    truth = planes_truth_mm(620.0, 790.0)
    ok = ~np.isnan(truth)
    with DepthCamera(backend=be, depth_offset_mm=550.0, depth_mm_per_level=1.25, timeout_s=5) as cam:
        f = cam.grab()
        np.testing.assert_allclose(f.depth_mm[ok], truth[ok], atol=0.63)
        # The same levels through the default mapping are a different depth: the mapping is really applied.
        assert np.all(np.abs(levels_to_mm(f.levels, 600.0, 0.78125)[ok] - truth[ok]) > 5)
        cam.configure(depth_offset_mm=600.0, depth_mm_per_level=0.78125)
        g = cam.grab()
        np.testing.assert_allclose(g.depth_mm[ok], 600.0 + 0.78125 * g.levels[ok].astype(np.float64), rtol=1e-6)
    with pytest.raises(ValueError, match="mm_per_level"):
        DepthCamera(backend=be, depth_mm_per_level=0)


def test_software_and_hardware_trigger_modes():
    be = FakeDepthCamBackend()
    with DepthCamera(backend=be, trigger_mode="software", timeout_s=0.2) as cam:
        cam.arm()
        with pytest.raises(DeviceTimeout):
            cam.grab()  # no trigger, no frame
        cam.trigger()
        f = cam.grab(2.0)
        assert f.frame_id == 0 and tagging.decode_u8(f.rgb) == (0, 0)
        cam.configure(trigger_mode="hardware")
        with pytest.raises(DeviceRefused, match="software"):
            cam.trigger()
        assert ("START_STREAM", P.MODE_HARDWARE) in be.control_log
        threading.Timer(0.05, be.fire).start()  # an edge on the trigger input from another thread
        g = cam.grab(5.0)
        assert g.frame_id == 1 and tagging.decode_u8(g.rgb) == (1, 0)


def test_bad_crc_is_a_protocol_error_then_stream_recovers():
    be = FakeDepthCamBackend(faults=Faults(bad_crc_at_frame=1))
    with DepthCamera(backend=be, timeout_s=5) as cam:
        assert cam.grab().frame_id == 0
        with pytest.raises(ProtocolError, match="payload CRC mismatch in rgb frame 1"):
            cam.grab()
        f = cam.grab()  # the depth half of pair 1 has no partner: the next full pair is 2
        assert f.frame_id == 2 and tagging.decode_u8(f.rgb) == (2, 0)
        assert cam.protocol_errors == 1 and cam.unpaired == 1


def test_corrupt_byte_reports_offset():
    be = FakeDepthCamBackend(faults=Faults(corrupt_byte_at=0))
    with DepthCamera(backend=be, timeout_s=5) as cam:
        with pytest.raises(ProtocolError, match="bad frame magic.*at byte 0"):
            cam.grab()
        assert cam.grab().frame_id == 1


def test_stall_is_a_timeout_and_nothing_hangs():
    be = FakeDepthCamBackend(faults=Faults(stall_after_frames=1))
    with DepthCamera(backend=be, timeout_s=0.2) as cam:
        cam.grab(5.0)  # generous where a frame is expected: the CI machine is loaded
        with pytest.raises(DeviceTimeout, match="0.2 s"):
            cam.grab()
        with pytest.raises(DeviceTimeout):
            cam.grab(0.05)


def test_stall_with_duration_recovers():
    be = FakeDepthCamBackend(faults=Faults(stall_after_frames=0, stall_s=0.3))
    with DepthCamera(backend=be) as cam:
        with pytest.raises(DeviceTimeout):
            cam.grab(0.05)
        assert cam.grab(5.0).frame_id == 0


def test_unplug_is_disconnected_then_reconnect():
    be = FakeDepthCamBackend(faults=Faults(drop_after_frames=2))
    cam = DepthCamera(backend=be, timeout_s=5)
    cam.open()
    cam.arm()
    assert [cam.grab().frame_id for _ in range(2)] == [0, 1]
    with pytest.raises(DeviceDisconnected, match="gone"):
        cam.grab()
    with pytest.raises(DeviceNotFound):
        cam.reconnect(attempts=2, backoff=FAST)  # still unplugged
    be.replug()
    cam.reconnect(attempts=3, backoff=FAST)
    f = cam.grab()
    assert f.frame_id == 2 and tagging.decode_u8(f.rgb) == (2, 0)
    cam.close()
    cam.close()  # idempotent
    assert be.control_log[-1] == ("STOP_STREAM", 0)


def test_unplug_while_waiting_in_a_read():
    be = FakeDepthCamBackend()
    with DepthCamera(backend=be, trigger_mode="software") as cam:
        cam.arm()
        threading.Timer(0.05, be.unplug).start()
        with pytest.raises(DeviceDisconnected):
            cam.grab(5.0)


def test_refused_requests():
    with pytest.raises(DeviceRefused, match="GET_INFO|open"):
        DepthCamera(backend=FakeDepthCamBackend(faults=Faults(refuse={"GET_INFO"}))).open()
    be = FakeDepthCamBackend(faults=Faults(refuse={"START_STREAM"}))
    with DepthCamera(backend=be) as cam:
        with pytest.raises(DeviceRefused, match="START_STREAM"):
            cam.arm()


def test_slow_camera_still_within_timeout():
    be = FakeDepthCamBackend(faults=Faults(slow_s=0.02))
    with DepthCamera(backend=be, timeout_s=5) as cam:
        assert cam.grab().frame_id == 0
    be2 = FakeDepthCamBackend(faults=Faults(slow_s=30.0))
    with DepthCamera(backend=be2) as cam:
        with pytest.raises(DeviceTimeout):
            cam.grab(0.1)


def test_not_open_is_a_device_error():
    with pytest.raises(DeviceDisconnected, match="not open"):
        DepthCamera(backend=FakeDepthCamBackend()).grab(0.1)
