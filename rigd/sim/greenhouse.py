"""Geometry of the ``greenhouse`` preset: a dense row of trained peppers and the greenhouse around it.

Per plant (pot and QR label as in ``clean``): a short main stem forking into 2-3
trained stems, 30-80 leaves on petioles spread over the stems (area min + (max -
min) * Beta, mean ~100 cm², as seed 000's manual measurements), leaf colour by age
(young leaves at the top lighter), fruits and flowers. Leaves reach towards the
neighbours, so leaves of adjacent plants interleave at similar depth. Around it:
the heating pipes, white floor plastic, greenhouse posts, labels on sticks and the
next row 1.5-2.5 m behind (green leaf cards in front of a dark green canopy).
Every draw comes from the scene's seeded generator, so the same seed gives the same scene.
"""

from __future__ import annotations

import numpy as np

from rigd.sim.mesh import (Kind, LeafShape, Mesh, box, ellipsoid, fan, leaf_frame, leaf_mesh, leaf_uv, midrib_length,
                           triangle_areas, tube)

LEAF_NU, LEAF_NV = 9, 5
STEM_ALBEDO = (0.20, 0.38, 0.13)
OLD_LEAF, YOUNG_LEAF = np.array([0.10, 0.33, 0.08]), np.array([0.30, 0.62, 0.17])
FRUIT_COLOURS = (((0.09, 0.30, 0.07), 0.6), ((0.55, 0.05, 0.03), 0.25), ((0.75, 0.52, 0.04), 0.15))


def build(scene, rng: np.random.Generator) -> None:
    p, gh = scene.params, scene.look
    for k in range(p.n_plants):
        _plant(scene, k, rng)
    scene._add_pipes()
    # far things fill a wider view: extend the clutter beyond the pipes' range
    x0 = p.first_plant_x_cm - 2 * p.plant_spacing_cm - 350.0
    x1 = p.first_plant_x_cm + (p.n_plants + 2) * p.plant_spacing_cm + 350.0
    stem_z = float(np.mean([pl.stem_z_cm for pl in scene.plants])) if scene.plants else p.stem_z_max_cm
    row_z = stem_z + rng.uniform(*gh.next_row_gap_cm)
    _floor(scene, x0, x1, gh)
    _posts(scene, x0, x1, rng, gh)
    _next_row(scene, x0, x1, row_z, rng, gh)
    for h in p.pipe_heights_cm:  # the next row's heating pipes
        v, f = tube((x0, -h, row_z - 45.0), (x1, -h, row_z - 45.0), p.pipe_radius_cm, sides=10, segments=4)
        scene.add_mesh(Mesh(v, f, Kind.PIPE, 0, (0.55, 0.55, 0.52), 0.5, textured=False))


def _stem_point(path: np.ndarray, height: float) -> np.ndarray:
    """Point of a stem polyline (ordered bottom-up) at ``height`` (cm above the floor)."""
    h = -path[:, 1]
    return np.array([np.interp(height, h, path[:, i]) for i in range(3)])


def _plant(scene, k: int, rng: np.random.Generator) -> None:
    p, gh = scene.params, scene.look
    plant = scene._add_pot(k, rng)
    x, z = plant.x_cm, plant.stem_z_cm
    top = p.plant_top_cm + 5.0
    fork_h = rng.uniform(p.pot_top_cm + 8.0, p.pot_top_cm + 25.0)
    base, fork = np.array([x, -p.pot_top_cm, z]), np.array([x + rng.uniform(-1.5, 1.5), -fork_h, z])
    v, f = tube(base, fork, 0.8, sides=6, segments=2)
    scene.add_mesh(Mesh(v, f, Kind.STEM, k + 1, STEM_ALBEDO, 0.6))
    n_stems = int(rng.integers(gh.stems_min, max(gh.stems_min, gh.stems_max) + 1))
    paths = []
    for j in range(n_stems):
        frac = (j - (n_stems - 1) / 2) / max((n_stems - 1) / 2, 1.0) if n_stems > 1 else 0.0
        tip = np.array([x + gh.stem_spread_cm * frac + rng.uniform(-3, 3), -top, z + rng.uniform(-7, 7)])
        mid = fork + 0.5 * (tip - fork) + np.array([rng.uniform(-4, 4), 0.0, rng.uniform(-4, 4)])
        path = np.array([fork, mid, tip])
        for a, b in zip(path[:-1], path[1:]):
            v, f = tube(a, b, 0.55, sides=6, segments=4)
            scene.add_mesh(Mesh(v, f, Kind.STEM, k + 1, STEM_ALBEDO, 0.6))
        paths.append(path)
    for _ in range(int(rng.integers(gh.leaves_min, max(gh.leaves_min, gh.leaves_max) + 1))):
        _leaf(scene, plant, paths[int(rng.integers(len(paths)))], fork_h, top, rng)
    for _ in range(int(rng.integers(gh.fruits_min, max(gh.fruits_min, gh.fruits_max) + 1))):
        _fruit(scene, k, paths[int(rng.integers(len(paths)))], fork_h, top, rng)
    for _ in range(int(rng.integers(gh.flowers_min, max(gh.flowers_min, gh.flowers_max) + 1))):
        _flower(scene, k, paths[int(rng.integers(len(paths)))], top, rng)
    if gh.stick_labels:
        _stick_label(scene, plant, rng)


