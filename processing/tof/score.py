"""Scoring a ToF segmentation against truth leaf ids (tests and bench/tof_segment.py share it).

Per truth leaf of at least ``min_px`` pixels, with s the segment overlapping it most:
detected = IoU(s, leaf) >= 0.5; else under-segmented when s lies mostly (> 50 %) on
other things (leaves merged), else over-segmented when s covers < 50 % of the leaf (split),
else missed. A probing target is ok when its pixel lies on the segment's intended truth
leaf (the one most of the segment lies on) at least 1 px inside it (Euclidean clearance
>= 2: every 8-neighbour on the leaf) and the normal is within ``max_deg`` of the truth normal.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def match(labels: np.ndarray, truth: np.ndarray, min_px: int) -> dict:
    truth = truth[: labels.shape[0]]
    ids, counts = np.unique(truth[truth > 0], return_counts=True)
    big = ids[counts >= min_px]
    nl = int(labels.max()) + 1
    nt = int(truth.max()) + 1
    joint = np.bincount(labels.ravel() * nt + truth.ravel(), minlength=nl * nt).reshape(nl, nt)
    seg_px, leaf_px = joint.sum(1), joint.sum(0)
    out = dict(leaves=len(big), detected=0, over=0, under=0, missed=0, ious=[])
    for t in big:
        col = joint[1:, t]
        if col.sum() == 0:
            out["missed"] += 1
            continue
        s = int(np.argmax(col)) + 1
        inter = joint[s, t]
        iou = inter / (seg_px[s] + leaf_px[t] - inter)
        out["ious"].append(float(iou))
        if iou >= 0.5:
            out["detected"] += 1
        elif inter / seg_px[s] < 0.5:
            out["under"] += 1
        elif inter / leaf_px[t] < 0.5:
            out["over"] += 1
        else:
            out["missed"] += 1
    return out


def intended_leaf(labels: np.ndarray, truth: np.ndarray, label: int) -> int:
    ids = truth[: labels.shape[0]][labels == label]
    ids = ids[ids > 0]
    return int(np.bincount(ids).argmax()) if len(ids) else 0


def probe_ok(leaf, labels: np.ndarray, truth: np.ndarray, truth_normal: np.ndarray, max_deg: float = 20.0) -> dict:
    """``truth_normal``: (rows, 64, 3) per-pixel truth surface normals (any sign)."""
    truth = truth[: labels.shape[0]]
    want = intended_leaf(labels, truth, leaf.label)
    tx, ty = leaf.target_px
    on = want > 0 and truth[ty, tx] == want
    clear = float(ndimage.distance_transform_edt(np.pad(truth == want, 1))[ty + 1, tx + 1]) if on else 0.0
    n = np.asarray(truth_normal[ty, tx], float)
    n = n / max(np.linalg.norm(n), 1e-12)
    ang = float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(n, -np.asarray(leaf.approach))))))))
    return dict(on_leaf=bool(on), clear_px=clear, angle_deg=ang, ok=bool(on and clear >= 2.0 and ang <= max_deg))
