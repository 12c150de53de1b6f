"""A leaf's tilt from the ToF where stereo flattens it (issue 11, the area after detection).

Stereo depth comes out flatter than the leaf: on the simulator's truth masks its plane has
0.80-0.92 of the true slope (census + SGM favour constant disparity), so a tilted leaf's surface,
and its area, come out small. The ToF frame of the same trigger measures depth directly. Each
valid ToF pixel is one sample: its centre carried into the colour image at its own depth (eqs. 7-8
backwards, 1-2 forwards, as the ToF range of section 4.2). A leaf's samples are those whose centre
lies at least half a ToF pixel's footprint inside its mask (the pixel then sees only the leaf: no
mixed or flying value from its edge) and within ``tof_gate_cm`` of the leaf's median ToF - surface
offset (the ToF, beside the colour camera, sees past a leaf's edge onto what lies behind it).

The correction is the plane through ``ToF - surface`` at those samples, added to the surface:
tilt from the ToF, relief and level from stereo, compared at the same points (a curved leaf's
plane depends on where it is sampled); shrunk towards none by its own uncertainty against how far
the stereo's slope may be off (``stereo_slope_err``, ``stereo_slope_floor``). It is used only when the ToF agrees with the stereo over
the image: the robust spread of ``ToF - surface`` over every leaf's samples is at most
``tof_agree_cm``. A second ToF on the same modulation channel adds a smooth wave of several cm
across the frame (simulated greenhouse rigs 1 and 3: spread 2.5-6 cm, against 0.2-1.9 cm
elsewhere); its slope over a leaf is 5-10x the stereo's error, and one leaf's samples cannot tell
it from a tilt.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.models import ColourModel, ToFModel, tof_to_colour
from processing.depth.tof_range import valid_readings

MIN_SAMPLES = 8  # a plane from fewer samples follows the ToF noise (0.2-0.3 cm per sample)


@dataclass
class ToFSamples:
    """The valid ToF pixels of one frame as colour-image points: (u, v) px and Z cm."""

    u: np.ndarray
    v: np.ndarray
    z: np.ndarray
    edge_px: int  # half a ToF pixel's footprint in colour px: a centre this far inside a mask sees only it
    f: float  # the colour camera's focal length, px (slopes per px <-> dZ/dX)


def tof_samples(dist_m: np.ndarray, cm: ColourModel, tm: ToFModel, z_near_cm: float | None = None) -> ToFSamples:
    """Every valid ToF pixel's centre in the colour image at its measured depth (readings nearer
    than ``z_near_cm`` are artefacts: :func:`processing.depth.tof_range.valid_readings`, as for the ToF range)."""
    d, yy, xx, _ = valid_readings(dist_m, tm, z_near_cm)
    u, v, z = tof_to_colour(cm, tm, xx, yy, d[yy, xx])
    keep = (u > -0.5) & (u < cm.width - 0.5) & (v > -0.5) & (v < cm.height - 0.5) & (z > 0)
    return ToFSamples(u[keep], v[keep], z[keep], int(np.ceil(0.5 * cm.f / tm.f)), cm.f)


def leaf_offsets(s: ToFSamples, surface: np.ndarray, mask: np.ndarray,
                 origin: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, ToF - surface) of the samples whose centre lies ``edge_px`` inside the leaf; ``surface``
    and ``mask`` are a window whose pixel (0, 0) is image pixel ``origin``."""
    ox, oy = origin
    h, w = mask.shape
    ui, vi = np.rint(s.u).astype(int) - ox, np.rint(s.v).astype(int) - oy
    near = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    if not near.any():
        return (np.zeros(0),) * 3
    k = 2 * s.edge_px + 1
    inner = cv2.erode(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    idx = np.nonzero(near)[0]
    idx = idx[inner[vi[idx], ui[idx]]]
    d = s.z[idx] - surface[vi[idx], ui[idx]]
    ok = np.isfinite(d)
    return s.u[idx[ok]] - ox, s.v[idx[ok]] - oy, d[ok]


def correction_plane(u: np.ndarray, v: np.ndarray, d: np.ndarray, gate_cm: float,
                     prior: float | None = None) -> np.ndarray | None:
    """(a, b, c, u0, v0): the robust plane ``a + b (u - u0) + c (v - v0)`` through the offsets within
    ``gate_cm`` of their median (3-MAD trimmed twice: a flying reading the gate let through); None
    with too few samples."""
    keep = np.abs(d - np.median(d)) <= gate_cm if d.size else np.zeros(0, bool)
    coef = None
    for _ in range(3):
        if keep.sum() < MIN_SAMPLES:
            return None
        u0, v0 = u[keep].mean(), v[keep].mean()
        A = np.stack([np.ones(d.size), u - u0, v - v0], 1)
        if np.ptp(u[keep]) < 2 or np.ptp(v[keep]) < 2:
            return None  # one row or column of samples: no tilt across it
        coef = np.linalg.lstsq(A[keep], d[keep], rcond=None)[0]
        res = d - A @ coef
        s = 1.4826 * np.median(np.abs(res[keep])) + 0.05
        keep = np.abs(res) <= 3 * s
    if prior is not None:
        # Shrunk towards no correction by its own uncertainty against the prior's (the posterior
        # mean of a Gaussian prior N(0, prior^2) on the true correction): a few noisy samples
        # cannot tilt a leaf much, and slope noise only ever adds area.
        Ak = A[keep]
        cov = np.linalg.inv(Ak.T @ Ak)[1:, 1:] * (np.sum(res[keep] ** 2) / max(int(keep.sum()) - 3, 1))
        coef = coef.copy()
        coef[1:] = prior ** 2 * np.linalg.solve(prior ** 2 * np.eye(2) + cov, coef[1:])
    return np.array([coef[0], coef[1], coef[2], u0, v0])


def image_spread(offsets: list[np.ndarray]) -> float:
    """Robust spread (1.4826 MAD, cm) of ``ToF - surface`` over every leaf's samples of one image
    (NaN without samples): how far the ToF and the stereo disagree beyond one offset."""
    d = np.concatenate(offsets) if offsets else np.zeros(0)
    if d.size < MIN_SAMPLES:
        return float("nan")
    return float(1.4826 * np.median(np.abs(d - np.median(d))))


def corrected(surface: np.ndarray, mask: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """The surface with the correction's tilt added (its level unchanged: stereo places the leaf;
    the ToF's offset there is calibration and multipath, not shape)."""
    _, b, c, u0, v0 = plane
    h, w = mask.shape
    yy, xx = np.mgrid[0:h, 0:w]
    return np.where(mask, surface + (b * (xx - u0) + c * (yy - v0)), np.nan).astype(np.float32)


def slope_prior(surface: np.ndarray, mask: np.ndarray, f: float, rel: float, floor: float) -> float:
    """How far (cm per colour px) the stereo surface's slope may be off: ``rel`` of its own slope
    plus ``floor`` (dZ/dX, converted at the leaf's depth: a leaf stereo shows flat may be tilted)."""
    yy, xx = np.nonzero(mask & np.isfinite(surface))
    if yy.size < 3:
        return floor
    z = surface[yy, xx].astype(float)
    A = np.stack([np.ones(z.size), xx - xx.mean(), yy - yy.mean()], 1)
    g = np.linalg.lstsq(A, z, rcond=None)[0][1:]
    return float(rel * np.hypot(*g) + floor * np.median(z) / f)
