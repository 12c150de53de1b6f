"""Where a detected leaf is and how it faces the camera (camera-local cm), for fusing views.

Centroid: the mean 3-D point of the leaf's pixels with a depth. Facing: |n_z| of the
least-squares plane through those points (1 = faces the camera). Whole: the leaf's mask
does not touch the image border (a leaf cut by the frame is a partial view).
"""

from __future__ import annotations

import numpy as np

from calibration.models import ColourModel


def leaf_pose(z: np.ndarray, mask: np.ndarray, cm: ColourModel) -> dict:
    h, w = mask.shape
    border = bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    ys, xs = np.nonzero(mask & np.isfinite(z) & (z > 0))
    if len(ys) < 3:
        return dict(cx_cm=float("nan"), cy_cm=float("nan"), cz_cm=float("nan"), facing=0.0, whole=not border)
    Z = z[ys, xs].astype(float)
    # Depths matched to another surface would tip the plane: keep those near the median depth.
    med = np.median(Z)
    near = np.abs(Z - med) <= 3 * 1.4826 * np.median(np.abs(Z - med)) + 1.0
    if near.sum() >= 3:
        ys, xs, Z = ys[near], xs[near], Z[near]
    X, Y = cm.backproject(xs, ys, Z)
    P = np.stack([X, Y, Z], 1)
    c = np.median(P, 0)
    q = P - P.mean(0)
    # The plane's normal: the direction of least spread.
    _, _, vt = np.linalg.svd(q[:: max(1, len(q) // 4000)], full_matrices=False)
    return dict(cx_cm=float(c[0]), cy_cm=float(c[1]), cz_cm=float(c[2]), facing=float(abs(vt[-1][2])),
                whole=not border)
