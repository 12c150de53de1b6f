"""Small facts the linking (:mod:`processing.fuse`) and the pieces step (:mod:`processing.fuse.pieces`)
share about views and tracks: one place each, so the two steps measure and number alike."""

from __future__ import annotations

import numpy as np

from processing.params import Params


def link_weights(p: Params) -> np.ndarray:
    """Weights of (x, y, z) in the linking distances: depth is the centroid's least sure coordinate."""
    return np.array([1.0, 1.0, p.link_z_weight])


def centre(view: dict) -> np.ndarray:
    """A placed view's centroid (x, y, z) in the trolley frame, cm."""
    return np.array([view["x_cm"], view["y_cm"], view["z_cm"]], float)


def is_clear(view: dict, p: Params) -> bool:
    """A view showing the whole leaf: not cut by the frame, not partly hidden (``occluded_max``)."""
    return bool(view["whole"]) and view.get("occluded", 0.0) <= p.occluded_max


def members_of(tracks: list[int]) -> dict[int, list[int]]:
    """Track id -> indices of its detections, in input order."""
    out: dict[int, list[int]] = {}
    for i, k in enumerate(tracks):
        out.setdefault(k, []).append(i)
    return out


def renumber(tracks: list[int]) -> list[int]:
    """Track ids 0.. in order of first appearance."""
    new: dict[int, int] = {}
    return [new.setdefault(k, len(new)) for k in tracks]
