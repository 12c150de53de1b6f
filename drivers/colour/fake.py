"""A fake colour camera behind the narrow ``cv2.VideoCapture`` interface.

``FakeColourCapture`` implements ``isOpened, set, get, grab, retrieve, read,
release`` (plus ``getBackendName``) over fixture frames (a directory of PNGs,
read once with OpenCV) or ``source(index) -> RGB uint8 (480, 1280, 3)`` (the
simulator feeds it in the demo). Like OpenCV it hands out **BGR** frames. Each
served frame carries its trigger index (``drivers.tagging.encode_u8``).

This fake is not on a kernel endpoint: these machines have no V4L2 device, and
v4l2loopback is a kernel module we cannot load. In process it is the driver's
``capture_factory``; for another process ``drivers.colour.stream.CaptureServer``
serves it on a loopback socket (``docs/protocols/fake-endpoints.md``). The real
OpenCV path is still exercised by image-sequence fixtures opened with
``cv2.CAP_IMAGES`` (see ``fixtures/colour/``).

Regenerate the fixture: ``python -m drivers.colour.fake fixtures/colour``.
"""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers import tagging
from drivers.contract import InProcessFake
from drivers.colour.device import (PROP_AUTO_EXPOSURE, PROP_BUFFERSIZE, PROP_EXPOSURE, PROP_FOURCC,
                                   PROP_FRAME_HEIGHT, PROP_FRAME_WIDTH, PROP_GAIN, fourcc_code)

SHAPE = (480, 1280, 3)
Source = Callable[[int], np.ndarray]


@dataclass
class Faults:
    drop_after_frames: int | None = None  # after N frames grab()/read() return False and isOpened() is False
    stall_after_frames: int | None = None  # after N frames grab() blocks ...
    stall_s: float = 3600.0  # ... this long (or until release())
    corrupt: bool = False  # frames of the wrong shape
    slow_s: float = 0.0  # latency added to every grab()
    wrong_resolution: bool = False  # refuses to set the asked size (stays at 640x480)
    wrong_pixel_format: bool = False  # refuses to change its FourCC (stays at the factory's ``fourcc``)


