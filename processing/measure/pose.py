"""Where a detected leaf is and how it faces the camera (camera-local cm), for fusing views.

Centroid: the mean 3-D point of the leaf's pixels with a depth. Facing: |n_z| of the
least-squares plane through those points (1 = faces the camera). Whole: the leaf's mask
does not touch the image border (a leaf cut by the frame is a partial view). Occluded: the
share of the leaf's outline that borders another leaf nearer the camera (with the label map):
a leaf partly hidden behind another is a partial view too, though inside the frame.
"""

from __future__ import annotations

import cv2
import numpy as np

from calibration.models import ColourModel


NEARER_CM = 1.0  # a neighbouring leaf this much nearer (median depth) hides part of this one


def occluded_share(z: np.ndarray, mask: np.ndarray, labels: np.ndarray) -> float:
    """Share of the pixels just outside ``mask`` that belong to another, nearer leaf of ``labels``."""
    ys, xs = np.nonzero(mask)
    y0, y1 = max(ys.min() - 2, 0), min(ys.max() + 3, mask.shape[0])
    x0, x1 = max(xs.min() - 2, 0), min(xs.max() + 3, mask.shape[1])
    m = mask[y0:y1, x0:x1]
    ring = cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~m
    if not ring.any():
        return 0.0
    lab, zc = labels[y0:y1, x0:x1], z[y0:y1, x0:x1]
    own = np.nanmedian(zc[m]) if np.isfinite(zc[m]).any() else np.nan
    hidden = 0
    for other in np.unique(lab[ring]):
        if other == 0 or (lab[m] == other).all():
            continue
        there = ring & (lab == other)
        with np.errstate(invalid="ignore"):
            zo = np.nanmedian(np.where(lab == other, zc, np.nan)) if np.isfinite(zc[lab == other]).any() else np.nan
        if np.isfinite(zo) and np.isfinite(own) and zo < own - NEARER_CM:
            hidden += int(there.sum())
    return hidden / int(ring.sum())


def leaf_pose(z: np.ndarray, mask: np.ndarray, cm: ColourModel, labels: np.ndarray | None = None,
              origin: tuple[int, int] = (0, 0), frame: tuple[int, int] | None = None,
              surface: np.ndarray | None = None) -> dict:
    """``origin``: the image pixel (x, y) of ``z[0, 0]`` for a window; ``frame``: the image's
    (height, width) then (default: the arrays are the whole image). ``surface``: the leaf's
    fitted depth (:func:`processing.measure.area.leaf_surface`, same frame as ``z``): centroid and
    plane from it at every leaf pixel, not from the measured depths (stereo puts whole patches of a
    leaf at the background's depth; the fit has left them out)."""
    h, w = frame or mask.shape
    my, mx = np.nonzero(mask)
    ox, oy = origin
    border = bool(my.size) and bool(my.min() + oy == 0 or my.max() + oy == h - 1 or mx.min() + ox == 0
                                    or mx.max() + ox == w - 1)
    occ = occluded_share(z, mask, labels) if labels is not None and my.size else 0.0
    src = z if surface is None else surface
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(src[my, mx]) & (src[my, mx] > 0)
    ys, xs = my[ok], mx[ok]
    if len(ys) < 3:
        return dict(cx_cm=float("nan"), cy_cm=float("nan"), cz_cm=float("nan"), facing=0.0, whole=not border,
                    occluded=occ)
    Z = src[ys, xs].astype(float)
    # Depths matched to another surface would tip the plane: keep those near the median depth.
    med = np.median(Z)
    near = np.abs(Z - med) <= 3 * 1.4826 * np.median(np.abs(Z - med)) + 1.0
    if near.sum() >= 3 and surface is None:  # (a fitted surface has no such depths)
        ys, xs, Z = ys[near], xs[near], Z[near]
    X, Y = cm.backproject(xs + ox, ys + oy, Z)
    P = np.stack([X, Y, Z], 1)
    c = np.median(P, 0)
    q = P - P.mean(0)
    # The plane's normal: the direction of least spread.
    _, _, vt = np.linalg.svd(q[:: max(1, len(q) // 4000)], full_matrices=False)
    return dict(cx_cm=float(c[0]), cy_cm=float(c[1]), cz_cm=float(c[2]), facing=float(abs(vt[-1][2])),
                whole=not border, occluded=occ)
