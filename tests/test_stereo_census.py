"""The census data term (processing/depth/census.py): exact costs against a direct computation,
and a pair whose two views differ in brightness, where eq. 10's absolute difference fails."""

import numpy as np
import pytest

from processing.depth.census import CENSUS_RADIUS, census_volume, codes_of, half_bits
from processing.depth.energy import COST_SCALE
from processing.stereo import match_detail

D_TRUE = 7


def _reference_codes(grey: np.ndarray, r: int) -> np.ndarray:
    H, W = grey.shape
    pad = np.pad(grey, r, mode="edge")
    bits = [pad[r + dy:r + dy + H, r + dx:r + dx + W] > grey
            for dy in range(-r, r + 1) for dx in range(-r, r + 1) if (dy, dx) != (0, 0)]
    return np.stack(bits, axis=-1)  # (H, W, bits) bool


def test_census_costs_are_scaled_truncated_hamming_distances():
    rng = np.random.default_rng(5)
    a = rng.integers(0, 255, (12, 20, 3)).astype(np.uint8)
    b = np.roll(a, -2, axis=1)  # b[x - 2] = a[x]: disparity 2
    b[:, :, :] = np.clip(b.astype(int) + rng.integers(-30, 30, b.shape), 0, 255).astype(np.uint8)
    lo = np.zeros((12, 20), np.int32)
    hi = np.full((12, 20), 5, np.int32)
    t_d = 20.0
    C = census_volume(a, b, lo, hi, 0, 6, t_d)
    ca = _reference_codes(np.asarray(a, np.float32).mean(2), CENSUS_RADIUS)
    cb = _reference_codes(np.asarray(b, np.float32).mean(2), CENSUS_RADIUS)
    for y, x, d in ((3, 10, 2), (0, 5, 0), (11, 19, 5), (6, 4, 3)):
        ham = int((ca[y, x] != cb[y, x - d]).sum())
        want = min(round(ham * t_d * COST_SCALE / half_bits() + 1e-9), t_d * COST_SCALE)
        assert abs(int(C[y, x, d]) - want) <= 1, (y, x, d, ham, C[y, x, d])
    # partner outside the image (x - d < 0) costs T_d, as eq. 10
    assert int(C[0, 1, 3]) == t_d * COST_SCALE
    assert C.max() <= t_d * COST_SCALE
    # the codes do not change under a gain and offset of the image
    assert np.array_equal(codes_of(a), codes_of(np.clip(0.5 * a.astype(np.float32) + 40, 0, 255)))


@pytest.fixture(scope="module")
def lit_pair():
    """A low-contrast texture at disparity D_TRUE; the right view is darker by a gain and offset
    that vary across the image (light changing between the two exposures)."""
    rng = np.random.default_rng(11)
    H, W = 48, 120
    tex = 100 + rng.normal(0, 4, (H, W + D_TRUE, 1)).repeat(3, axis=2)
    left = tex[:, :W]
    right = tex[:, D_TRUE:]  # right[x - D_TRUE] = left[x]
    gain = np.linspace(0.75, 1.05, W)[None, :, None]
    right = right * gain - 12.0
    return (np.clip(left, 0, 255).astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8))


@pytest.mark.parametrize("method", ["sgm", "guided"])
def test_census_matches_across_a_brightness_change(lit_pair, method):
    left, right = lit_pair
    err = {}
    for dt in ("abs", "census"):
        r = match_detail(left, right, 0, 15, method, dict(data_term=dt, lr_tol=0))
        err[dt] = np.abs(r.raw[:, 20:] - D_TRUE)
    assert np.mean(err["census"] <= 1) > 0.9, np.mean(err["census"] <= 1)
    assert np.mean(err["abs"] <= 1) < 0.5, np.mean(err["abs"] <= 1)
