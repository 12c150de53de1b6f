"""Render the two-layer calibration board as a rig's colour and ToF cameras see it.

A small dedicated rasteriser (the board is planes and axis-aligned squares):

- colour: each square projects (eqs. 1-2) to an axis-aligned rectangle whose
  exact per-pixel area coverage is the product of two 1-D overlaps, so edges
  are anti-aliased exactly and centroids are sub-pixel true; then flash
  fall-off with depth, vignetting, exposure jitter, a slight Gaussian blur
  and additive pixel noise.
- ToF: the same exact coverage through eqs. 7-8 for the front tiles, the
  back-layer squares and the back board; amplitude ~ reflectivity / distance^2 with vignetting,
  distance = amplitude-weighted mix of the depths in the pixel (mixed pixels
  at tile edges, like a PMD sensor), mapped through the inverse z'->Z line,
  PMD-like noise growing with distance and falling with amplitude, and pixels
  below ``tof_min_amplitude`` reported invalid (distance -1.0).

World frame: the colour camera of shot 0; shot i is taken after the trolley
moved ``s*i`` along X.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from calibration.board import BoardGeometry
from calibration.models import COLOUR_HEIGHT, COLOUR_WIDTH, TOF_ROWS, TOF_WIDTH
from rigd.sim.params import CameraParams

INVALID_DISTANCE_M = -1.0  # what the board renderer writes for a low-amplitude ToF pixel

# linear reflectances (colour RGB, ToF near-infrared)
BACK_RGB = np.array([0.78, 0.78, 0.75])
BACK_SQUARE_RGB = np.array([0.14, 0.22, 0.62])
FRONT_RGB = np.array([0.74, 0.15, 0.12])
IR_BACK, IR_BACK_SQUARE, IR_FRONT = 0.70, 0.06, 0.80
TOF_AMP_AT_1M = 1500.0  # amplitude of a white (reflectance 1) target at 1 m, image centre


@dataclass
class BoardShot:
    colour: np.ndarray  # (480, 1280, 3) uint8 RGB
    tof_distance: np.ndarray  # (50, 64) float32, metres, -1 invalid
    tof_amplitude: np.ndarray  # (50, 64) float32
    truth: dict = field(default_factory=dict)  # square centres per camera, see square_truth()


def flash_gain(z_cm: float) -> float:
    """Colour brightness of a white target at z: flash fall-off, exposure set for ~75 cm, clipped."""
    return float(min(1.15, 0.95 * (75.0 / z_cm) ** 0.8))


def _coverage_1d(lo: float, hi: float, n: int) -> tuple[int, np.ndarray]:
    """Exact overlap of [lo, hi] with pixel cells [c-0.5, c+0.5]; returns (first index, weights)."""
    c0 = max(int(np.floor(lo + 0.5)), 0)
    c1 = min(int(np.floor(hi + 0.5)), n - 1)
    if c1 < c0:
        return 0, np.zeros(0)
    c = np.arange(c0, c1 + 1, dtype=float)
    return c0, np.clip(np.minimum(hi, c + 0.5) - np.maximum(lo, c - 0.5), 0.0, 1.0)


def _paint_square(img: np.ndarray, x1: float, x2: float, y1: float, y2: float, rgb: np.ndarray) -> None:
    h, w = img.shape[:2]
    cx0, wx = _coverage_1d(x1, x2, w)
    cy0, wy = _coverage_1d(y1, y2, h)
    if wx.size == 0 or wy.size == 0:
        return
    cov = np.outer(wy, wx).astype(np.float32)[..., None]
    win = img[cy0:cy0 + wy.size, cx0:cx0 + wx.size]
    win *= 1.0 - cov
    win += cov * rgb


@lru_cache(maxsize=8)
def _vignette(h: int, w: int, strength: float, ym: float | None = None) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ym = (h - 1) / 2.0 if ym is None else ym
    r2 = ((xx - (w - 1) / 2.0) / (w / 2.0)) ** 2 + ((yy - ym) / (h / 2.0)) ** 2
    out = (1.0 - strength * r2 / 2.0).astype(np.float32)
    out.setflags(write=False)
    return out


def render_colour(cam: CameraParams, board: BoardGeometry, z_cm: float, shift_cm: float,
                  centre_cm: tuple[float, float], rng: np.random.Generator, noise: bool = True,
                  coverage_out: dict | None = None) -> np.ndarray:
    """Colour image (RGB uint8) of the board with its front layer at ``z_cm``."""
    import cv2

    model = cam.colour_model()
    h, w = COLOUR_HEIGHT, COLOUR_WIDTH
    zb = board.layer_z(z_cm, "back")
    gb, gf = flash_gain(zb), flash_gain(z_cm)
    img = np.empty((h, w, 3), np.float32)
    img[:] = BACK_RGB * gb
    layers = {}
    for layer, zl, rgb, gain in (("back", zb, BACK_SQUARE_RGB, gb), ("front", z_cm, FRONT_RGB, gf)):
        centres = board.back_centres() if layer == "back" else board.front_centres()
        half = board.square_cm(layer) / 2.0
        if coverage_out is not None:
            layers[layer] = np.zeros((h, w), np.float32)
        for u, v in centres:
            X, Y = centre_cm[0] + u, centre_cm[1] + v
            x1, y1 = model.project(X - half, Y - half, zl, shift_cm)
            x2, y2 = model.project(X + half, Y + half, zl, shift_cm)
            if x2 < -1 or x1 > w or y2 < -1 or y1 > h:
                continue
            _paint_square(img, float(x1), float(x2), float(y1), float(y2), rgb * gain)
            if coverage_out is not None:
                for other in layers.values():  # a front tile hides what lies behind it
                    _paint_square(other[..., None], float(x1), float(x2), float(y1), float(y2), np.zeros(1))
                _paint_square(layers[layer][..., None], float(x1), float(x2), float(y1), float(y2), np.ones(1))
    if coverage_out is not None:
        coverage_out.update(layers)
    exposure = 1.0 + (rng.normal(0, 0.02) if noise else 0.0)
    img *= (_vignette(h, w, 0.3) * np.float32(exposure * 255.0))[..., None]
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    if noise and cam.colour_noise > 0:
        # OpenCV's generator is several times faster than numpy's here; seeded from rng, so deterministic
        cv2.setRNGSeed(int(rng.integers(2**31)))
        grain = np.empty_like(img)
        cv2.randn(grain, 0.0, float(cam.colour_noise))
        img += grain
    np.clip(img + 0.5, 0, 255, out=img)
    return img.astype(np.uint8)


def _add_coverage(cov: np.ndarray, x1: float, x2: float, y1: float, y2: float) -> None:
    """Add the exact area coverage of the pixel-space rectangle [x1, x2] x [y1, y2] to ``cov``."""
    h, w = cov.shape
    cx0, wx = _coverage_1d(x1, x2, w)
    cy0, wy = _coverage_1d(y1, y2, h)
    if wx.size and wy.size:
        cov[cy0:cy0 + wy.size, cx0:cx0 + wx.size] += np.outer(wy, wx)


def _layer_coverage(model, centres: np.ndarray, side: float, z: float, shift: float,
                    centre_cm: tuple[float, float], shape: tuple[int, int]) -> np.ndarray:
    cov = np.zeros(shape)
    for u, v in centres:
        X, Y = centre_cm[0] + u, centre_cm[1] + v
        x1, y1 = model.project(X - side / 2, Y - side / 2, z, shift)
        x2, y2 = model.project(X + side / 2, Y + side / 2, z, shift)
        _add_coverage(cov, float(x1), float(x2), float(y1), float(y2))
    return np.minimum(cov, 1.0)


def render_tof(cam: CameraParams, board: BoardGeometry, z_cm: float, shift_cm: float,
               centre_cm: tuple[float, float], rng: np.random.Generator, noise: bool = True
               ) -> tuple[np.ndarray, np.ndarray]:
    """ToF (distance m, amplitude) float32 (50, 64) of the board with its front layer at ``z_cm``.

    Per pixel the exact area of front tiles, back-layer squares and plain back board it sees
    (the back layer's parts behind a tile are hidden in proportion to the tile's coverage).
    """
    model = cam.tof_model()
    shape = (TOF_ROWS, TOF_WIDTH)
    zb = board.layer_z(z_cm, "back")
    c_front = _layer_coverage(model, board.front_centres(), board.front_square_cm, z_cm, shift_cm, centre_cm, shape)
    c_bsq = _layer_coverage(model, board.back_centres(), board.back_square_cm, zb, shift_cm, centre_cm, shape)
    c_board = np.zeros(shape)
    bx1, by1 = model.project(centre_cm[0] - board.back_width_cm / 2, centre_cm[1] - board.back_height_cm / 2,
                             zb, shift_cm)
    bx2, by2 = model.project(centre_cm[0] + board.back_width_cm / 2, centre_cm[1] + board.back_height_cm / 2,
                             zb, shift_cm)
    _add_coverage(c_board, float(bx1), float(bx2), float(by1), float(by2))
    seen_back = 1.0 - c_front
    a_front = c_front * IR_FRONT / (z_cm / 100.0) ** 2
    a_back = seen_back * (np.clip(c_board - c_bsq, 0, 1) * IR_BACK + c_bsq * IR_BACK_SQUARE) / (zb / 100.0) ** 2
    vign = _vignette(TOF_ROWS, TOF_WIDTH, 0.4, ym=model.ym)
    amplitude = TOF_AMP_AT_1M * (a_front + a_back) * vign
    # a PMD pixel sees the amplitude-weighted mix of the depths in its footprint (mixed pixels)
    z_mix = np.where(a_front + a_back > 0, (a_front * z_cm + a_back * zb) / np.maximum(a_front + a_back, 1e-12), zb)
    dist = model.tof_from_z(z_mix)
    if noise:
        amplitude = amplitude * (1.0 + rng.normal(0, 0.02, amplitude.shape))
        sigma = cam.tof_noise_m * dist ** 2 * np.sqrt(cam.tof_amp_ref / np.maximum(amplitude, 1.0))
        dist = dist + rng.normal(0.0, 1.0, dist.shape) * sigma
    amplitude = np.maximum(amplitude, 0.0)
    dist = np.where(amplitude < cam.tof_min_amplitude, INVALID_DISTANCE_M, dist)
    return dist.astype(np.float32), amplitude.astype(np.float32)


def square_truth(cam: CameraParams, board: BoardGeometry, z_cm: float, shift_cm: float,
                 centre_cm: tuple[float, float]) -> dict:
    """True square centres: colour (x, y) of front and back squares, ToF (x', y') of front tiles."""
    cm, tm = cam.colour_model(), cam.tof_model()
    out = {}
    for layer in ("front", "back"):
        uv = board.front_centres() if layer == "front" else board.back_centres()
        X, Y = centre_cm[0] + uv[:, 0], centre_cm[1] + uv[:, 1]
        zl = board.layer_z(z_cm, layer)
        x, y = cm.project(X, Y, zl, shift_cm)
        out[f"colour_{layer}"] = np.stack([x, y], 1).round(4).tolist()
        if layer == "front":
            xp, yp = tm.project(X, Y, zl, shift_cm)
            out["tof_front"] = np.stack([xp, yp], 1).round(4).tolist()
    return out


def render_shot(cam: CameraParams, board: BoardGeometry, z_cm: float, shot: int, baseline_cm: float,
                centre_cm: tuple[float, float], rng: np.random.Generator, noise: bool = True) -> BoardShot:
    shift = baseline_cm * shot
    colour = render_colour(cam, board, z_cm, shift, centre_cm, rng, noise)
    dist, amp = render_tof(cam, board, z_cm, shift, centre_cm, rng, noise)
    return BoardShot(colour, dist, amp, square_truth(cam, board, z_cm, shift, centre_cm))


def board_centre(baseline_cm: float, rng: np.random.Generator) -> tuple[float, float]:
    """Where a technician puts the board: roughly centred between the two shots, +-1 cm."""
    return (baseline_cm / 2.0 + float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)))


def label_mask(cam: CameraParams, board: BoardGeometry, z_cm: float, centre_cm: tuple[float, float],
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A training pair like a person would label: (RGB image, mask 0 bg / 1 front / 2 back / 255 unsure)."""
    cov: dict = {}
    img = render_colour(cam, board, z_cm, 0.0, centre_cm, rng, True, coverage_out=cov)
    mask = np.zeros(img.shape[:2], np.uint8)
    front, back = cov["front"], cov["back"]
    mask[front > 0.9] = 1
    mask[back > 0.9] = 2
    edge = ((front > 0.05) & (front <= 0.9)) | ((back > 0.05) & (back <= 0.9))
    mask[edge] = 255
    return img, mask


