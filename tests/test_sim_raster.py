"""The rasteriser leaves no cracks between triangles and covers a shape's projected area."""

import numpy as np
import pytest

from rigd.sim.mesh import grid_faces, triangle_areas
from rigd.sim.raster import Pinhole, rasterise


def _grid(x0, x1, y0, y1, z, n, jitter=0.0, rng=None):
    u, v = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n), indexing="ij")
    pts = np.stack([u, v, np.full_like(u, z)], -1)
    if jitter:
        inner = (slice(1, -1), slice(1, -1))
        pts[inner + (slice(0, 2),)] += rng.uniform(-jitter, jitter, size=(n - 2, n - 2, 2))
    verts = pts.reshape(-1, 3)
    tris = verts[grid_faces(n, n)]
    nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return tris, nrm


@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_tessellated_square_has_no_cracks(jitter):
    # f / Z = 10 px/cm: the grid's vertices land on exact pixel centres when jitter = 0,
    # the worst case for shared-edge rounding
    cam = Pinhole(f=100.0, cx=0.0, cy=0.0, width=120, height=100, centre=(0.0, 0.0, 0.0))
    rng = np.random.default_rng(3)
    tris, nrm = _grid(1.0, 11.0, 1.0, 9.0, 10.0, 11, jitter, rng)
    r = rasterise(tris, nrm, cam, background_z=1000.0)
    inside = r.tri >= 0
    # exactly the pixel centres in [10, 110) x [10, 90) (half-open edges)
    assert inside[10:90, 10:110].all()
    assert inside.sum() == 80 * 100
    assert np.allclose(1.0 / r.inv_z[inside], 10.0)
    assert inside.sum() == pytest.approx(float(triangle_areas(tris).sum()) * (cam.f / 10.0) ** 2)


def test_perspective_depth_on_a_tilted_plane_is_exact():
    cam = Pinhole(f=500.0, cx=99.5, cy=79.5, width=200, height=160, centre=(0.0, 0.0, 0.0))
    # plane Z = 80 + 0.5 X
    tris = np.array([[[-20, -15, 70], [20, -15, 90], [20, 15, 90]], [[-20, -15, 70], [20, 15, 90], [-20, 15, 70]]], float)
    nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    r = rasterise(tris, nrm, cam, background_z=1000.0)
    ys, xs = np.nonzero(r.tri >= 0)
    Z = 1.0 / r.inv_z[ys, xs]
    X = (xs - cam.cx) * Z / cam.f
    assert np.allclose(Z, 80.0 + 0.5 * X, rtol=1e-5)


def test_no_crack_on_a_diagonal_through_sample_centres():
    """Regression: a quad's diagonal ran exactly through supersampled ToF sample centres and, computed
    from opposite ends by the two triangles, rounded so that neither claimed them."""
    from rigd.sim.mesh import quad

    v, f = quad((-20.0, -110.0, 60.0), 30.0, 30.0)  # the near leaf of the ToF mixed-pixel test
    tris = v[f]
    nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    k = 3
    cam = Pinhole(f=88.0 * k, cx=31.5 * k + 1, cy=23.5 * k + 1, width=64 * k, height=48 * k,
                  centre=(2.0, -113.0, 0.0))
    r = rasterise(tris, nrm, cam, background_z=1000.0)
    x, y = cam.project(v)
    xi0, xi1 = int(np.ceil(x.min())) + 1, min(int(np.ceil(x.max())) - 2, cam.width - 1)
    yi0, yi1 = max(int(np.ceil(y.min())) + 1, 0), min(int(np.ceil(y.max())) - 2, cam.height - 1)
    assert (r.tri[yi0 : yi1 + 1, max(xi0, 0) : xi1 + 1] >= 0).all()
