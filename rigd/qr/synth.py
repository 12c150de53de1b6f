"""Synthetic plant-label frames for tests and benchmarks (seeded, with exact corner truth).

A label is a QR symbol (``cv2.QRCodeEncoder``, error correction M) printed
``symbol_cm`` wide on a white stake in front of a pot, seen by a rig's colour
camera (pinhole, focal length ``f`` px, principal point at the image centre,
480 x 1280 RGB) at 55-120 cm, tilted in three axes. The frame then gets the
flash's fall-off, optional specular glare on the label, defocus and motion
blur and sensor noise. Rendering is 3x supersampled around the label so small
codes are band-limited like a real sensor's, not aliased.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

FRAME_SHAPE = (480, 1280)
SUPER = 3


@dataclass(frozen=True)
class LabelScene:
    text: str
    distance_cm: float
    x_cm: float = 0.0  # lateral offset of the label centre from the optical axis
    y_cm: float = 8.0  # below the axis (image y grows downwards): pots sit low in rig0's view
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    symbol_cm: float = 4.5
    f: float = 1100.0
    defocus_px: float = 0.5  # gaussian sigma
    motion_px: float = 0.0  # horizontal smear length (the trolley moves sideways)
    noise: float = 2.0  # sigma, grey levels
    glare: float = 0.0  # peak of the specular highlight added on the label, grey levels
    glare_radius: float = 0.3  # in symbol widths
    glare_at: tuple[float, float] = (0.5, 0.5)  # position on the symbol, fractions
    exposure: float = 1.0  # scene gain (flash strength / distance fall-off)
    seed: int = 0


def qr_modules(text: str) -> np.ndarray:
    """The symbol as a 0/1 module matrix without quiet zone (1 = dark)."""
    params = cv2.QRCodeEncoder.Params()
    params.correction_level = cv2.QRCodeEncoder_CORRECT_LEVEL_M
    img = cv2.QRCodeEncoder.create(params).encode(text)
    dark = img < 128
    rows, cols = np.where(dark)
    return dark[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1].astype(np.uint8)


def _rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    y, p, r = np.radians([yaw, pitch, roll])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return ry @ rx @ rz


def project_label(s: LabelScene, u_cm: np.ndarray) -> np.ndarray:
    """Project points (N, 2) given in cm on the label plane (origin at the symbol centre) to pixels."""
    h, w = FRAME_SHAPE
    pts = np.c_[u_cm, np.zeros(len(u_cm))] @ _rotation(s.yaw_deg, s.pitch_deg, s.roll_deg).T
    pts = pts + [s.x_cm, s.y_cm, s.distance_cm]
    return np.c_[s.f * pts[:, 0] / pts[:, 2] + w / 2.0, s.f * pts[:, 1] / pts[:, 2] + h / 2.0]


_BANK: dict[str, np.ndarray] = {}


def _bank(name: str, shape: tuple[int, ...], make) -> np.ndarray:
    if name not in _BANK:
        _BANK[name] = make(shape)
    return _BANK[name]


def _window(rng: np.random.Generator, bank: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A random frame-sized window of a precomputed field (cheap per-frame variety)."""
    dy = int(rng.integers(0, bank.shape[0] - shape[0] + 1))
    dx = int(rng.integers(0, bank.shape[1] - shape[1] + 1))
    return bank[dy : dy + shape[0], dx : dx + shape[1]]


