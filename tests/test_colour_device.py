"""ColourCamera against FakeColourCapture (the cv2.VideoCapture interface) and real OpenCV CAP_IMAGES."""

import json
import threading

import cv2
import numpy as np
import pytest

from drivers import tagging
from drivers.backoff import Backoff
from drivers.colour import ColourCamera
from drivers.colour.device import PROP_AUTO_EXPOSURE, PROP_EXPOSURE, PROP_GAIN, V4L2_EXPOSURE_MANUAL, fourcc_text
from drivers.colour.fake import FakeCaptureFactory, Faults, pattern_frame
from drivers.errors import DeviceDisconnected, DeviceNotFound, DeviceRefused, DeviceTimeout, ProtocolError

FAST = Backoff(initial_s=0.01, max_s=0.02)


def _scene(index: int) -> np.ndarray:
    rng = np.random.default_rng(index)
    return rng.integers(0, 256, (480, 1280, 3), dtype=np.uint8)


def test_frames_rgb_and_trigger_index_match_truth():
    fac = FakeCaptureFactory(source=_scene, rig=3)
    with ColourCamera("/dev/video0", timeout_s=5.0, capture_factory=fac, name="rig3.colour") as cam:
        cam.arm()
        for i in range(3):
            cam.trigger()
            f = cam.grab()
            assert f.image.dtype == np.uint8 and f.image.shape == (480, 1280, 3)
            assert f.seq == i and tagging.decode_u8(f.image) == (i, 3)
            truth = tagging.encode_u8(_scene(i), i, 3)
            assert np.array_equal(f.image, truth)  # RGB, not the BGR OpenCV hands over
        ident = cam.identity()
    assert ident.kind == "colour" and ident.model == "OpenCV FAKE" and ident.extra["width"] == 1280


def test_open_sets_format_size_and_manual_exposure():
    fac = FakeCaptureFactory()
    with ColourCamera(0, exposure_us=2500, capture_factory=fac) as cam:
        cap = fac.last
        assert fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)) == "YUYV"
        assert cap.get(PROP_AUTO_EXPOSURE) == V4L2_EXPOSURE_MANUAL
        assert cap.get(PROP_EXPOSURE) == 25  # V4L2 exposure_absolute counts 100 µs
        cam.configure(exposure_us=800, gain=4.0)
        assert cap.get(PROP_EXPOSURE) == 8 and cap.get(PROP_GAIN) == 4.0
        assert cam.identity().extra["exposure_readback"] == 800
        with pytest.raises(ValueError, match="exposure_us"):
            cam.configure(exposure_us=0)


def test_wrong_resolution_and_pixel_format_are_refused():
    fac = FakeCaptureFactory(faults=Faults(wrong_resolution=True))
    with pytest.raises(DeviceRefused, match="asked 1280x480, camera gives 640x480"):
        ColourCamera(0, capture_factory=fac).open()
    assert not fac.last.isOpened()  # released on failure
    with pytest.raises(DeviceRefused, match="pixel format: asked YUYV, camera gives MJPG"):
        ColourCamera(0, capture_factory=FakeCaptureFactory(fourcc="MJPG",
                                                           faults=Faults(wrong_pixel_format=True))).open()
    with pytest.raises(ValueError, match="FourCC"):
        ColourCamera(0, pixel_format="YUV")


def test_not_found():
    with pytest.raises(DeviceNotFound, match="video"):
        ColourCamera(0, capture_factory=FakeCaptureFactory(fail_opens=1)).open()


def test_stall_is_a_timeout_and_close_does_not_hang():
    fac = FakeCaptureFactory(faults=Faults(stall_after_frames=1))
    cam = ColourCamera(0, timeout_s=0.1, capture_factory=fac).open()
    assert cam.grab(5.0).seq == 0  # generous where a frame is expected: the CI machine is loaded
    with pytest.raises(DeviceTimeout, match="0.1 s"):
        cam.grab()
    with pytest.raises(DeviceTimeout, match="still blocked"):
        cam.grab(0.05)
    done = threading.Event()
    threading.Thread(target=lambda: (cam.close(), done.set()), daemon=True).start()
    assert done.wait(5), "close() hangs on a stalled capture"