def write_label_pairs(directory, cam: CameraParams | None = None, board: BoardGeometry | None = None,
                      z_cm: tuple[float, ...] = (50.0, 105.0), seed: int = 0, png_compression: int = 9) -> list:
    """Write the LDA training pairs NAME.png + NAME.mask.png (how calibration/labels/ was made)."""
    from pathlib import Path

    import cv2

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    cam, board = cam or CameraParams(), board or BoardGeometry()
    out = []
    for z in z_cm:
        img, mask = label_mask(cam, board, z, board_centre(5.0, rng), rng)
        name = d / f"board_z{z:05.1f}"
        cv2.imwrite(str(name) + ".png", img[..., ::-1].copy(), [cv2.IMWRITE_PNG_COMPRESSION, png_compression])
        cv2.imwrite(str(name) + ".mask.png", mask, [cv2.IMWRITE_PNG_COMPRESSION, png_compression])
        out.append(name)
    return out


class SimBoardSource:
    """A ``BoardCaptureSource`` rendering the board (the technician 'places' it with +-1 cm slop)."""

    def __init__(self, params=None, board: BoardGeometry | None = None, seed: int = 0):
        from rigd.sim.params import TrolleyParams

        self.params = params or TrolleyParams()
        self.board = board or BoardGeometry()
        self.rng = np.random.default_rng(seed)
        self._centres: dict = {}

    def capture(self, rig: str, z_cm: float, shot: int):
        cams = {r.name: r.camera for r in self.params.rigs}
        if rig not in cams:
            raise KeyError(rig)
        key = (rig, z_cm)
        if shot == 0 or key not in self._centres:
            self._centres[key] = board_centre(self.params.baseline_cm, self.rng)
        s = render_shot(cams[rig], self.board, z_cm, shot, self.params.baseline_cm, self._centres[key], self.rng)
        return s.colour, s.tof_distance, s.tof_amplitude
