"""Per-leaf 3-D surface area from a depth map (seed 000 section 6).

Mesh: one vertex at every pixel *corner* of the leaf, at the world point (eqs. 1-2
inverted, camera-local) of that corner with Z the mean of the leaf's (smoothed) depths
of the up-to-4 pixels sharing the corner; each leaf pixel is a quad of two triangles.
On a flat leaf facing the camera this gives exactly pixel count x pixel footprint;
on a tilted or curved leaf the triangles stretch with the depth slope.

Smoothing: a linear local regression (LOESS-like, as the paper) of Z over the leaf's own
pixels with Gaussian weights of fixed width ``SMOOTH_SIGMA`` px, instead of the paper's
span beta chosen by its histogram stopping rule (eq. 20). It removes the 'rice terrace'
steps and pixel noise of the stereo depth, which would otherwise inflate the area, and
keeps the slope of tilted leaves.
"""

from __future__ import annotations

import cv2
import numpy as np

from calibration.models import ColourModel

from processing.depth.occlusion import nearest_fill
from processing.measure.quadric import fit_quadric, ransac_plane
from processing.params import Params

# Defaults live in processing.params. SMOOTH_SIGMA: bench/process.py tried 2-12 px, 8 gives the
# smallest bias and median error; OUTLIER_CM: a depth this far from its 5x5 median is left out
# of the fit (stereo mismatches).
SMOOTH_SIGMA = Params().smooth_sigma
OUTLIER_CM = Params().outlier_cm
SPAN_MIN = Params().loess_span_min


def smooth_depth(z: np.ndarray, mask: np.ndarray, sigma: float = SMOOTH_SIGMA,
                 fit: np.ndarray | None = None) -> np.ndarray:
    """Local *linear* regression of Z over ``mask`` (Gaussian weights, sigma px); NaN outside.

    Each pixel gets the value at itself of the plane ``Z = a + b dx + c dy`` fitted by
    weighted least squares to the leaf's pixels around it, so slopes survive (a plain
    Gaussian would flatten a tilted leaf near its outline) while steps and noise go.
    """
    # Evaluated at every mask pixel, fitted to those with a depth: pixels the left-right check
    # left without one (occlusion borders) take their own leaf's plane, not the foreground's.
    inside = mask
    known = mask & np.isfinite(z)
    m = (known if fit is None else known & fit).astype(np.float64)
    if sigma <= 0:
        return np.where(m > 0, z, np.nan).astype(np.float32)
    h, w = m.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    xx -= w / 2.0
    yy -= h / 2.0
    zz = np.where(m > 0, np.nan_to_num(z), 0.0).astype(np.float64)
    k = int(2 * round(3 * sigma) + 1)

    def g(a):
        return cv2.GaussianBlur(a, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)

    S = g(m)
    Sx, Sy = g(m * xx), g(m * yy)
    Sxx, Sxy, Syy = g(m * xx * xx), g(m * xx * yy), g(m * yy * yy)
    Sz, Sxz, Syz = g(zz), g(zz * xx), g(zz * yy)
    A = np.stack([np.stack([S, Sx, Sy], -1), np.stack([Sx, Sxx, Sxy], -1),
                  np.stack([Sy, Sxy, Syy], -1)], -2)
    B = np.stack([Sz, Sxz, Syz], -1)
    out = np.full((h, w), np.nan)
    Ai, Bi = A[inside], B[inside]
    det = np.linalg.det(Ai)
    good = np.abs(det) > 1e-9 * np.maximum(np.abs(Ai[:, 0, 0]) ** 3, 1e-30)
    coef = np.zeros((Ai.shape[0], 3))
    coef[good] = np.linalg.solve(Ai[good], Bi[good][..., None])[..., 0]
    vals = coef[:, 0] + coef[:, 1] * xx[inside] + coef[:, 2] * yy[inside]
    # Too few neighbours for a plane (thin slivers): fall back to the weighted mean.
    mean = Sz[inside] / np.maximum(S[inside], 1e-12)
    vals[~good] = mean[~good]
    # Pixels without a depth of their own: the local weighted mean, never an extrapolated plane.
    hole = ~known[inside]
    vals[hole] = mean[hole]
    # No fit pixel within reach at all: keep the pixel's own depth.
    lonely = S[inside] < 1e-6
    vals[lonely] = np.asarray(z, np.float64)[inside][lonely]  # NaN for a hole with nothing near
    out[inside] = vals
    return out.astype(np.float32)


def _tri_area(a, b, c):
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)


def leaf_area_cm2(z: np.ndarray, mask: np.ndarray, cm: ColourModel, *, smooth: bool = True,
                  sigma: float = SMOOTH_SIGMA, outlier_cm: float = OUTLIER_CM, surface: str = "local-linear",
                  b: float = 0.2, t_h: float = 0.1, span_min: float = SPAN_MIN) -> float:
    """Surface area (cm²) of the leaf ``mask`` given per-pixel depth ``z`` (cm)."""
    return leaf_surface(z, mask, cm, surface=surface if smooth else "raw", sigma=sigma, outlier_cm=outlier_cm,
                        b=b, t_h=t_h, span_min=span_min)["area_cm2"]


