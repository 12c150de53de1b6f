"""PNG overlay for people: the colour image with each detected leaf outlined and its area."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

def _colour(k: int) -> tuple[int, int, int]:
    hue = (k * 47) % 180
    bgr = cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2BGR)[0, 0]
    return int(bgr[0]), int(bgr[1]), int(bgr[2])


def write_overlay(path: Path, rgb: np.ndarray, labels: np.ndarray, leaves: list[dict],
                  shown: Callable[[np.ndarray], np.ndarray] | None = None) -> Path:
    """``shown`` turns the stored frame into what people see (the CLI passes
    ``drivers.tagging.hide_u8``, which paints a fake's trigger tag over: processing may not
    import drivers)."""
    img = cv2.cvtColor(shown(rgb) if shown else rgb, cv2.COLOR_RGB2BGR)
    # The plants are dark under the flash; brighten so people can see them.
    img = cv2.convertScaleAbs(img, alpha=3.0)
    for lf in leaves:
        m = (labels == lf["leaf"]).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        c = _colour(lf["leaf"])
        cv2.drawContours(img, contours, -1, c, 2)
        cx, cy = (lf["x0"] + lf["x1"]) // 2, (lf["y0"] + lf["y1"]) // 2
        cv2.putText(img, f"{lf['leaf']}: {lf['area_cm2']:.1f} cm2", (cx - 40, cy), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, c, 1, cv2.LINE_AA)
    path = Path(path)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write {path}")
    return path
