"""Seeded randomness: world-fixed surface texture and per-image sensor noise streams.

Every random draw comes from ``numpy.random.default_rng`` seeded by a tuple
(scene seed, trigger, rig, stream), so one image's noise never depends on which
other images were rendered before it: same seed -> same bytes.
"""

from __future__ import annotations

import numpy as np

TILE = 512  # texels per side of the texture tile
TEXELS_PER_CM = 20  # 0.5 mm texels: finer than a colour pixel at 55 cm (0.5 mm)

STREAM_COLOUR, STREAM_TOF, STREAM_DEPTH_RGB, STREAM_DEPTH = 1, 2, 3, 4
STREAM_SUN, STREAM_TOF_FX = 5, 6  # greenhouse preset: the sky per trigger, ToF artefacts


def rng_for(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), *(int(k) for k in keys)])


def texture_tile(seed: int) -> np.ndarray:
    """Periodic multi-scale noise in [0.6, 1.4] (float32, TILE x TILE), mean ~1.

    Leaves need texture for stereo matching; it is fixed to world X, Y so the
    same surface point looks the same in every image.
    """
    import cv2

    rng = rng_for(seed, 99)
    tile = np.zeros((TILE, TILE), np.float32)
    for sigma, weight in ((2.5, 0.6), (8.0, 0.8), (24.0, 0.7)):
        n = rng.standard_normal((TILE, TILE)).astype(np.float32)
        pad = int(4 * sigma) + 1  # wrap-pad so the tile stays periodic
        n = cv2.GaussianBlur(np.pad(n, pad, mode="wrap"), (0, 0), sigma)[pad:-pad, pad:-pad]
        tile += weight * n / (n.std() + 1e-9)
    tile = 1.0 + 0.16 * tile / (tile.std() + 1e-9)
    return np.clip(tile, 0.6, 1.4).astype(np.float32)


BANK = 1 << 22  # standard normals drawn once per scene; each image takes a seeded random window


def normal_bank(seed: int) -> np.ndarray:
    return rng_for(seed, 98).standard_normal(BANK, dtype=np.float32)


def bank_noise(bank: np.ndarray, rng: np.random.Generator, shape) -> np.ndarray:
    """Standard-normal noise of ``shape`` (a window of ``bank`` at a random start; ~20x cheaper than drawing)."""
    n = int(np.prod(shape))
    if n > len(bank):
        return rng.standard_normal(shape, dtype=np.float32)
    start = int(rng.integers(0, len(bank) - n + 1))
    return bank[start : start + n].reshape(shape)


def sample_tile(tile: np.ndarray, X, Y, off_x, off_y) -> np.ndarray:
    """Bilinear lookup of world points (cm) with per-point integer texel offsets.

    Bilinear (not nearest) so a sub-pixel shift of the camera changes the
    pixel values smoothly, as a real pixel's area integration does; nearest
    sampling made stereo shifts lock to whole pixels.
    """
    fx = X * np.float32(TEXELS_PER_CM)
    fy = Y * np.float32(TEXELS_PER_CM)
    x0 = np.floor(fx)
    y0 = np.floor(fy)
    wx = fx - x0
    wy = fy - y0
    ix = x0.astype(np.int32)
    ix += off_x
    ix &= TILE - 1  # TILE is a power of two: & is a cheap, always-positive modulo
    ix1 = ix + 1
    ix1 &= TILE - 1
    iy = y0.astype(np.int32)
    iy += off_y
    iy &= TILE - 1
    iy1 = iy + 1
    iy1 &= TILE - 1
    iy *= TILE
    iy1 *= TILE
    flat = tile.ravel()
    top = np.take(flat, iy + ix)
    top += wx * (np.take(flat, iy + ix1) - top)
    bot = np.take(flat, iy1 + ix)
    bot += wx * (np.take(flat, iy1 + ix1) - bot)
    top += wy * (bot - top)
    return top