def leaf_surface(z: np.ndarray, mask: np.ndarray, cm: ColourModel, *, surface: str = "loess",
                 sigma: float = SMOOTH_SIGMA, outlier_cm: float = OUTLIER_CM, b: float = 0.2, t_h: float = 0.1,
                 span_min: float = SPAN_MIN, with_raw: bool = False, robust: bool = True,
                 robust_cm: float = 4.0, surface_tol_cm: float = 0.0, noise_cm: float = 0.0,
                 origin: tuple[int, int] = (0, 0), with_surface: bool = False) -> dict:
    """``{"area_cm2", "span", "area_raw_cm2" (with_raw)}`` of the leaf ``mask``.

    ``origin``: the image pixel (x, y) of ``z[0, 0]`` when z and mask are a window of the image.

    surface: ``loess`` (eq. 20 span rule, :mod:`processing.measure.loess`), ``local-linear``
    (Gaussian-weighted local planes of fixed width sigma, the first version), ``raw`` (no
    smoothing: the 'rice terrace' mesh)."""
    with np.errstate(invalid="ignore"):
        mask = mask & ~(z <= 0)
    out = dict(area_cm2=0.0, span=float("nan"))
    if with_raw:
        out["area_raw_cm2"] = 0.0
    if not (mask & np.isfinite(z)).any():
        return out
    ys, xs = np.nonzero(mask)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    pad = int(3 * sigma) + 2
    y0, x0 = max(y0 - pad, 0), max(x0 - pad, 0)
    y1, x1 = min(y1 + pad, z.shape[0]), min(x1 + pad, z.shape[1])
    m = mask[y0:y1, x0:x1]
    zs = z[y0:y1, x0:x1]
    # The leaf's depths, each pixel without one (and outside the leaf) at the nearest leaf depth.
    filled = nearest_fill(np.where(m, zs, np.nan))
    wy0, wx0 = y0, x0  # the crop's place in z (the surface goes back there)
    x0, y0 = x0 + origin[0], y0 + origin[1]
    if with_raw or surface == "raw":
        # Raw: the depths as they are (terraces, noise); pixels without one take the nearest
        # leaf depth, as the smoothed surface does, so raw and smoothed differ by smoothing only.
        raw = mesh_area(np.where(m, filled, np.nan), m, cm, x0, y0)
        out["area_raw_cm2"] = raw
        if surface == "raw":
            out["area_cm2"] = raw
            return out
    # Stereo mismatches are spikes: fit only to depths near their 5x5 median.
    # (Outside the leaf and in its holes the nearest leaf depth: a 0 there pulled the median of
    # the outline's pixels to 0 and dropped them, most of a thin or edge-on leaf.)
    med = cv2.medianBlur(filled, 5)
    with np.errstate(invalid="ignore"):
        fit = np.abs(zs - med) <= outlier_cm
    known = m & np.isfinite(zs)
    if robust and np.count_nonzero(known & fit) >= 30:
        # Patches matched to the wrong surface are far from the leaf's robust quadric: left out.
        qy, qx = np.nonzero(known & fit)
        zq = zs[qy, qx]
        if surface_tol_cm > 0:
            # Seeded on the plane most depths agree on (the median depth may be off the leaf
            # when stereo matched much of it to the background), tolerance the stereo's own.
            start = ransac_plane(qx, qy, zq, surface_tol_cm)
            _, inl = fit_quadric(qx, qy, zq, floor_cm=surface_tol_cm, start=start)
        else:
            _, inl = fit_quadric(qx, qy, zq, floor_cm=robust_cm)
        out["inlier_share"] = float(inl.sum() / max(np.count_nonzero(m), 1))
        fit = fit.copy()
        fit[qy[~inl], qx[~inl]] = False
    zc = None
    if surface == "loess" and np.count_nonzero(m & np.isfinite(zs) & fit) >= 30:
        from processing.measure.loess import loess_eq20

        use = m & np.isfinite(zs) & fit
        fy, fx = np.nonzero(use)
        my, mx = np.nonzero(m)
        try:
            # The surface at every leaf pixel: those left out of the fit (no depth, spikes,
            # patches on the wrong surface) lie on it too instead of a flat nearest-value patch.
            vals, span = loess_eq20(fx, fy, zs[use], b=b, t_h=t_h, span_min=span_min,
                                    at=(mx.astype(float), my.astype(float)), noise_cm=noise_cm)
        except ValueError:  # dloess refuses degenerate point sets (a sliver, one row): local planes
            vals = None
        if vals is not None:
            # dloess's k-d tree interpolation can fly off (±1e5 cm) in a gap of the fitted points
            # inside their box: a value beyond the fitted depths' range (+ surface_tol_cm) is not
            # the leaf's and takes the nearest good value instead.
            zf = zs[use]
            margin = max(surface_tol_cm, 1.0)
            vals = np.where((vals >= zf.min() - margin) & (vals <= zf.max() + margin), vals, np.nan)
            zc = np.full(m.shape, np.nan, np.float32)
            zc[my, mx] = vals
            # Outside the fitted points' box (dloess does not extrapolate): the nearest value.
            zc = np.where(m, nearest_fill(zc), np.nan).astype(np.float32)
            out["span"] = float(span)
    if zc is None:
        zc = smooth_depth(zs, m, sigma, fit=fit)
    out["area_cm2"] = mesh_area(zc, m, cm, x0, y0)
    if with_surface:  # the fitted depth at every leaf pixel, in z's frame (NaN elsewhere)
        full = np.full(z.shape, np.nan, np.float32)
        full[wy0:wy0 + m.shape[0], wx0:wx0 + m.shape[1]] = np.where(m, zc, np.nan)
        out["surface"] = full
    return out


