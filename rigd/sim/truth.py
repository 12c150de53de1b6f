"""Ground truth of a rendered trigger: depth and leaf-id masks, which QR labels are visible where."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from rigd.sim.mesh import Kind


@dataclass
class LabelSighting:
    """One plant's QR label as seen in one colour image."""

    plant_index: int
    plant_id: str
    bbox: tuple[int, int, int, int]  # x_min, y_min, x_max, y_max of the visible label pixels (inclusive)
    visible_px: int
    projected_px: float  # area of the whole card's projection (unoccluded, may lie partly outside)
    in_frame: bool  # all four corners inside the image

    @property
    def fraction(self) -> float:
        return self.visible_px / self.projected_px if self.projected_px > 0 else 0.0


@dataclass
class LeafSighting:
    """How much of one leaf an image shows."""

    leaf_id: int
    visible_px: int
    projected_px: float  # area of the leaf's whole projection (sum over its triangles), unoccluded
    in_frame: bool  # every vertex inside the image

    @property
    def fraction(self) -> float:
        return self.visible_px / self.projected_px if self.projected_px > 0 else 0.0

    @property
    def complete(self) -> bool:
        """Whole leaf in the image and (almost) nothing in front of it."""
        return self.in_frame and self.fraction >= 0.97


@dataclass
class RigTruth:
    colour_depth: np.ndarray  # (480, 1280) float32, Z cm of the surface seen (background: its plane)
    colour_leaf_id: np.ndarray  # (480, 1280) int32, 0 = not a leaf
    colour_kind: np.ndarray  # (480, 1280) uint8, rigd.sim.mesh.Kind
    tof_depth: np.ndarray  # (50, 64) float32, Z cm; rows 48-49 = 0
    tof_leaf_id: np.ndarray  # (50, 64) int32
    labels: list[LabelSighting]
    leaves: dict[int, LeafSighting]  # colour image, leaves with at least one visible pixel
    colour_specular: np.ndarray | None = None  # greenhouse: (480, 1280) bool, pixels with a highlight

    def leaf_pixels(self) -> dict[int, int]:
        ids, n = np.unique(self.colour_leaf_id[self.colour_leaf_id > 0], return_counts=True)
        return {int(i): int(c) for i, c in zip(ids, n)}


@dataclass
class DepthCamTruth:
    depth: np.ndarray  # (235, 237) float32, Z cm
    leaf_id: np.ndarray  # (235, 237) int32
    labels: list[LabelSighting]  # in the depth camera's RGB image


@dataclass
class TriggerTruth:
    trigger: int
    shift_cm: float
    rigs: dict[str, RigTruth]
    depthcam: DepthCamTruth | None

    def summary(self) -> dict:
        """JSON-able per-trigger summary (masks go to the .npz, see :meth:`arrays`)."""
        out = {"trigger": self.trigger, "shift_cm": self.shift_cm, "rigs": {}}
        for name, rt in self.rigs.items():
            out["rigs"][name] = {
                "labels": [_sighting_dict(s) for s in rt.labels],
                "leaves": {str(k): _leaf_dict(v) for k, v in sorted(rt.leaves.items())},
                "tof_leaf_ids": sorted(int(i) for i in np.unique(rt.tof_leaf_id) if i > 0),
            }
        if self.depthcam is not None:
            out["depthcam"] = {"labels": [_sighting_dict(s) for s in self.depthcam.labels]}
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        a = {}
        for name, rt in self.rigs.items():
            a[f"{name}_colour_depth"] = rt.colour_depth
            a[f"{name}_colour_leaf_id"] = rt.colour_leaf_id
            a[f"{name}_colour_kind"] = rt.colour_kind
            a[f"{name}_tof_depth"] = rt.tof_depth
            a[f"{name}_tof_leaf_id"] = rt.tof_leaf_id
            if rt.colour_specular is not None:
                a[f"{name}_colour_specular"] = rt.colour_specular
        if self.depthcam is not None:
            a["depthcam_depth"] = self.depthcam.depth
            a["depthcam_leaf_id"] = self.depthcam.leaf_id
        return a


def _sighting_dict(s: LabelSighting) -> dict:
    d = asdict(s)
    d["bbox"] = list(s.bbox)
    d["fraction"] = round(s.fraction, 4)
    return d


def _leaf_dict(s: LeafSighting) -> dict:
    return {"visible_px": s.visible_px, "projected_px": round(s.projected_px, 1), "in_frame": s.in_frame,
            "fraction": round(s.fraction, 4), "complete": s.complete}


def leaf_sightings(scene, cam, leaf_id: np.ndarray) -> dict[int, LeafSighting]:
    """Visible pixels of every leaf in ``leaf_id`` against its unoccluded projection in ``cam``."""
    n = len(scene.leaves)
    visible = np.bincount(leaf_id.ravel(), minlength=n + 1)
    out: dict[int, LeafSighting] = {}
    ids = np.flatnonzero(visible[1:]) + 1
    if len(ids) == 0:
        return out
    tris, tri_leaf = scene.leaf_triangles
    x, y = cam.project(tris)
    area = 0.5 * np.abs((x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0]))
    projected = np.bincount(tri_leaf, weights=area, minlength=n + 1)
    inside = (x >= -0.5).all(1) & (x <= cam.width - 0.5).all(1) & (y >= -0.5).all(1) & (y <= cam.height - 0.5).all(1)
    outside_count = np.bincount(tri_leaf, weights=(~inside).astype(float), minlength=n + 1)
    for i in ids:
        out[int(i)] = LeafSighting(int(i), int(visible[i]), float(projected[i]), bool(outside_count[i] == 0))
    return out


def _polygon_area(x, y) -> float:
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def label_sightings(scene, cam, kind: np.ndarray, obj: np.ndarray) -> list[LabelSighting]:
    """Every label with at least one visible pixel in the view ``cam`` rendered as (kind, obj)."""
    ys, xs = np.nonzero(kind == Kind.LABEL)
    out = []
    if len(ys) == 0:
        return out
    ids = obj[ys, xs]
    for oid in np.unique(ids):
        m = ids == oid
        plant = scene.plant_by_label_object(int(oid))
        cx, cy = cam.project(plant.label_corners())
        inside = bool(np.all((cx >= -0.5) & (cx <= cam.width - 0.5) & (cy >= -0.5) & (cy <= cam.height - 0.5)))
        out.append(LabelSighting(
            plant.index, plant.id,
            (int(xs[m].min()), int(ys[m].min()), int(xs[m].max()), int(ys[m].max())),
            int(m.sum()), _polygon_area(cx, cy), inside,
        ))
    return out