def pattern_frame(index: int, rig: int = 0, shape: tuple[int, int, int] = SHAPE) -> np.ndarray:
    """A known RGB frame: eight vertical colour bars, a horizontal ramp in the blue channel of the
    bottom quarter that moves with ``index``, and the trigger tag in the top-left corner."""
    h, w, _ = shape
    bars = np.array([[255, 255, 255], [255, 255, 0], [0, 255, 255], [0, 255, 0],
                     [255, 0, 255], [255, 0, 0], [0, 0, 255], [16, 16, 16]], dtype=np.uint8)
    img = np.repeat(bars, w // 8, axis=0)[None, :, :].repeat(h, axis=0).copy()
    ramp = ((np.arange(w) + 7 * index) % 256).astype(np.uint8)
    img[3 * h // 4:, :, 2] = ramp[None, :]
    return tagging.encode_u8(img, index, rig)


class FakeColourCapture:
    """Stands in for ``cv2.VideoCapture``; shares the frame counter with its factory."""

    def __init__(self, source: Source | None = None, frames: list[np.ndarray] | None = None,
                 faults: Faults | None = None, *, fourcc: str = "YUYV", rig: int = 0,
                 counter: list[int] | None = None):
        if source is None and frames is None:
            source = pattern_frame
        self.source, self.frames = source, frames
        self.faults = faults or Faults()
        self.rig = rig
        self._counter = counter if counter is not None else [0]
        self._served = 0  # frames served by this capture (faults count these)
        self._open = True
        self._released = threading.Event()
        self._latched: np.ndarray | None = None
        self.props = {PROP_FRAME_WIDTH: 640.0, PROP_FRAME_HEIGHT: 480.0, PROP_FOURCC: float(fourcc_code(fourcc)),
                      PROP_AUTO_EXPOSURE: 3.0, PROP_EXPOSURE: 100.0, PROP_GAIN: 0.0, PROP_BUFFERSIZE: 4.0}
        self.set_calls: list[tuple[int, float]] = []

    # --- cv2.VideoCapture interface --------------------------------------------------------------
    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self._open

    def getBackendName(self) -> str:  # noqa: N802
        return "FAKE"

    def set(self, prop: int, value: float) -> bool:
        self.set_calls.append((prop, float(value)))
        if not self._open:
            return False
        if prop in (PROP_FRAME_WIDTH, PROP_FRAME_HEIGHT) and self.faults.wrong_resolution:
            return False
        if prop == PROP_FOURCC and self.faults.wrong_pixel_format:
            return False
        if prop not in self.props:
            return False
        self.props[prop] = float(value)
        return True

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0) if self._open else 0.0

    def grab(self) -> bool:
        f = self.faults
        if not self._open:
            return False
        if f.slow_s:
            self._released.wait(f.slow_s)
        if f.drop_after_frames is not None and self._served >= f.drop_after_frames:
            self._open = False
            return False
        if f.stall_after_frames is not None and self._served >= f.stall_after_frames:
            if not self._released.wait(f.stall_s):
                f.stall_after_frames = None  # the stall is over
            if not self._open:
                return False
        index = self._counter[0]
        self._latched = self._frame(index)
        self._counter[0] += 1
        self._served += 1
        return True

    def retrieve(self, image=None, flag: int = 0):
        if self._latched is None:
            return False, None
        img, self._latched = self._latched, None
        return True, img

    def read(self, image=None):
        if not self.grab():
            return False, None
        return self.retrieve()

    def release(self) -> None:
        self._open = False
        self._released.set()

    # --- frames ----------------------------------------------------------------------------------
    def _frame(self, index: int) -> np.ndarray:
        if self.frames is not None:
            rgb = self.frames[index % len(self.frames)].copy()
        else:
            rgb = np.array(self.source(index), dtype=np.uint8, copy=True)
        rgb = tagging.encode_u8(rgb, index, self.rig)
        h, w = int(self.props[PROP_FRAME_HEIGHT]), int(self.props[PROP_FRAME_WIDTH])
        if rgb.shape[:2] != (h, w):
            # A camera streams at the size it is set to: crop/pad the scene to it.
            out = np.zeros((h, w, 3), dtype=np.uint8)
            hh, ww = min(h, rgb.shape[0]), min(w, rgb.shape[1])
            out[:hh, :ww] = rgb[:hh, :ww]
            rgb = out
        if self.faults.corrupt:
            rgb = rgb[:, :-1]
        return np.ascontiguousarray(rgb[..., ::-1])  # BGR, like OpenCV


def load_png_frames(directory: str | Path) -> list[np.ndarray]:
    import cv2

    paths = sorted(Path(directory).glob("*.png"))
    if not paths:
        raise FileNotFoundError(f"no PNG frames in {directory}")
    out = []
    for p in paths:
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{p}: not a readable PNG")
        out.append(np.ascontiguousarray(bgr[..., ::-1]))
    return out


class FakeCaptureFactory(InProcessFake):
    """``capture_factory`` for :class:`drivers.colour.ColourCamera`: each open makes a new
    :class:`FakeColourCapture` with the current ``faults`` (change them between reconnects); the
    trigger index keeps counting across reconnects. ``last`` is the capture opened most recently."""

    def __init__(self, source: Source | None = None, fixture_dir: str | Path | None = None,
                 faults: Faults | None = None, *, fourcc: str = "YUYV", rig: int = 0, fail_opens: int = 0):
        self.source = source
        self.frames = load_png_frames(fixture_dir) if fixture_dir is not None else None
        self.faults = faults or Faults()
        self.fourcc, self.rig = fourcc, rig
        self.counter = [0]
        self.opens: list[FakeColourCapture] = []
        self.fail_opens = fail_opens  # the next N opens fail (device not there yet)

    # In process (``InProcessFake``); ``drivers.colour.stream.CaptureServer`` serves it on a socket.
    def endpoint(self) -> dict[str, object]:
        """``ColourCamera`` keyword arguments that put this fake behind it (in process)."""
        return {"capture_factory": self}

    @property
    def last(self) -> FakeColourCapture | None:
        return self.opens[-1] if self.opens else None

    def __call__(self, device, api: int) -> FakeColourCapture:
        cap = FakeColourCapture(self.source, self.frames, self.faults, fourcc=self.fourcc, rig=self.rig,
                                counter=self.counter)
        if self.fail_opens > 0:
            self.fail_opens -= 1
            cap._open = False
        self.opens.append(cap)
        return cap


def write_fixture(directory: str | Path, n: int = 3) -> Path:
    """The recorded fixture: ``frames/0000.png`` … with ``truth.json`` (trigger index per frame)."""
    import cv2

    d = Path(directory)
    (d / "frames").mkdir(parents=True, exist_ok=True)
    truth = {"pattern": "drivers.colour.fake.pattern_frame(index)", "shape": list(SHAPE), "frames": []}
    for i in range(n):
        rgb = pattern_frame(i)
        name = f"frames/{i:04d}.png"
        if not cv2.imwrite(str(d / name), np.ascontiguousarray(rgb[..., ::-1])):
            raise OSError(f"could not write {d / name}")
        truth["frames"].append({"file": name, "index": i, "pixel_0_640_rgb": rgb[240, 640].tolist(),
                                "sum": int(rgb.astype(np.int64).sum())})
    (d / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
    return d


if __name__ == "__main__":
    out = write_fixture(sys.argv[1] if len(sys.argv) > 1 else "fixtures/colour")
    print(f"wrote {out}", file=sys.stderr)
