"""The two ends of a detected leaf's long axis, for telling which plant it grows from.

A leaf's centroid sits about half a leaf length from its stem, in the leaf's own direction,
so on a dense row (plants 25 cm apart, leaves reaching 20-30 cm from their stem) the
centroid is often nearer the neighbour's label than its own. The leaf's base, where the
petiole meets the blade, is nearer its own stem. A blade hangs from its petiole: its base is
usually its higher end (the tip droops, and most leaves point downwards from the node).
:func:`leaf_ends` gives each detection both ends; :mod:`processing.plants` prefers the
higher one.

Ends are taken in the image (the mask's principal axis), where the outline is sure, and
placed at the leaf's fitted centroid depth (stereo depth per pixel is the least sure
coordinate, and the x of an end moves only by (depth error / depth) x its offset from the
optical axis).
"""

from __future__ import annotations

import numpy as np

END_SHARE = 0.05  # an end: the mean of the pixels in the outermost 5 % along the axis (robust to one stray pixel)
END_FIELDS = ("top_x_cm", "top_y_cm", "bottom_x_cm", "bottom_y_cm")


def mask_ends(ys: np.ndarray, xs: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x, y) of the higher end, (x, y) of the lower end) in pixels, of the pixel set (ys, xs);
    the ends of its principal axis. Image y grows downwards: the higher end has the smaller y."""
    pts = np.stack([xs, ys], 1).astype(float)
    c = pts.mean(0)
    if len(pts) < 3:
        return (float(c[0]), float(c[1])), (float(c[0]), float(c[1]))
    _, vecs = np.linalg.eigh(np.cov((pts - c).T))
    s = (pts - c) @ vecs[:, -1]
    lo, hi = np.quantile(s, [END_SHARE, 1 - END_SHARE])
    a, b = pts[s <= lo].mean(0), pts[s >= hi].mean(0)
    top, bottom = (a, b) if a[1] <= b[1] else (b, a)
    return (float(top[0]), float(top[1])), (float(bottom[0]), float(bottom[1]))


def leaf_ends(labels: np.ndarray, rows: list[dict], cm) -> list[dict]:
    """``rows`` (one per detected leaf: ``leaf`` = its label, ``cz_cm`` its centroid depth) with
    ``top_x_cm``, ``top_y_cm``, ``bottom_x_cm``, ``bottom_y_cm``: its long axis' higher and lower
    end, camera-local cm at the centroid depth (NaN without a depth). ``cm``: the colour model."""
    out = []
    for row in rows:
        x0, y0 = max(int(row.get("x0", 0)), 0), max(int(row.get("y0", 0)), 0)  # its box, when the row has one
        x1, y1 = int(row.get("x1", labels.shape[1])), int(row.get("y1", labels.shape[0]))
        ys, xs = np.nonzero(labels[y0:y1, x0:x1] == row["leaf"])
        ys, xs = ys + y0, xs + x0
        z = row.get("cz_cm", np.nan)
        if not len(xs) or not np.isfinite(z) or z <= 0:
            out.append(dict(row, **{k: float("nan") for k in END_FIELDS}))
            continue
        (tx, ty), (bx, by) = mask_ends(ys, xs)
        top, bottom = cm.backproject(tx, ty, z), cm.backproject(bx, by, z)
        out.append(dict(row, top_x_cm=float(top[0]), top_y_cm=float(top[1]),
                        bottom_x_cm=float(bottom[0]), bottom_y_cm=float(bottom[1])))
    return out