def _make_texture(shape):
    small = np.random.default_rng(12345).random((shape[0] // 16, shape[1] // 16, 3), dtype=np.float32) - 0.5
    return cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


def _make_noise(shape):
    return np.random.default_rng(54321).standard_normal(shape, dtype=np.float32)


def _background(rng: np.random.Generator) -> np.ndarray:
    """Greenhouse-ish clutter: leafy greens above, a brown pot band below, smooth texture."""
    h, w = FRAME_SHAPE
    tex = _window(rng, _bank("texture", (2 * h, 2 * w, 3), _make_texture), (h, w))
    pot_top = int(h * 0.55)
    img = np.empty((h, w, 3), np.float32)
    img[:pot_top] = cv2.add(cv2.multiply(tex[:pot_top], 70.0), (60.0, 110.0, 50.0, 0.0))
    img[pot_top:] = cv2.add(cv2.multiply(tex[pot_top:], 40.0), (120.0, 70.0, 45.0, 0.0))
    return img


def render(s: LabelScene) -> tuple[np.ndarray, np.ndarray]:
    """One RGB frame (480, 1280, 3) uint8 with the label, and the symbol's 4 corners (px), clockwise from top-left."""
    frame, corners = render_many([s])
    return frame, corners[0]


def render_many(scenes: list[LabelScene]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Several labels in one frame (poses and glare each their own; optics, noise and seed from the first)."""
    s0 = scenes[0]
    rng = np.random.default_rng(s0.seed)
    frame = _background(rng)
    corners = [_draw_label(frame, s) for s in scenes]
    frame = cv2.multiply(frame, _falloff(), scale=float(s0.exposure))
    if s0.defocus_px > 0:
        frame = cv2.GaussianBlur(frame, (0, 0), s0.defocus_px)
    if s0.motion_px >= 1:
        k = np.full((1, int(round(s0.motion_px)) | 1), 1.0, np.float32)
        frame = cv2.filter2D(frame, -1, k / k.size)
    h, w = FRAME_SHAPE
    noise = _window(rng, _bank("noise", (h + 97, w + 131, 3), _make_noise), (h, w))
    frame = cv2.scaleAdd(noise, float(s0.noise), frame)
    return np.clip(frame, 0, 255, out=frame).astype(np.uint8), corners


_FALLOFF: list[np.ndarray] = []


def _falloff() -> np.ndarray:
    """Flash fall-off across the frame (cached: it is the same for every frame)."""
    if not _FALLOFF:
        h, w = FRAME_SHAPE
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        f = 1.0 - 0.35 * (((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / h) ** 2)
        _FALLOFF.append(cv2.merge([f, f, f]))
    return _FALLOFF[0]


def _draw_label(frame: np.ndarray, s: LabelScene) -> np.ndarray:
    """Paint one label (stake, symbol, glare) into ``frame`` in place; returns the symbol corners."""
    modules = qr_modules(s.text)
    n = modules.shape[0]
    mod_cm = s.symbol_cm / n
    half = s.symbol_cm / 2
    corners_cm = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    corners = project_label(s, corners_cm)
    # The white stake: 3 modules of white around the symbol, plus a strip below for the pot.
    border = 3 * mod_cm
    stake_cm = np.array([[-half - border, -half - border], [half + border, -half - border],
                         [half + border, half + border + 2.0], [-half - border, half + border + 2.0]])
    stake = project_label(s, stake_cm)

    # Local supersampled patch around the stake.
    h, w = FRAME_SHAPE
    x0, y0 = np.floor(stake.min(axis=0)).astype(int) - 4
    x1, y1 = np.ceil(stake.max(axis=0)).astype(int) + 4
    if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
        raise ValueError("label outside the frame: move it or shrink it")
    pw, ph = (x1 - x0) * SUPER, (y1 - y0) * SUPER
    patch = cv2.resize(frame[y0:y1, x0:x1], (pw, ph), interpolation=cv2.INTER_LINEAR)
    to_patch = lambda p: (p - [x0, y0]) * SUPER  # noqa: E731
    label_white = np.array([235.0, 235.0, 228.0], np.float32)
    stake_mask = np.zeros((ph, pw), np.uint8)
    cv2.fillConvexPoly(stake_mask, np.round(to_patch(stake) * 16).astype(np.int32), 255, cv2.LINE_AA, 4)
    m = (stake_mask.astype(np.float32) / 255.0)[:, :, None]
    patch = patch * (1 - m) + label_white * m

    # Symbol: module matrix -> patch through the homography of its corners.
    ppm = 8  # module image pixels per module
    sym = cv2.resize((1 - modules).astype(np.float32), (n * ppm, n * ppm), interpolation=cv2.INTER_NEAREST)
    src = np.array([[0, 0], [n * ppm, 0], [n * ppm, n * ppm], [0, n * ppm]], np.float32)
    H = cv2.getPerspectiveTransform(src, to_patch(corners).astype(np.float32))
    ink = cv2.warpPerspective(sym, H, (pw, ph), flags=cv2.INTER_LINEAR, borderValue=1.0)[:, :, None]
    inside = cv2.warpPerspective(np.ones_like(sym), H, (pw, ph), flags=cv2.INTER_LINEAR)[:, :, None]
    dark_ink = np.array([25.0, 25.0, 30.0], np.float32)
    sym_rgb = ink * label_white + (1 - ink) * dark_ink
    patch = patch * (1 - inside) + sym_rgb * inside

    if s.glare > 0:
        gx, gy = s.glare_at
        centre = project_label(s, np.array([[(gx - 0.5) * s.symbol_cm, (gy - 0.5) * s.symbol_cm]]))[0]
        radius = s.glare_radius * np.linalg.norm(corners[1] - corners[0]) * SUPER
        c = to_patch(centre[None])[0]
        gx = np.exp(-((np.arange(pw, dtype=np.float32) - c[0]) ** 2) / (2 * radius**2))
        gy = np.exp(-((np.arange(ph, dtype=np.float32) - c[1]) ** 2) / (2 * radius**2))
        blob = np.outer(gy, gx) * (m[:, :, 0] > 0.5)  # a separable gaussian, only on the stake
        patch = patch + (s.glare * blob)[:, :, None]
    frame[y0:y1, x0:x1] = cv2.resize(patch.astype(np.float32), (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return corners


def random_scene(rng: np.random.Generator, text: str, hard: bool = False) -> LabelScene:
    """A label as the trolley meets them: 55-120 cm, tilted, with flash and optics spread.

    ``hard`` draws from the difficult end: far (small), strong glare, more blur.
    """
    d = rng.uniform(95, 120) if hard else rng.uniform(55, 120)
    return LabelScene(
        text=text,
        distance_cm=d,
        x_cm=rng.uniform(-0.3, 0.3) * d * 640 / 1100,
        y_cm=rng.uniform(0.04, 0.09) * d,
        yaw_deg=rng.uniform(-35, 35),
        pitch_deg=rng.uniform(-20, 20),
        roll_deg=rng.uniform(-12, 12),
        defocus_px=rng.uniform(0.6, 1.0) if hard else rng.uniform(0.3, 0.8),
        motion_px=rng.uniform(0.5, 2.0) if hard else rng.uniform(0, 1.2),
        noise=rng.uniform(2.0, 5.0),
        glare=rng.uniform(120, 260) if hard else (rng.uniform(40, 200) if rng.random() < 0.4 else 0.0),
        glare_radius=rng.uniform(0.12, 0.3),
        glare_at=(rng.uniform(0.25, 0.75), rng.uniform(0.25, 0.75)),
        exposure=rng.uniform(0.75, 1.1),
        seed=int(rng.integers(0, 2**31)),
    )


def random_pair(rng: np.random.Generator, texts: tuple[str, str], hard: bool = False) -> list[LabelScene]:
    """Two labels in one frame, one in each half (the previous pot leaving, the next one entering)."""
    out = []
    for side, text in zip((-1, 1), texts):
        s = random_scene(rng, text, hard)
        x = side * rng.uniform(0.35, 0.75) * s.distance_cm * 640 / s.f  # 224-480 px off centre: no overlap
        out.append(LabelScene(**{**s.__dict__, "x_cm": x}))
    return out
