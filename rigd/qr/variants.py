"""Image variants tried, cheapest first, when the plain image does not decode.

Each variant maps a grey image (and the colour image, when there is one) to a
new grey image plus the scale it was resized by, so corners found in it can be
mapped back. Variants are pure functions of their input.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

Image = np.ndarray


@dataclass(frozen=True)
class Variant:
    name: str
    fn: Callable[[Image, Image | None], Image | None]  # None = not applicable here
    scale: float = 1.0  # output pixels per input pixel
    inverted: bool = False  # let zbar also look for light-on-dark symbols
    rotate_deg: float = 0.0  # output is the input rotated about its centre


def to_grey(image: Image) -> Image:
    if image.ndim == 2:
        return np.ascontiguousarray(image, dtype=np.uint8)
    if image.shape[2] == 4:
        image = image[:, :, :3]
    return cv2.cvtColor(np.ascontiguousarray(image, dtype=np.uint8), cv2.COLOR_RGB2GRAY)


def clahe(g: Image, _c=None) -> Image:
    return cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(g)


def stretch(g: Image, _c=None) -> Image:
    lo, hi = np.percentile(g, (1, 99))
    if hi - lo < 8:
        return None
    return cv2.convertScaleAbs(g, alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))


def least_saturated_channel(g: Image, colour: Image | None) -> Image | None:
    """Flash glare saturates some channels before others: take the channel with fewest clipped pixels."""
    if colour is None or colour.ndim != 3:
        return None
    clipped = [(int(np.count_nonzero(colour[:, :, i] >= 250)), i) for i in range(3)]
    if max(c for c, _ in clipped) == 0:
        return None
    return np.ascontiguousarray(colour[:, :, min(clipped)[1]])


def deglare(g: Image, _c=None) -> Image | None:
    """Clip saturated highlights: inpaint each compact blown-out blob from its surroundings, then
    flatten the field. Large saturated areas are white paper or sky, not glare: left alone."""
    mask = (g >= 245).astype(np.uint8)
    frac = np.count_nonzero(mask) / mask.size
    if frac == 0 or frac > 0.2:
        return None
    mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
    filled = g.copy()
    # Inpaint each blob in its own small window: whole-frame inpainting costs ~80 ms.
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask)
    h, w = g.shape
    done = 0
    for x, y, bw, bh, area in stats[1:]:
        if area < 4 or area > 0.03 * mask.size:
            continue
        p = max(bw, bh) // 2 + 4
        x0, y0, x1, y1 = max(0, x - p), max(0, y - p), min(w, x + bw + p), min(h, y + bh + p)
        filled[y0:y1, x0:x1] = cv2.inpaint(filled[y0:y1, x0:x1], mask[y0:y1, x0:x1], 3, cv2.INPAINT_TELEA)
        done += 1
        if done == 8:
            break
    return flatten(filled) if done else None


def local_norm(g: Image, _c=None, k: int = 25) -> Image:
    """Stretch each neighbourhood between its local dark and light level: undoes additive glare
    that has not saturated (modules keep their contrast, only shifted and squeezed)."""
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
    sm = cv2.GaussianBlur(g, (3, 3), 0)
    hi = cv2.blur(cv2.dilate(sm, kernel), (k, k)).astype(np.float32)
    lo = cv2.blur(cv2.erode(sm, kernel), (k, k)).astype(np.float32)
    out = (g.astype(np.float32) - lo) / np.maximum(hi - lo, 12.0)
    return np.clip(out * 255.0, 0, 255).astype(np.uint8)


def flatten(g: Image, _c=None) -> Image:
    """Divide by a large-scale background to remove flash fall-off and broad glare."""
    # The background is smooth: estimate it on a 1/8 image (a full-size blur this wide costs ~100 ms).
    small = cv2.resize(g, None, fx=0.125, fy=0.125, interpolation=cv2.INTER_AREA)
    sigma = max(small.shape) / 24.0
    bg = cv2.resize(cv2.GaussianBlur(small, (0, 0), sigma), (g.shape[1], g.shape[0]),
                    interpolation=cv2.INTER_LINEAR).astype(np.float32) + 1.0
    out = g.astype(np.float32) / bg
    return cv2.normalize(out, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def unsharp(g: Image, _c=None, sigma: float = 1.5, amount: float = 1.5) -> Image:
    blur = cv2.GaussianBlur(g, (0, 0), sigma)
    return cv2.addWeighted(g, 1.0 + amount, blur, -amount, 0)


def otsu(g: Image, _c=None) -> Image:
    _, b = cv2.threshold(cv2.GaussianBlur(g, (3, 3), 0), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return b


def adaptive(g: Image, _c=None) -> Image:
    block = max(11, (min(g.shape) // 16) | 1)
    return cv2.adaptiveThreshold(g, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C, cv2.THRESH_BINARY, block, 5)


def denoise(g: Image, _c=None) -> Image:
    return cv2.medianBlur(g, 3)


def resize(scale: float, inner: Callable | None = None) -> Callable:
    def fn(g: Image, c: Image | None) -> Image | None:
        interp = cv2.INTER_CUBIC if scale > 1 else cv2.INTER_AREA
        out = cv2.resize(g, None, fx=scale, fy=scale, interpolation=interp)
        return inner(out, None) if inner else out

    return fn


def rotate(deg: float) -> Callable:
    def fn(g: Image, _c=None) -> Image:
        h, w = g.shape
        m = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), deg, 1.0)
        return cv2.warpAffine(g, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    return fn


def identity(g: Image, _c=None) -> Image:
    return g


def full_frame_variants(shape: tuple[int, int]) -> list[Variant]:
    """Whole-image variants, cheapest and most often useful first."""
    small = max(shape) <= 1400
    big = min(shape) >= 900
    v = [
        Variant("minchan", least_saturated_channel),
        Variant("deglare", deglare),
        Variant("clahe", clahe),
        Variant("stretch", stretch),
        Variant("flatten", flatten),
        Variant("sharp", unsharp),
        Variant("otsu", otsu),
        Variant("inverted", identity, inverted=True),
    ]
    if big:
        v += [Variant("x0.5", resize(0.5), 0.5), Variant("x0.5-otsu", resize(0.5, otsu), 0.5)]
    if small:
        v += [
            Variant("x2", resize(2.0), 2.0),
            Variant("x2-sharp", resize(2.0, unsharp), 2.0),
            Variant("x2-clahe", resize(2.0, clahe), 2.0),
        ]
    v += [
        Variant("adaptive", adaptive),
        Variant("median", denoise),
        Variant("median-otsu", lambda g, c: otsu(denoise(g))),
        Variant("rot+7", rotate(7.0), rotate_deg=7.0),
        Variant("rot-7", rotate(-7.0), rotate_deg=-7.0),
        Variant("rot+20", rotate(20.0), rotate_deg=20.0),
    ]
    if small:
        v += [Variant("x3", resize(3.0), 3.0), Variant("x2-otsu", resize(2.0, otsu), 2.0),
              Variant("x1.5", resize(1.5), 1.5)]
    v += [
        Variant("blur2", lambda g, c: cv2.GaussianBlur(g, (0, 0), 2.0)),  # halftone / JPEG / sensor noise
        Variant("rot+45", rotate(45.0), rotate_deg=45.0),
    ]
    return v


def crop_variants(side_px: float) -> list[Variant]:
    """Variants for a small crop around one detected candidate, scaled so the symbol is ~240 px."""
    s = float(np.clip(240.0 / max(side_px, 1.0), 0.5, 4.0))
    s = 1.0 if 0.8 < s < 1.25 else round(s, 2)
    r = (lambda inner=None: resize(s, inner)) if s != 1.0 else (lambda inner=None: inner or identity)
    v = [
        Variant(f"crop-x{s:g}", r(), s),
        Variant(f"crop-x{s:g}-sharp", r(unsharp), s),
        Variant(f"crop-x{s:g}-clahe", r(clahe), s),
        Variant(f"crop-x{s:g}-otsu", r(otsu), s),
        Variant(f"crop-x{s:g}-adaptive", r(adaptive), s),
        Variant(f"crop-x{s:g}-localnorm", r(local_norm), s),
        Variant(f"crop-x{s:g}-deglare", lambda g, c: None if (g < 245).all() else r(deglare)(g, None), s),
        Variant(f"crop-x{s:g}-inverted", r(), s, inverted=True),
    ]
    return v
