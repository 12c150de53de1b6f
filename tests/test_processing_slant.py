"""A tilted, dark, textured plane (an analytic scene: the disparity is known everywhere) must
keep its slope through the default matcher: the paper's smoothness weights against the data
costs of a dark image once flattened tilted leaves (areas ~30 % low)."""

import numpy as np
import pytest
from scipy import ndimage

from processing.stereo import match_detail

H, W = 160, 320
D0, DX, DY = 14.0, 0.06, 0.035  # disparity of the plane: D0 + DX x + DY y (left image px)


def _texture(rng, shape, sigma):
    t = ndimage.gaussian_filter(rng.normal(size=shape), sigma)
    return t / t.std()


@pytest.fixture(scope="module")
def plane():
    """Left/right uint8 views of a plane whose colour is a smooth texture fixed on its surface,
    as dark as the flash-lit plants (mean grey ~20 in green, ~5 elsewhere), with sensor noise."""
    rng = np.random.default_rng(7)
    pad = 80
    tex = _texture(rng, (H, W + 2 * pad), 2.0)
    base = np.array([8.0, 20.0, 5.0])
    contrast = np.array([1.5, 3.0, 1.0])  # weak texture: grey-level differences of ~1 per px

    def render(xs_surface):
        # colour at surface coordinate u (left-image column), by cubic interpolation per row
        rows = np.broadcast_to(np.arange(H)[:, None], xs_surface.shape).astype(float)
        v = ndimage.map_coordinates(tex, [rows, xs_surface + pad], order=3, mode="nearest")
        img = base + contrast * v[..., None] + rng.normal(0, 0.5, (H, W, 3))
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    left = render(xx)
    # right pixel xr shows the surface point x with x - d(x, y) = xr  ->  x = (xr + D0 + DY y) / (1 - DX)
    right = render((xx + D0 + DY * yy) / (1 - DX))
    truth = (D0 + DX * xx + DY * yy).astype(np.float32)
    return left, right, truth


def _fit(d, mask):
    yy, xx = np.nonzero(mask)
    A = np.c_[xx, yy, np.ones_like(xx)].astype(float)
    return np.linalg.lstsq(A, d[mask].astype(float), rcond=None)[0]


@pytest.mark.parametrize("tof", [True, False], ids=["tof-range", "full-range"])
def test_tilted_dark_plane_keeps_its_slope(plane, tof):
    left, right, truth = plane
    if tof:  # a ToF-like range: the truth +-3 px, as eqs. 13-15 give around a measured depth
        d_min, d_max, params = truth - 3, truth + 3, None
    else:
        d_min = d_max = None
        params = dict(d_full_min=0, d_full_max=48)
    r = match_detail(left, right, d_min, d_max, params=params)
    inner = np.zeros((H, W), bool)
    inner[10:-10, 50:-10] = True  # away from the no-partner strip and the image border
    ok = inner & np.isfinite(r.disparity)
    assert ok.sum() > 0.8 * inner.sum()
    gx, gy, _ = _fit(r.disparity, ok)
    # Flattening shows as a slope well under the truth (before the fix: 0.57 of it in y, median
    # error 0.5 px, 20 % bad > 1); the staircase of integer labels with its sub-pixel
    # refinement must give the plane back within 15 %.
    assert abs(gx / DX - 1) < 0.15, (gx, DX)
    assert abs(gy / DY - 1) < 0.15, (gy, DY)
    err = np.abs(r.disparity[ok] - truth[ok])
    assert np.median(err) < 0.35, np.median(err)
    assert np.mean(err > 1) < 0.05, np.mean(err > 1)
