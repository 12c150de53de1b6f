"""Triangle meshes of the scene's objects (world cm, Y down) and the flat arrays the rasteriser eats.

Every object is a :class:`Mesh` (vertices, faces, what it is, how it reflects).
:func:`soup` concatenates them once per scene into per-triangle arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from enum import IntEnum

import numpy as np


class Kind(IntEnum):
    """What a pixel shows (the ``kind`` truth mask)."""

    BACKGROUND = 0
    LEAF = 1
    STEM = 2
    POT = 3
    LABEL = 4
    PIPE = 5
    MARKER = 6
    # greenhouse preset only (rigd/sim/greenhouse.py)
    FRUIT = 7
    FLOWER = 8
    POST = 9
    FLOOR = 10
    TAG = 11  # plant labels on sticks (plain tags, not the pots' QR cards)
    BACK_ROW = 12  # the next row of plants, behind this one


@dataclass
class Mesh:
    vertices: np.ndarray  # (n, 3) float64, world cm
    faces: np.ndarray  # (m, 3) int
    kind: Kind
    object_id: int = 0  # leaf id for leaves, label index for labels, else free
    albedo: tuple[float, float, float] = (0.5, 0.5, 0.5)  # colour reflectance 0..1
    ir_albedo: float = 0.5  # reflectance at the ToF's wavelength
    textured: bool = True  # modulate the albedo with the world-fixed noise texture
    uv: np.ndarray | None = None  # (n, 2) leaf surface coordinates, cm: along the midrib, across it (veins)

    def triangles(self) -> np.ndarray:
        return self.vertices[self.faces]

    def kept(self) -> np.ndarray:
        """Mask of the faces the soup keeps (degenerate slivers, e.g. at a leaf's tip, are dropped)."""
        return triangle_areas(self.triangles()) > 1e-9


def triangle_areas(tris: np.ndarray) -> np.ndarray:
    """Areas (cm^2) of (T, 3, 3) triangles."""
    return 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)


def grid_faces(nu: int, nv: int) -> np.ndarray:
    """Two triangles per cell of an nu x nv vertex grid (row-major, index = iu*nv + iv)."""
    iu, iv = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    a = (iu * nv + iv).ravel()
    b, c, d = a + 1, a + nv, a + nv + 1
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def quad(centre, size_x: float, size_y: float) -> tuple[np.ndarray, np.ndarray]:
    """A rectangle facing the cameras (constant Z), centred on ``centre``."""
    cx, cy, cz = centre
    hx, hy = size_x / 2.0, size_y / 2.0
    v = np.array([[cx - hx, cy - hy, cz], [cx + hx, cy - hy, cz], [cx - hx, cy + hy, cz], [cx + hx, cy + hy, cz]])
    return v, np.array([[0, 1, 3], [0, 3, 2]])


