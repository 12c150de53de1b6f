"""A seeded greenhouse row seen sideways from the trolley: plants, leaves, pots with QR labels, pipes.

World frame (cm): X along the trolley's travel, Y pointing down (height h above
the floor is Y = -h; image rows grow with Y), Z away from the cameras. Rig r's
colour camera sits at ``(s*i, -height_r, 0)`` for trigger i, looking along +Z.

    scene = Scene.generate(seed=1, trolley=TrolleyParams(), n_plants=6)
    scene.plants[0].id, scene.plants[0].label_centre, scene.leaves[3].area_cm2

Same seed and parameters -> the same scene, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from rigd.sim.mesh import (Kind, LeafShape, Mesh, box, leaf_frame, leaf_mesh, midrib_length, quad, soup,
                           triangle_areas, tube)
from rigd.sim.noise import TILE, normal_bank, rng_for, texture_tile
from rigd.sim.params import SceneParams, TrolleyParams

LEAF_NU, LEAF_NV = 9, 5
BACKGROUND_ALBEDO = (0.12, 0.12, 0.13)
BACKGROUND_IR = 0.15


@dataclass
class Leaf:
    id: int  # >= 1, the value in the leaf-id masks
    plant_index: int  # -1 for a leaf not on a plant (test scenes)
    area_cm2: float  # true 3D area of the rendered mesh
    length_cm: float  # arc length of the midrib, base to tip
    chord_cm: float  # straight distance base -> tip
    centroid: tuple[float, float, float]
    mesh: Mesh = field(repr=False)
    normal: tuple[float, float, float] = (0.0, 0.0, -1.0)  # area-weighted mean unit normal, towards the cameras


@dataclass
class Plant:
    index: int
    id: str  # the text of its QR label, e.g. SPICY-G017-P03
    x_cm: float
    stem_z_cm: float
    pot_front_z_cm: float
    label_centre: tuple[float, float, float]  # world cm, on the pot's front face
    label_size_cm: float
    leaf_ids: list[int] = field(default_factory=list)

    @property
    def label_object_id(self) -> int:
        return self.index + 1

    def label_corners(self) -> np.ndarray:
        """(4, 3) corners of the label card: top-left, top-right, bottom-right, bottom-left (image order)."""
        x, y, z = self.label_centre
        h = self.label_size_cm / 2.0
        return np.array([[x - h, y - h, z], [x + h, y - h, z], [x + h, y + h, z], [x - h, y + h, z]])


class Scene:
    """Objects as meshes plus their truth. Build with :meth:`generate` or :meth:`empty` + ``add_*``."""

    def __init__(self, seed: int, trolley: TrolleyParams, params: SceneParams, preset: str = "clean"):
        from rigd.sim import presets

        self.seed = int(seed)
        self.trolley = trolley
        self.params = params
        self.preset = presets.check(preset)
        self.look = presets.look(preset)  # GreenhouseParams, None for "clean"
        self.meshes: list[Mesh] = []
        self.plants: list[Plant] = []
        self.leaves: list[Leaf] = []

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def empty(cls, trolley: TrolleyParams | None = None, params: SceneParams | None = None, seed: int = 0,
              preset: str = "clean") -> Scene:
        """No objects; with ``preset="greenhouse"`` the greenhouse light and camera effects still apply."""
        return cls(seed, trolley or TrolleyParams(), params or SceneParams(n_plants=0), preset)

    @classmethod
    def generate(
        cls,
        seed: int,
        trolley: TrolleyParams | None = None,
        n_plants: int | None = None,
        params: SceneParams | None = None,
        preset: str = "clean",
    ) -> Scene:
        from rigd.sim import presets

        params = params or presets.scene_params(preset)
        if n_plants is not None:
            params = params.model_copy(update={"n_plants": int(n_plants)})
        scene = cls(seed, trolley or TrolleyParams(), params, preset)
        rng = rng_for(seed, 0)
        if scene.look is not None:
            from rigd.sim.greenhouse import build

            build(scene, rng)
            return scene
        for k in range(params.n_plants):
            scene._add_plant(k, rng)
        scene._add_pipes()
        return scene

    @property
    def label_height_cm(self) -> float:
        if self.params.label_height_cm is not None:
            return self.params.label_height_cm
        return min(r.height_cm for r in self.trolley.rigs)

    def add_mesh(self, mesh: Mesh) -> Mesh:
        self.meshes.append(mesh)
        self.__dict__.pop("soup", None)
        self.__dict__.pop("leaf_triangles", None)
        self.__dict__.pop("effects", None)
        return mesh

    def add_leaf(self, vertices, faces, plant_index: int = -1, length_cm: float | None = None,
                 chord_cm: float | None = None, albedo=(0.20, 0.50, 0.13), ir_albedo: float = 0.7,
                 uv: np.ndarray | None = None) -> Leaf:
        """Add any triangulated surface as a leaf; its truth area is the mesh's area."""
        v, f = np.asarray(vertices, float), np.asarray(faces, int)
        lid = len(self.leaves) + 1
        mesh = self.add_mesh(Mesh(v, f, Kind.LEAF, lid, albedo, ir_albedo, uv=uv))
        area = float(triangle_areas(v[f]).sum())
        if length_cm is None:
            length_cm = float(np.ptp(v, axis=0).max())
        cross = np.cross(v[f][:, 1] - v[f][:, 0], v[f][:, 2] - v[f][:, 0])  # |cross| = 2 x area: area weighting
        n = cross.sum(0)
        n = n / max(float(np.linalg.norm(n)), 1e-12)
        if n[2] > 0:
            n = -n
        leaf = Leaf(lid, plant_index, area, float(length_cm), float(length_cm if chord_cm is None else chord_cm),
                    tuple(float(c) for c in v.mean(0)), mesh, tuple(float(c) for c in n))
        self.leaves.append(leaf)
        return leaf

    def add_square_leaf(self, centre, size_cm: float) -> Leaf:
        """A flat square leaf facing the cameras (test geometry)."""
        v, f = quad(centre, size_cm, size_cm)
        return self.add_leaf(v, f, length_cm=size_cm)

    def add_marker(self, centre, size_cm: float = 1.0, albedo=(0.95, 0.95, 0.95)) -> Mesh:
        v, f = quad(centre, size_cm, size_cm)
        return self.add_mesh(Mesh(v, f, Kind.MARKER, 1, albedo, 0.9, textured=False))

    def _add_plant(self, k: int, rng: np.random.Generator) -> None:
        p = self.params
        plant = self._add_pot(k, rng)
        x, stem_z = plant.x_cm, plant.stem_z_cm
        # stem: slightly leaning, from the pot to above the top leaf
        lean = rng.uniform(-4.0, 4.0, size=2)
        s0 = np.array([x, -p.pot_top_cm, stem_z])
        s1 = np.array([x + lean[0], -(p.plant_top_cm + 5.0), stem_z + lean[1]])
        v, f = tube(s0, s1, 0.6, sides=6, segments=8)
        self.add_mesh(Mesh(v, f, Kind.STEM, k + 1, (0.22, 0.40, 0.15), 0.6))
        for _ in range(p.leaves_per_plant):
            self._add_plant_leaf(plant, s0, s1, rng)

    def _add_pot(self, k: int, rng: np.random.Generator) -> Plant:
        """Plant k's position, id, pot and QR label (the draws every preset shares)."""
        p = self.params
        x = p.first_plant_x_cm + k * p.plant_spacing_cm + rng.uniform(-3.0, 3.0)
        stem_z = rng.uniform(p.stem_z_min_cm, p.stem_z_max_cm)
        genotype = int(rng.integers(1, 100))
        pid = f"SPICY-G{genotype:03d}-P{k + 1:02d}"
        half = p.pot_width_cm / 2.0
        front = stem_z - half
        label_c = (x, -self.label_height_cm, front - 0.05)
        plant = Plant(k, pid, x, stem_z, front, label_c, p.label_size_cm)
        self.plants.append(plant)
        v, f = box(x - half, x + half, -p.pot_top_cm, -p.pot_bottom_cm, front, front + p.pot_width_cm)
        self.add_mesh(Mesh(v, f, Kind.POT, k + 1, (0.10, 0.10, 0.11), 0.35))
        v, f = quad(label_c, p.label_size_cm, p.label_size_cm)
        self.add_mesh(Mesh(v, f, Kind.LABEL, plant.label_object_id, (1.0, 1.0, 1.0), 0.8, textured=False))
        return plant

    def _add_plant_leaf(self, plant: Plant, s0, s1, rng: np.random.Generator) -> None:
        p = self.params
        lo, hi = p.pot_top_cm + 10.0, p.plant_top_cm
        area = float(np.exp(rng.uniform(np.log(p.leaf_area_min_cm2), np.log(p.leaf_area_max_cm2))))
        aspect, droop, cup = rng.uniform(0.42, 0.6), rng.uniform(0.05, 0.35), rng.uniform(0.0, 0.15)
        shade = rng.uniform(0.85, 1.15, size=3)
        petiole = rng.uniform(2.0, 5.0)  # cm from the stem to the blade
        for _attempt in range(30):  # redraw the pose until the blade lies in the allowed volume
            h = rng.uniform(lo, hi)
            t = (h - p.pot_top_cm) / (p.plant_top_cm + 5.0 - p.pot_top_cm)
            stem_pt = s0 + t * (s1 - s0)
            phi, elev, roll = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(-35, 35)), np.radians(rng.uniform(-40, 40))
            axis, side, normal = leaf_frame(phi, elev, roll)
            base = stem_pt + petiole * axis
            shape = LeafShape(base, axis, side, normal, 1.0, aspect, droop, cup, LEAF_NU, LEAF_NV)
            v1, f = leaf_mesh(shape)
            shape.length = float(np.sqrt(area / triangle_areas(v1[f]).sum()))
            v, f = leaf_mesh(shape)
            z_ok = v[:, 2].min() >= p.leaf_z_min_cm and v[:, 2].max() <= p.leaf_z_max_cm
            if z_ok and (-v[:, 1]).min() >= p.pot_top_cm + 2.0:  # above the pots: labels stay readable
                albedo = tuple(np.clip(np.array([0.20, 0.50, 0.13]) * shade, 0, 1))
                mid = v.reshape(LEAF_NU, LEAF_NV, 3)[:, LEAF_NV // 2]
                leaf = self.add_leaf(v, f, plant.index, midrib_length(v, LEAF_NU, LEAF_NV),
                                     float(np.linalg.norm(mid[-1] - mid[0])), albedo=albedo)
                plant.leaf_ids.append(leaf.id)
                pv, pf = tube(stem_pt, base, 0.25, sides=4)
                self.add_mesh(Mesh(pv, pf, Kind.STEM, plant.index + 1, (0.22, 0.40, 0.15), 0.6))
                return

    def _add_pipes(self) -> None:
        p = self.params
        x0 = p.first_plant_x_cm - 2 * p.plant_spacing_cm - 100.0
        x1 = p.first_plant_x_cm + (p.n_plants + 2) * p.plant_spacing_cm + 100.0
        for h in p.pipe_heights_cm:
            v, f = tube((x0, -h, p.pipe_z_cm), (x1, -h, p.pipe_z_cm), p.pipe_radius_cm, sides=10,
                        segments=max(1, int((x1 - x0) / 20.0)))
            self.add_mesh(Mesh(v, f, Kind.PIPE, 0, (0.55, 0.55, 0.52), 0.5, textured=False))

    # -- what the renderers use ---------------------------------------------------------------
    @cached_property
    def soup(self):
        rng = rng_for(self.seed, 1)
        offsets = rng.integers(0, TILE, size=(len(self.meshes), 2))
        return soup(self.meshes, BACKGROUND_ALBEDO, BACKGROUND_IR, offsets)

    @cached_property
    def texture(self) -> np.ndarray:
        return texture_tile(self.seed)

    @cached_property
    def leaf_triangles(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, 3, 3) triangles of all leaves and the leaf id of each."""
        s = self.soup
        m = s.kind[:-1] == Kind.LEAF
        return s.tris[m], s.object_id[:-1][m]

    @cached_property
    def noise_bank(self) -> np.ndarray:
        return normal_bank(self.seed)

    @cached_property
    def effects(self):
        """The greenhouse look's per-scene state (sun, shadow map, leaf coordinates); None for "clean"."""
        if self.look is None:
            return None
        from rigd.sim.effects import LookState

        return LookState(self)

    def plant_by_label_object(self, object_id: int) -> Plant:
        return self.plants[object_id - 1]

    def shift_cm(self, trigger: int) -> float:
        return self.trolley.baseline_cm * trigger

    def colour_centre(self, rig: int, trigger: int) -> tuple[float, float, float]:
        return (self.shift_cm(trigger), -self.trolley.rigs[rig].height_cm, 0.0)

    def tof_centre(self, rig: int, trigger: int) -> tuple[float, float, float]:
        cam = self.trolley.rigs[rig].camera
        return (self.shift_cm(trigger) + cam.x0, -self.trolley.rigs[rig].height_cm + cam.y0, 0.0)

    def depthcam_centre(self, trigger: int) -> tuple[float, float, float]:
        d = self.trolley.depthcam
        low = min(r.height_cm for r in self.trolley.rigs)
        return (self.shift_cm(trigger) + d.x_offset_cm, -low + d.y_offset_cm, 0.0)

    def truth_summary(self) -> dict:
        """Plants and leaves as plain JSON-able data."""
        return {
            "plants": [
                {"index": pl.index, "id": pl.id, "x_cm": pl.x_cm, "stem_z_cm": pl.stem_z_cm,
                 "pot_front_z_cm": pl.pot_front_z_cm, "label_centre_cm": list(pl.label_centre),
                 "label_size_cm": pl.label_size_cm, "leaf_ids": pl.leaf_ids}
                for pl in self.plants
            ],
            "leaves": [
                {"id": lf.id, "plant_index": lf.plant_index, "area_cm2": lf.area_cm2, "length_cm": lf.length_cm,
                 "chord_cm": lf.chord_cm,
                 "centroid_cm": [float(c) for c in lf.centroid], "normal": [round(c, 6) for c in lf.normal]}
                for lf in self.leaves
            ],
        }
