"""Vectorised numpy z-buffer rasteriser for pinhole cameras looking along +Z.

Conventions (as ``calibration.models``): pixel centres at integer
coordinates; a camera at centre C maps a world point P (cm) to
``x = (X - Cx) f / Z + cx``, ``y = (Y - Cy) f / Z + cy`` (Z measured from the
camera plane Z = Cz = 0). A pixel belongs to a triangle when its centre lies
inside it, with half-open edges (top-left style) so two triangles sharing an
edge never both claim a pixel and a shape's pixel count equals its projected
area on average.

How it works: each triangle is cut into pixel rows, each row into a span
[ceil(x_left), ceil(x_right) - 1]; every span pixel gets the exact
perspective-correct inverse depth 1/Z, which is affine in (x, y) for a planar
triangle; ``np.maximum.at`` keeps the nearest per pixel, and the triangle
whose 1/Z won is recorded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pinhole:
    f: float  # px
    cx: float  # principal point, px
    cy: float
    width: int
    height: int
    centre: tuple[float, float, float]  # world cm

    def project(self, P):
        P = np.asarray(P, float)
        Z = P[..., 2] - self.centre[2]
        return (P[..., 0] - self.centre[0]) * self.f / Z + self.cx, (P[..., 1] - self.centre[1]) * self.f / Z + self.cy

    def rays(self):
        """(x, y) pixel grids and the per-pixel ray (dx, dy) with P - C = Z * (dx, dy, 1)."""
        x = np.arange(self.width, dtype=np.float32)
        y = np.arange(self.height, dtype=np.float32)
        return (x - self.cx) / self.f, (y - self.cy) / self.f


@dataclass
class Raster:
    tri: np.ndarray  # (H, W) int32 index into the soup, -1 = background
    inv_z: np.ndarray  # (H, W) float32, 1/Z (1/cm)


def _min3(a: np.ndarray) -> np.ndarray:
    # elementwise over the 3 columns: much faster than a.min(1) on (N, 3)
    return np.minimum(np.minimum(a[:, 0], a[:, 1]), a[:, 2])


def _max3(a: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])


def rasterise(tris: np.ndarray, normals: np.ndarray, cam: Pinhole, background_z: float, near: float = 1.0) -> Raster:
    H, W = cam.height, cam.width
    C = np.asarray(cam.centre, float)
    x, y = cam.project(tris)  # (T, 3) each
    Z = tris[..., 2] - C[2]
    ymin = np.ceil(_min3(y))
    ymax = np.ceil(_max3(y)) - 1
    ok = (_min3(Z) > near) & (_max3(x) >= 0) & (_min3(x) <= W) & (ymax >= 0) & (ymin <= H - 1)
    ids = np.nonzero(ok)[0]
    # plane n.(P - C) = k  ->  1/Z = a x + b y + c
    k = np.einsum("ij,ij->i", normals[ids], tris[ids, 0] - C)
    keep = np.abs(k) > 1e-9
    ids, k = ids[keep], k[keep]
    wbuf = np.full(H * W, 1.0 / background_z, np.float32)
    tbuf = np.full(H * W, -1, np.int32)
    if len(ids) == 0:
        return Raster(tbuf.reshape(H, W), wbuf.reshape(H, W))
    x, y, n, kk = x[ids], y[ids], normals[ids], k
    a = n[:, 0] / (cam.f * kk)
    b = n[:, 1] / (cam.f * kk)
    c = (n[:, 2] - n[:, 0] * cam.cx / cam.f - n[:, 1] * cam.cy / cam.f) / kk
    y0 = np.clip(ymin[ids], 0, H - 1).astype(np.int64)
    y1 = np.clip(ymax[ids], -1, H - 1).astype(np.int64)
    nrows = np.maximum(y1 - y0 + 1, 0)
    # rows: one entry per (triangle, pixel row)
    rt = np.repeat(np.arange(len(ids)), nrows)
    start = np.cumsum(nrows) - nrows
    ry = (y0[rt] + np.arange(len(rt)) - start[rt]).astype(float)
    xs, ys = x[rt], y[rt]  # (R, 3)
    xa, ya = xs, ys
    xb, yb = np.roll(xs, -1, 1), np.roll(ys, -1, 1)
    # orient every edge bottom-up so the two triangles sharing it compute bit-identical crossings
    # (otherwise rounding can leave a pixel on the shared edge to neither of them: a crack)
    flip = yb < ya
    xa, xb = np.where(flip, xb, xa), np.where(flip, xa, xb)
    ya, yb = np.where(flip, yb, ya), np.where(flip, ya, yb)
    yy = ry[:, None]
    dy = yb - ya
    crosses = (ya <= yy) & (yy <= yb) & (dy != 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = xa + (yy - ya) * (xb - xa) / dy
    xl = _min3(np.where(crosses, xi, np.inf))
    xr = _max3(np.where(crosses, xi, -np.inf))
    sx0 = np.clip(np.ceil(xl), 0, W).astype(np.int64)
    sx1 = np.clip(np.ceil(xr) - 1, -1, W - 1).astype(np.int64)
    slen = np.maximum(sx1 - sx0 + 1, 0)
    # pixels: one entry per covered pixel
    total = int(slen.sum())
    if total == 0:
        return Raster(tbuf.reshape(H, W), wbuf.reshape(H, W))
    pstart = np.cumsum(slen) - slen
    off = np.arange(total) - np.repeat(pstart, slen)
    ryi = ry.astype(np.int64)
    idx = np.repeat(ryi * W + sx0, slen) + off
    t_r = rt  # triangle (within ids) of each row
    w0 = (a[t_r] * sx0 + b[t_r] * ry + c[t_r]).astype(np.float32)
    w = np.repeat(w0, slen) + np.repeat(a[t_r].astype(np.float32), slen) * off.astype(np.float32)
    np.maximum.at(wbuf, idx, w)
    win = w >= wbuf[idx]
    tbuf[idx[win]] = ids[np.repeat(t_r, slen)[win]]
    return Raster(tbuf.reshape(H, W), wbuf.reshape(H, W))
