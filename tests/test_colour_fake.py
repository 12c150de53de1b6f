"""FakeColourCapture itself: the narrow cv2.VideoCapture interface, fixture frames, faults."""

import threading

import numpy as np
import pytest

from drivers import tagging
from drivers.colour import ColourCamera
from drivers.colour.fake import FakeCaptureFactory, FakeColourCapture, Faults, pattern_frame
from drivers.errors import DeviceDisconnected, DeviceNotFound


def test_capture_interface_serves_bgr_with_tag():
    cap = FakeColourCapture()
    cap.set(3, 1280)
    cap.set(4, 480)
    ok, bgr = cap.read()
    assert ok and bgr.shape == (480, 1280, 3)
    assert np.array_equal(bgr[..., ::-1], pattern_frame(0))
    assert cap.grab() and tagging.decode_u8(cap.retrieve()[1]) == (1, 0)
    assert cap.retrieve() == (False, None)  # nothing latched
    cap.release()
    assert not cap.isOpened() and cap.read() == (False, None)


def test_fixture_directory_frames(root):
    fac = FakeCaptureFactory(fixture_dir=root / "fixtures/colour/frames")
    with ColourCamera(0, timeout_s=5, capture_factory=fac) as cam:
        frames = [cam.grab() for _ in range(4)]
    # three recorded frames, served in a loop, each stamped with the serve (trigger) index
    assert [tagging.decode_u8(f.image)[0] for f in frames] == [0, 1, 2, 3]
    assert np.array_equal(frames[1].image, pattern_frame(1))
    assert np.array_equal(frames[3].image, tagging.encode_u8(pattern_frame(0), 3))


def test_release_unblocks_a_stalled_grab():
    cap = FakeColourCapture(faults=Faults(stall_after_frames=0))
    result = []
    t = threading.Thread(target=lambda: result.append(cap.grab()), daemon=True)
    t.start()
    cap.release()
    t.join(5)
    assert not t.is_alive() and result == [False]


def test_real_v4l2_path_reports_not_found():
    # No /dev/video* on these machines: real OpenCV V4L2 must fail cleanly, not hang.
    with pytest.raises(DeviceNotFound, match="V4L2"):
        ColourCamera("/dev/video97").open()


def test_capture_backend_exception_becomes_a_device_error():
    class Exploding(FakeColourCapture):
        def grab(self):
            raise RuntimeError("VIDIOC_DQBUF: No such device")

    with ColourCamera(0, timeout_s=5, capture_factory=lambda dev, api: Exploding()) as cam:
        with pytest.raises(DeviceDisconnected, match="VIDIOC_DQBUF"):
            cam.grab()
