"""Synthetic plant-label frames for tests and benchmarks (seeded, with exact corner truth).

A label is a QR symbol (``cv2.QRCodeEncoder``, error correction M) printed
``symbol_cm`` wide on a white stake in front of a pot, seen by a rig's colour
camera (pinhole, focal length ``f`` px, principal point at the image centre,
480 x 1280 RGB) at 55-120 cm, tilted in three axes. The frame then gets the
flash's fall-off, optional specular glare on the label, defocus and motion
blur and sensor noise. Rendering is 4x supersampled around the label so small
codes are band-limited like a real sensor's, not aliased.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

FRAME_SHAPE = (480, 1280)
SUPER = 4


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


def _background(rng: np.random.Generator) -> np.ndarray:
    """Greenhouse-ish clutter: leafy greens above, a brown pot band below, smooth texture."""
    h, w = FRAME_SHAPE
    small = rng.random((h // 16, w // 16, 3))
    tex = cv2.resize(small.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    img = np.empty((h, w, 3), np.float32)
    img[:] = (60, 110, 50)
    img += (tex - 0.5) * 70
    pot_top = int(h * 0.55)
    img[pot_top:] = (120, 70, 45) + (tex[pot_top:] - 0.5) * 40
    return img


def render(s: LabelScene) -> tuple[np.ndarray, np.ndarray]:
    """One RGB frame (480, 1280, 3) uint8 with the label, and the symbol's 4 corners (px), clockwise from top-left."""
    rng = np.random.default_rng(s.seed)
    frame = _background(rng)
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
    x0, y0 = np.floor(stake.min(axis=0)).astype(int) - 4
    x1, y1 = np.ceil(stake.max(axis=0)).astype(int) + 4
    pw, ph = (x1 - x0) * SUPER, (y1 - y0) * SUPER
    patch = cv2.resize(frame[max(y0, 0):y1, max(x0, 0):x1], None, fx=SUPER, fy=SUPER,
                       interpolation=cv2.INTER_LINEAR) if x0 >= 0 and y0 >= 0 else None
    if patch is None or patch.shape[:2] != (ph, pw):
        raise ValueError("label outside the frame: move it or shrink it")
    to_patch = lambda p: (p - [x0, y0]) * SUPER  # noqa: E731
    label_white = np.array([235.0, 235.0, 228.0])
    stake_mask = np.zeros((ph, pw), np.uint8)
    cv2.fillConvexPoly(stake_mask, np.round(to_patch(stake) * 16).astype(np.int32), 255, cv2.LINE_AA, 4)
    m = (stake_mask.astype(np.float32) / 255.0)[:, :, None]
    patch = patch * (1 - m) + label_white * m

    # Symbol: module matrix -> patch through the homography of its corners.
    ppm = 16  # module image pixels per module
    sym = cv2.resize((1 - modules).astype(np.float32), (n * ppm, n * ppm), interpolation=cv2.INTER_NEAREST)
    src = np.array([[0, 0], [n * ppm, 0], [n * ppm, n * ppm], [0, n * ppm]], np.float32)
    H = cv2.getPerspectiveTransform(src, to_patch(corners).astype(np.float32))
    ink = cv2.warpPerspective(sym, H, (pw, ph), flags=cv2.INTER_AREA, borderValue=1.0)
    dark_ink = np.array([25.0, 25.0, 30.0])
    inside = cv2.warpPerspective(np.ones_like(sym), H, (pw, ph), flags=cv2.INTER_LINEAR)[:, :, None]
    sym_rgb = ink[:, :, None] * label_white + (1 - ink[:, :, None]) * dark_ink
    patch = patch * (1 - inside) + sym_rgb * inside

    if s.glare > 0:
        gx, gy = s.glare_at
        centre = project_label(s, np.array([[(gx - 0.5) * s.symbol_cm, (gy - 0.5) * s.symbol_cm]]))[0]
        radius = s.glare_radius * np.linalg.norm(corners[1] - corners[0]) * SUPER
        yy, xx = np.mgrid[0:ph, 0:pw]
        c = to_patch(centre[None])[0]
        blob = np.exp(-((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (2 * radius**2))
        patch = patch + (s.glare * blob * (m[:, :, 0] > 0.5))[:, :, None]
    frame[y0:y1, x0:x1] = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)

    # Flash fall-off across the frame, then optics and sensor.
    h, w = FRAME_SHAPE
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    falloff = 1.0 - 0.35 * (((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / h) ** 2)
    frame *= (s.exposure * falloff)[:, :, None]
    if s.defocus_px > 0:
        frame = cv2.GaussianBlur(frame, (0, 0), s.defocus_px)
    if s.motion_px >= 1:
        k = np.zeros((1, int(round(s.motion_px)) | 1), np.float32)
        k[:] = 1.0 / k.size
        frame = cv2.filter2D(frame, -1, k)
    frame += rng.normal(0, s.noise, frame.shape).astype(np.float32)
    return np.clip(frame, 0, 255).astype(np.uint8), corners


def random_scene(rng: np.random.Generator, text: str, hard: bool = False) -> LabelScene:
    """A label as the trolley meets them: 55-120 cm, tilted, with flash and optics spread.

    ``hard`` draws from the difficult end: far (small), strong glare, more blur.
    """
    d = rng.uniform(95, 120) if hard else rng.uniform(55, 120)
    return LabelScene(
        text=text,
        distance_cm=d,
        x_cm=rng.uniform(-0.3, 0.3) * d * 640 / 1100,
        y_cm=rng.uniform(0.05, 0.12) * d,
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
