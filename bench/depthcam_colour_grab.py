"""Grab rate of the depth camera and colour camera drivers against their fakes (prints figures)."""

import time

from drivers.colour import ColourCamera
from drivers.colour.fake import FakeCaptureFactory
from drivers.depthcam import DepthCamera
from drivers.depthcam.fake import FakeDepthCamBackend


def main() -> None:
    with DepthCamera(backend=FakeDepthCamBackend()) as cam:
        cam.grab()
        n, t = 40, time.perf_counter()
        for _ in range(n):
            cam.grab()
        print(f"depthcam driver vs fake pyusb backend: {(time.perf_counter() - t) / n * 1000:.1f} ms per "
              f"RGB 1280x960 + depth 237x235 pair")
    with ColourCamera(0, capture_factory=FakeCaptureFactory()) as cam:
        cam.grab()
        n, t = 200, time.perf_counter()
        for _ in range(n):
            cam.grab()
        print(f"colour driver vs FakeColourCapture: {(time.perf_counter() - t) / n * 1000:.2f} ms per frame")
    with ColourCamera("fixtures/colour/frames/%04d.png") as cam:
        n, t = 3, time.perf_counter()
        for _ in range(n):
            cam.grab()
        print(f"colour driver on CAP_IMAGES PNGs: {(time.perf_counter() - t) / n * 1000:.1f} ms per frame")


if __name__ == "__main__":
    main()