def _leaf_area(p, gh, rng) -> float:
    lo, hi = p.leaf_area_min_cm2, p.leaf_area_max_cm2
    m = np.clip((gh.leaf_area_mean_cm2 - lo) / (hi - lo), 0.05, 0.95)
    a = gh.leaf_area_beta_a
    return float(lo + (hi - lo) * rng.beta(a, a * (1 - m) / m))


def _leaf(scene, plant, path, fork_h: float, top: float, rng: np.random.Generator) -> None:
    p, gh = scene.params, scene.look
    area = _leaf_area(p, gh, rng)
    aspect, droop, cup = rng.uniform(0.38, 0.55), rng.uniform(0.1, 0.45), rng.uniform(0.0, 0.2)
    petiole = rng.uniform(2.0, 6.0)
    lo = max(fork_h, p.pot_top_cm + 10.0)
    for _attempt in range(30):  # redraw the pose until the blade lies in the allowed volume
        h = rng.uniform(lo, p.plant_top_cm)
        stem_pt = _stem_point(path, h)
        phi, elev, roll = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(-60, 30)), np.radians(rng.uniform(-65, 65))
        axis, side, normal = leaf_frame(phi, elev, roll)
        reach = rng.uniform(0.0, gh.leaf_reach_cm) * np.array([np.cos(phi), 0.0, np.sin(phi)])
        base = stem_pt + petiole * axis + reach
        shape = LeafShape(base, axis, side, normal, 1.0, aspect, droop, cup, LEAF_NU, LEAF_NV)
        v1, f = leaf_mesh(shape)
        shape.length = float(np.sqrt(area / triangle_areas(v1[f]).sum()))
        v, f = leaf_mesh(shape)
        if (v[:, 2].min() >= gh.leaf_z_min_cm and v[:, 2].max() <= gh.leaf_z_max_cm
                and (-v[:, 1]).min() >= p.pot_top_cm + 2.0):  # above the pots: labels stay readable
            young = float(np.clip((h - lo) / (p.plant_top_cm - lo) + rng.normal(0, 0.12), 0, 1)) ** 1.5
            albedo = np.clip((OLD_LEAF + young * (YOUNG_LEAF - OLD_LEAF)) * rng.uniform(0.9, 1.1, 3), 0, 1)
            mid = v.reshape(LEAF_NU, LEAF_NV, 3)[:, LEAF_NV // 2]
            leaf = scene.add_leaf(v, f, plant.index, midrib_length(v, LEAF_NU, LEAF_NV),
                                  float(np.linalg.norm(mid[-1] - mid[0])), albedo=tuple(albedo),
                                  uv=leaf_uv(shape))
            plant.leaf_ids.append(leaf.id)
            pv, pf = tube(stem_pt, base, 0.22, sides=4)
            scene.add_mesh(Mesh(pv, pf, Kind.STEM, plant.index + 1, STEM_ALBEDO, 0.6))
            return


def _fruit(scene, k: int, path, fork_h: float, top: float, rng: np.random.Generator) -> None:
    p, gh = scene.params, scene.look
    h = rng.uniform(max(fork_h, p.pot_top_cm + 20.0), top - 30.0)
    node = _stem_point(path, h)
    phi = rng.uniform(0, 2 * np.pi)
    r = rng.uniform(3.0, 4.2)
    length = rng.uniform(6.0, 10.0)
    centre = node + np.array([np.cos(phi) * (r + 1.0), length / 2 + 1.0, np.sin(phi) * (r + 1.0)])
    centre[2] = np.clip(centre[2], gh.leaf_z_min_cm + r, gh.leaf_z_max_cm - r)
    u = rng.uniform()
    colour = next(c for c, w in _cumulative(FRUIT_COLOURS) if u <= w)
    v, f = ellipsoid(centre, (r, length / 2, r), nu=14, nv=8)
    scene.add_mesh(Mesh(v, f, Kind.FRUIT, k + 1, colour, 0.55))
    v, f = tube(node, centre - np.array([0.0, length / 2 - 0.3, 0.0]), 0.3, sides=4)
    scene.add_mesh(Mesh(v, f, Kind.STEM, k + 1, STEM_ALBEDO, 0.6))


def _cumulative(weighted):
    total = 0.0
    for c, w in weighted:
        total += w
        yield c, total if total < 0.999 else 1.0


def _flower(scene, k: int, path, top: float, rng: np.random.Generator) -> None:
    node = _stem_point(path, rng.uniform(top - 70.0, top - 5.0))
    phi = rng.uniform(0, 2 * np.pi)
    centre = node + np.array([2.0 * np.cos(phi), 1.0, 2.0 * np.sin(phi)])
    ang = np.linspace(0, 2 * np.pi, 15, endpoint=False)
    radii = rng.uniform(1.0, 1.5) * (0.45 + 0.55 * np.abs(np.cos(2.5 * ang)))  # five petals
    normal = np.array([np.cos(phi), rng.uniform(0.2, 1.0), np.sin(phi) - 0.6])
    v, f = fan(centre, normal, radii)
    scene.add_mesh(Mesh(v, f, Kind.FLOWER, k + 1, (0.92, 0.92, 0.86), 0.85))


def _stick_label(scene, plant, rng: np.random.Generator) -> None:
    """A white plastic tag on a stick in the pot, beside (not over) the QR card."""
    p = scene.params
    side = rng.choice([-1.0, 1.0])
    x = plant.x_cm + side * rng.uniform(5.5, 7.5)
    z = plant.pot_front_z_cm + rng.uniform(2.0, 4.0)
    tip = rng.uniform(50.0, 62.0)
    v, f = tube((x, -(p.pot_top_cm - 1.0), z), (x, -(tip - 9.0), z), 0.35, sides=4)
    scene.add_mesh(Mesh(v, f, Kind.TAG, plant.index + 1, (0.75, 0.72, 0.6), 0.6, textured=False))
    v, f = box(x - 1.5, x + 1.5, -tip, -(tip - 10.0), z - 0.1, z + 0.1)
    scene.add_mesh(Mesh(v, f, Kind.TAG, plant.index + 1, (0.9, 0.9, 0.88), 0.85, textured=False))


def _floor(scene, x0: float, x1: float, gh) -> None:
    """White plastic on the floor (height 0), from under the trolley to the far wall."""
    z0, z1 = 20.0, gh.background_z_cm - 1.0
    v = np.array([[x0, 0.0, z0], [x1, 0.0, z0], [x0, 0.0, z1], [x1, 0.0, z1]])
    a = gh.floor_albedo
    scene.add_mesh(Mesh(v, np.array([[0, 1, 3], [0, 3, 2]]), Kind.FLOOR, 0, (a, a, a * 0.97), 0.9, textured=False))


def _posts(scene, x0: float, x1: float, rng: np.random.Generator, gh) -> None:
    w = gh.post_width_cm / 2.0
    for x in np.arange(x0 + rng.uniform(0, gh.post_spacing_cm), x1, gh.post_spacing_cm):
        v, f = box(x - w, x + w, -450.0, 0.0, gh.post_z_cm - w, gh.post_z_cm + w)
        scene.add_mesh(Mesh(v, f, Kind.POST, 0, (0.58, 0.59, 0.6), 0.55, textured=False))


def _next_row(scene, x0: float, x1: float, row_z: float, rng: np.random.Generator, gh) -> None:
    """Leaf cards scattered in a slab around ``row_z`` (the gaps show the dark far wall)."""
    top = scene.params.plant_top_cm + 20.0
    n = int(gh.next_row_leaves_per_m * (x1 - x0) / 100.0)
    for _ in range(n):
        c = np.array([rng.uniform(x0, x1), -rng.uniform(20.0, top), row_z + rng.normal(0.0, 12.0)])
        axis, side, normal = leaf_frame(rng.uniform(0, 2 * np.pi), rng.uniform(-0.8, 0.5), 0.0)
        length = np.sqrt(rng.uniform(80.0, 300.0) / 0.4)
        shape = LeafShape(c - 0.5 * length * axis, axis, side, normal, length, 0.5, 0.1, 0.0, 3, 3)
        lv, lf = leaf_mesh(shape)
        albedo = tuple(np.clip((OLD_LEAF + rng.uniform() * (YOUNG_LEAF - OLD_LEAF)) * rng.uniform(0.8, 1.1, 3), 0, 1))
        scene.add_mesh(Mesh(lv, lf, Kind.BACK_ROW, 0, albedo, 0.6))