def _slopes(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dZ/dx, dZ/dy per pixel: central differences inside the leaf, one-sided at its outline
    (NaN = not leaf), 0 for a pixel with no leaf neighbour along that axis."""
    zp = np.pad(z, 1, constant_values=np.nan)
    out = []
    for fwd, bwd in ((zp[1:-1, 2:] - z, z - zp[1:-1, :-2]), (zp[2:, 1:-1] - z, z - zp[:-2, 1:-1])):
        f_ok, b_ok = np.isfinite(fwd), np.isfinite(bwd)
        g = np.where(f_ok & b_ok, 0.5 * (fwd + bwd), np.where(f_ok, fwd, np.where(b_ok, bwd, 0.0)))
        out.append(g)
    return out[0], out[1]


def mesh_area(zc: np.ndarray, m: np.ndarray, cm: ColourModel, x0: int, y0: int) -> float:
    """Two triangles per leaf pixel between its four corners. Inside the leaf a corner's depth is
    the mean of the four pixels' depths; on the outline (fewer leaf pixels) it is the mean of those
    pixels' tangent planes (depth and slopes) at the corner, the leaf's own slope carried out. (Plain means of the depths flatten the outline's ring of pixels on a
    slanted leaf: -2 to -5 % with exact depth in the simulator; this mesh is within 0.3 %.)"""
    m = m & np.isfinite(zc)
    if not m.any():
        return 0.0
    ys, xs = np.nonzero(m)  # the leaf's own box (the caller's window is padded for smoothing)
    ty0, tx0 = ys.min(), xs.min()
    m, zc = m[ty0:ys.max() + 1, tx0:xs.max() + 1], zc[ty0:ys.max() + 1, tx0:xs.max() + 1]
    x0, y0 = x0 + tx0, y0 + ty0
    z = np.where(m, zc, np.nan).astype(np.float64)
    gx, gy = _slopes(z)
    h, w = m.shape
    s = np.zeros((h + 1, w + 1))
    st = np.zeros((h + 1, w + 1))
    n = np.zeros((h + 1, w + 1))
    mf = m.astype(np.float64)
    z0 = np.where(m, z, 0.0)
    # Pixel (i, j) touches corners (i + di, j + dj), di, dj in {0, 1}, at offsets -0.5 / +0.5.
    for di in (0, 1):
        for dj in (0, 1):
            s[di:di + h, dj:dj + w] += z0
            st[di:di + h, dj:dj + w] += np.where(m, z0 + (dj - 0.5) * gx + (di - 0.5) * gy, 0.0)
            n[di:di + h, dj:dj + w] += mf
    with np.errstate(invalid="ignore", divide="ignore"):
        # Inside (4 leaf pixels): the mean depth; on the outline: the mean tangent-plane value.
        Zc = np.where(n == 4, s, st) / n  # (h+1, w+1); NaN at corners of no leaf pixel (unused)
    # Corner image coordinates: pixel centres are integers, so corners sit at -0.5 offsets.
    cx = np.arange(w + 1, dtype=np.float64)[None, :] + (x0 - 0.5)
    cy = np.arange(h + 1, dtype=np.float64)[:, None] + (y0 - 0.5)
    X, Y = cm.backproject(cx, cy, Zc)
    Zc = np.where(np.isfinite(Zc), Zc, 0.0)
    X, Y = np.where(np.isfinite(X), X, 0.0), np.where(np.isfinite(Y), Y, 0.0)
    # Quad a b / c d (a top-left) of every pixel: triangles a-b-d and a-d-c, by components.
    ab = [P[:-1, 1:] - P[:-1, :-1] for P in (X, Y, Zc)]
    ad = [P[1:, 1:] - P[:-1, :-1] for P in (X, Y, Zc)]
    ac = [P[1:, :-1] - P[:-1, :-1] for P in (X, Y, Zc)]

    def half_cross(u, v):
        cx_ = u[1] * v[2] - u[2] * v[1]
        cy_ = u[2] * v[0] - u[0] * v[2]
        cz_ = u[0] * v[1] - u[1] * v[0]
        return 0.5 * np.sqrt(cx_ * cx_ + cy_ * cy_ + cz_ * cz_)

    area = half_cross(ab, ad) + half_cross(ad, ac)
    return float(area[m].sum())