def test_drop_is_disconnected_then_reconnect_continues_counting():
    fac = FakeCaptureFactory(faults=Faults(drop_after_frames=2))
    cam = ColourCamera("/dev/video2", timeout_s=5.0, capture_factory=fac).open()
    cam.arm()
    assert [tagging.decode_u8(cam.grab().image)[0] for _ in range(2)] == [0, 1]
    with pytest.raises(DeviceDisconnected, match="no frame"):
        cam.grab()
    fac.faults = Faults()
    fac.fail_opens = 1  # first attempt: not back yet
    cam.reconnect(attempts=3, backoff=FAST)
    f = cam.grab()
    assert tagging.decode_u8(f.image)[0] == 2 and f.seq == 2
    assert len(fac.opens) == 3
    cam.close()
    cam.close()


def test_reconnect_gives_up_with_last_error():
    fac = FakeCaptureFactory(fail_opens=10)
    cam = ColourCamera(0, capture_factory=fac)
    with pytest.raises(DeviceNotFound):
        cam.reconnect(attempts=2, backoff=FAST)
    assert len(fac.opens) == 2


def test_corrupt_frame_is_a_protocol_error():
    with ColourCamera(0, timeout_s=5, capture_factory=FakeCaptureFactory(faults=Faults(corrupt=True))) as cam:
        with pytest.raises(ProtocolError, match=r"shape \(480, 1279, 3\), expected \(480, 1280, 3\)"):
            cam.grab()


def test_slow_camera_within_and_beyond_timeout():
    with ColourCamera(0, capture_factory=FakeCaptureFactory(faults=Faults(slow_s=0.02))) as cam:
        assert cam.grab(2.0).seq == 0
    with ColourCamera(0, capture_factory=FakeCaptureFactory(faults=Faults(slow_s=30))) as cam:
        with pytest.raises(DeviceTimeout):
            cam.grab(0.05)


# --- real OpenCV on recorded PNG sequences ---------------------------------------------------------

def test_cap_images_fixture_with_real_opencv(root):
    d = root / "fixtures/colour"
    truth = json.loads((d / "truth.json").read_text())
    with ColourCamera(str(d / "frames/%04d.png"), timeout_s=5) as cam:
        assert cam.identity().model == "OpenCV CV_IMAGES"
        for rec in truth["frames"]:
            f = cam.grab()
            assert tagging.decode_u8(f.image) == (rec["index"], 0)
            assert f.image[240, 640].tolist() == rec["pixel_0_640_rgb"]
            assert int(f.image.astype(np.int64).sum()) == rec["sum"]
            assert np.array_equal(f.image, pattern_frame(rec["index"]))
        with pytest.raises(DeviceDisconnected, match="end of the image sequence"):
            cam.grab()


def test_cap_images_wrong_resolution_refused(tmp_path):
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"{i:04d}.png"), np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(DeviceRefused, match="asked 1280x480, camera gives 640x480"):
        ColourCamera(str(tmp_path / "%04d.png")).open()


def test_cap_images_16_bit_is_a_protocol_error(tmp_path):
    cv2.imwrite(str(tmp_path / "0000.png"), np.full((480, 1280, 3), 40000, np.uint16))
    with ColourCamera(str(tmp_path / "%04d.png"), timeout_s=5) as cam:
        with pytest.raises(ProtocolError, match="dtype uint16"):
            cam.grab()


def test_cap_images_missing_sequence_not_found(tmp_path):
    with pytest.raises(DeviceNotFound, match="image sequence"):
        ColourCamera(str(tmp_path / "%04d.png")).open()


def test_devices_list_keeps_opencv_warnings_out(cli, tmp_path):
    cfg = tmp_path / "t.toml"
    cfg.write_text('[controller]\nport = "/nonexistent/tty"\n[[rigs]]\nheight_cm = 35\n'
                   '[rigs.colour]\ndevice = "/dev/video99"\n[rigs.tof]\nhost = "127.0.0.1"\nxmlrpc_port = 9\n')
    r = cli("devices", "list", "--config", str(cfg), "--timeout", "0.5")
    assert r.returncode == 1
    assert "rig0.colour" in r.stdout and "cannot open '/dev/video99'" in r.stdout  # our message, on the row
    assert "WARN" not in r.stderr and "VIDEOIO" not in r.stderr, r.stderr