def box(x0, x1, y0, y1, z0, z1) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box (all six faces)."""
    v = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], float)
    # vertex index = 4*ix + 2*iy + iz
    f = [
        [0, 4, 6], [0, 6, 2],  # z0 (front)
        [1, 3, 7], [1, 7, 5],  # z1
        [0, 1, 5], [0, 5, 4],  # y0
        [2, 6, 7], [2, 7, 3],  # y1
        [0, 2, 3], [0, 3, 1],  # x0
        [4, 5, 7], [4, 7, 6],  # x1
    ]
    return v, np.array(f)


def tube(p0, p1, radius: float, sides: int = 8, segments: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """An open prism (cylinder approximation) from p0 to p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    a = axis / np.linalg.norm(axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    ang = np.linspace(0, 2 * np.pi, sides + 1)  # closed ring: last = first
    ring = radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    t = np.linspace(0, 1, segments + 1)
    v = (p0 + t[:, None, None] * axis + ring[None]).reshape(-1, 3)
    return v, grid_faces(segments + 1, sides + 1)


@dataclass
class LeafShape:
    """Parameters of one leaf blade: an elliptical outline on a bent, cupped surface."""

    base: np.ndarray  # attachment point of the blade, world cm
    axis: np.ndarray  # unit vector base -> tip (before bending)
    side: np.ndarray  # unit vector across the blade
    normal: np.ndarray  # unit blade normal (points upwards-ish)
    length: float  # straight length base -> tip before bending, cm
    aspect: float  # width / length
    droop: float  # tip displacement along -normal, as a fraction of length
    cup: float  # edge displacement along +normal, as a fraction of width
    nu: int = 9
    nv: int = 5
    extra: dict = field(default_factory=dict)


def leaf_frame(phi: float, elev: float, roll: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(axis, side, normal) of a blade pointing at azimuth ``phi``, elevation ``elev``, rolled by ``roll`` (rad).

    The normal points up (-Y) so that LeafShape.droop bends the tip down.
    """
    axis = np.array([np.cos(elev) * np.cos(phi), -np.sin(elev), np.cos(elev) * np.sin(phi)])
    side0 = np.cross(axis, [0.0, -1.0, 0.0])
    side0 /= np.linalg.norm(side0)
    side = np.cos(roll) * side0 + np.sin(roll) * np.cross(axis, side0)
    normal = np.cross(axis, side)
    if normal[1] > 0:
        normal, side = -normal, -side
    return axis, side, normal


def _leaf_grid(shape: LeafShape):
    """(u, along, across) on the nu x nv vertex grid; the outline is the ellipse w(u) = W/2 * sqrt(1 - (2u - 1)^2)."""
    u = np.linspace(0.0, 1.0, shape.nu)
    v = np.linspace(-1.0, 1.0, shape.nv)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    half_w = 0.5 * shape.aspect * np.sqrt(np.clip(1.0 - (2.0 * uu - 1.0) ** 2, 0.0, None))
    return uu, uu * shape.length, vv * half_w * shape.length


def leaf_uv(shape: LeafShape) -> np.ndarray:
    """(nu * nv, 2) surface coordinates of the leaf_mesh vertices, cm: along the midrib, across it."""
    _, along, across = _leaf_grid(shape)
    return np.stack([along.ravel(), across.ravel()], 1)


def leaf_mesh(shape: LeafShape) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated leaf surface (outline and coordinates: :func:`_leaf_grid`)."""
    uu, along, across = _leaf_grid(shape)
    # droop bends the midrib down towards the tip; cup lifts the edges (cup * half max width at the rim)
    lift = -shape.droop * shape.length * uu**2 + shape.cup * across**2 / (0.5 * shape.aspect * shape.length)
    pts = (
        shape.base
        + along[..., None] * shape.axis
        + across[..., None] * shape.side
        + lift[..., None] * shape.normal
    )
    return pts.reshape(-1, 3), grid_faces(shape.nu, shape.nv)


def ellipsoid(centre, radii, nu: int = 10, nv: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """A closed ellipsoid (UV sphere; the pole rows collapse to points, their slivers are dropped by soup)."""
    lon = np.linspace(0.0, 2 * np.pi, nu + 1)
    lat = np.linspace(-np.pi / 2, np.pi / 2, nv)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    unit = np.stack([np.cos(la) * np.cos(lo), np.sin(la), np.cos(la) * np.sin(lo)], -1)
    return (np.asarray(centre, float) + unit * np.asarray(radii, float)).reshape(-1, 3), grid_faces(nv, nu + 1)


def fan(centre, normal, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A flat star/disc around ``centre`` in the plane of ``normal``; ``radii`` per spoke (a flower)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    ang = np.linspace(0, 2 * np.pi, len(radii), endpoint=False)
    rim = np.asarray(centre, float) + radii[:, None] * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    v = np.vstack([np.asarray(centre, float)[None], rim])
    k = np.arange(1, len(radii) + 1)
    return v, np.stack([np.zeros_like(k), k, np.roll(k, -1)], 1)


def midrib_length(vertices: np.ndarray, nu: int, nv: int) -> float:
    """Arc length of the leaf's centre line (the v = 0 column), cm."""
    mid = vertices.reshape(nu, nv, 3)[:, nv // 2]
    return float(np.linalg.norm(np.diff(mid, axis=0), axis=1).sum())


@dataclass
class Soup:
    """All triangles of a scene as flat arrays (index T = 'no triangle' = background)."""

    tris: np.ndarray  # (T, 3, 3) float64
    normal: np.ndarray  # (T, 3) unit normals
    kind: np.ndarray  # (T + 1,) uint8, last = BACKGROUND
    object_id: np.ndarray  # (T + 1,) int32
    albedo: np.ndarray  # (T + 1, 3) float32
    ir_albedo: np.ndarray  # (T + 1,) float32
    textured: np.ndarray  # (T + 1,) bool
    tex_offset: np.ndarray  # (T + 1, 2) int32, per-object shift into the texture tile
    shading_normal: np.ndarray  # (T + 1, 3) float32, last = the background's (0, 0, -1)

    @cached_property
    def columns(self) -> dict[str, np.ndarray]:
        """Per-triangle attributes as contiguous 1-D arrays (``np.take`` on these is the fast gather)."""
        c = {f"n{i}": np.ascontiguousarray(self.shading_normal[:, i]) for i in range(3)}
        c.update({f"a{i}": np.ascontiguousarray(self.albedo[:, i]) for i in range(3)})
        c["tex_x"] = np.ascontiguousarray(self.tex_offset[:, 0])
        c["tex_y"] = np.ascontiguousarray(self.tex_offset[:, 1])
        return c


def soup(meshes: list[Mesh], background_albedo, background_ir: float, tex_offsets) -> Soup:
    tris, kinds, ids, alb, ir, tex, off = [], [], [], [], [], [], []
    for m, o in zip(meshes, tex_offsets):
        t = m.triangles()[m.kept()]
        n = len(t)
        tris.append(t)
        kinds.append(np.full(n, int(m.kind), np.uint8))
        ids.append(np.full(n, m.object_id, np.int32))
        alb.append(np.tile(np.asarray(m.albedo, np.float32), (n, 1)))
        ir.append(np.full(n, m.ir_albedo, np.float32))
        tex.append(np.full(n, m.textured, bool))
        off.append(np.tile(np.asarray(o, np.int32), (n, 1)))
    tris.append(np.zeros((0, 3, 3)))
    allt = np.concatenate(tris)
    nrm = np.cross(allt[:, 1] - allt[:, 0], allt[:, 2] - allt[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return Soup(
        tris=allt,
        normal=nrm,
        kind=np.concatenate(kinds + [np.array([Kind.BACKGROUND], np.uint8)]),
        object_id=np.concatenate(ids + [np.array([0], np.int32)]),
        albedo=np.concatenate(alb + [np.asarray([background_albedo], np.float32)]),
        ir_albedo=np.concatenate(ir + [np.array([background_ir], np.float32)]),
        textured=np.concatenate(tex + [np.array([False])]),  # the far background is plain
        tex_offset=np.concatenate(off + [np.zeros((1, 2), np.int32)]),
        shading_normal=np.concatenate([nrm, [[0.0, 0.0, -1.0]]]).astype(np.float32),
    )
