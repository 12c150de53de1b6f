"""Encode a trigger index into the frames a fake serves, and read it back.

Tests use this to prove which trigger produced which frame on which rig.

- 8-bit images: a row of 8x8 px blocks in the top-left corner, 16 value bits,
  4 rig bits and 4 check bits (sum of value nibbles + rig, mod 16), black/white.
- ToF float images: row 49 of the amplitude image (outside the 64x48 valid
  optics) carries ``[MAGIC, index, rig]`` as exact float32 integers.
"""

from __future__ import annotations

import numpy as np

BLOCK = 8
VALUE_BITS = 16
RIG_BITS = 4
CHECK_BITS = 4
N_BLOCKS = VALUE_BITS + RIG_BITS + CHECK_BITS
TOF_MAGIC = 7301.0
TOF_ROW = 49


def _check(value: int, rig: int) -> int:
    return (sum((value >> s) & 0xF for s in range(0, VALUE_BITS, 4)) + rig) & 0xF


def encode_u8(img: np.ndarray, index: int, rig: int = 0) -> np.ndarray:
    """Write the tag in place (and return ``img``). ``index`` is taken mod 2**16."""
    value = index & 0xFFFF
    bits = [(value >> i) & 1 for i in range(VALUE_BITS)]
    bits += [(rig >> i) & 1 for i in range(RIG_BITS)]
    chk = _check(value, rig & 0xF)
    bits += [(chk >> i) & 1 for i in range(CHECK_BITS)]
    for i, b in enumerate(bits):
        img[0:BLOCK, i * BLOCK:(i + 1) * BLOCK, ...] = 255 if b else 0
    return img


def decode_u8(img: np.ndarray) -> tuple[int, int] | None:
    """Return ``(index, rig)`` or None when no valid tag is present."""
    if img.ndim < 2 or img.shape[0] < BLOCK or img.shape[1] < N_BLOCKS * BLOCK:
        return None
    means = [float(img[2:BLOCK - 2, i * BLOCK + 2:(i + 1) * BLOCK - 2, ...].mean()) for i in range(N_BLOCKS)]
    # A real tag is strictly black/white; anything in between is scene content.
    if any(40 < m < 215 for m in means):
        return None
    bits = [1 if m >= 128 else 0 for m in means]
    value = sum(b << i for i, b in enumerate(bits[:VALUE_BITS]))
    rig = sum(b << i for i, b in enumerate(bits[VALUE_BITS:VALUE_BITS + RIG_BITS]))
    chk = sum(b << i for i, b in enumerate(bits[VALUE_BITS + RIG_BITS:]))
    if chk != _check(value, rig):
        return None
    return value, rig


def tag_region(img: np.ndarray) -> tuple[slice, slice]:
    """(rows, cols) of ``img`` an 8-bit tag occupies."""
    return slice(0, BLOCK), slice(0, N_BLOCKS * BLOCK)


def hide_u8(img: np.ndarray) -> np.ndarray:
    """For what people look at (previews, overlays): a copy of ``img`` with a fake's tag, if it
    carries one, painted over with the image row just below it; an image without a tag is
    returned as it is. The stored frame keeps its tag (tests read it)."""
    if decode_u8(img) is None:
        return img
    rows, cols = tag_region(img)
    out = img.copy()
    out[rows, cols] = img[rows.stop:rows.stop + 1, cols]
    return out


def encode_tof(amplitude: np.ndarray, index: int, rig: int = 0) -> np.ndarray:
    amplitude[TOF_ROW, 0] = TOF_MAGIC
    amplitude[TOF_ROW, 1] = float(index)
    amplitude[TOF_ROW, 2] = float(rig)
    return amplitude


def decode_tof(amplitude: np.ndarray) -> tuple[int, int] | None:
    if amplitude.shape[0] <= TOF_ROW or amplitude[TOF_ROW, 0] != TOF_MAGIC:
        return None
    return int(amplitude[TOF_ROW, 1]), int(amplitude[TOF_ROW, 2])
