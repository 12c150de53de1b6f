"""QR label textures: the card a plant's pot carries, as a reflectance map (1 = white paper)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

QUIET_MODULES = 4  # the QR standard's quiet zone, in modules


@lru_cache(maxsize=4096)
def qr_modules(text: str) -> np.ndarray:
    """The QR code of ``text`` as a bool array of dark modules, quiet zone included (square)."""
    import cv2

    enc = cv2.QRCodeEncoder.create() if hasattr(cv2.QRCodeEncoder, "create") else cv2.QRCodeEncoder()
    img = enc.encode(text)  # uint8, one pixel per module, may carry its own border
    if img is None or img.size == 0:
        raise ValueError(f"cannot encode {text!r} as a QR code")
    dark = img < 128
    rows, cols = np.nonzero(dark)
    core = dark[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
    out = np.pad(core, QUIET_MODULES, constant_values=False)
    out.setflags(write=False)
    return out


def print_labels(scene, sf, g: np.ndarray, val: np.ndarray) -> None:
    """Replace label pixels of ``val`` (RGB or mosaic) by the card's reflectance x irradiance ``g`` where each ray hits it."""
    from rigd.sim.mesh import Kind

    ly, lx = np.nonzero(sf.kind == Kind.LABEL)
    if not len(ly):
        return
    objs = sf.obj[ly, lx]
    for oid in np.unique(objs):
        plant = scene.plant_by_label_object(int(oid))
        m = objs == oid
        py, px = ly[m], lx[m]
        refl = label_reflectance(plant.id)
        n = refl.shape[0]
        x0, y0, _ = plant.label_corners()[0]
        u = np.clip(((sf.X[py, px] - x0) / plant.label_size_cm * n).astype(int), 0, n - 1)
        v = np.clip(((sf.Y[py, px] - y0) / plant.label_size_cm * n).astype(int), 0, n - 1)
        shade = refl[v, u] * g[py, px]
        val[py, px] = shade if val.ndim == 2 else shade[:, None]  # an RGB image or a sensor mosaic


def label_reflectance(text: str, white: float = 0.85, black: float = 0.04) -> np.ndarray:
    """Reflectance (float32, square, one texel per module) of the printed label for ``text``."""
    m = qr_modules(text)
    return np.where(m, black, white).astype(np.float32)
