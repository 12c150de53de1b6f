"""ToF image -> per-colour-pixel disparity search range [d_min, d_max] (seed 000 section 4.2).

Each valid ToF pixel is a patch (its pixel square) carried to the colour image through
eqs. 7-8 backwards and eqs. 1-2 forwards at its measured depth; where several land on one
colour pixel the nearest (smallest Z) wins. The range of a colour pixel comes from the
min/max Z over the (2r+1)^2 patch around it (eq. 13), converted with eqs. 14-15 and widened
by k px. Pixels with no ToF depth in their patch get NaN (no range). The 1-2 px gaps the
rounded squares leave between each other are closed first (``_close_gaps``): they are not
missing returns.

A ToF reading nearer than the row's nearest depth (``z_near_cm``) is not a surface of the row
but an artefact — a flying pixel at a leaf/background edge scatters along its ray, down to a
few cm — and is dropped like a pixel without a return. Kept, one such reading set
``d_max = s f / Z`` to several hundred px over its patch and, through the full-range fallback,
the label set of the whole image (greenhouse preset: Z down to 7 cm, 500-800 labels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.models import ColourModel, ToFModel

from processing.params import Params

R_PATCH = Params().r  # r of eq. 13, colour px (default in processing.params)
K_PAD = Params().k  # k of eqs. 14-15, px


@dataclass
class DisparityRange:
    z_tof: np.ndarray  # (H, W) float32 cm, ToF depth splatted into the colour image, NaN = none
    d_min: np.ndarray  # (H, W) float32 px, NaN = no range
    d_max: np.ndarray
    n_dropped: int = 0  # ToF pixels dropped as nearer than z_near_cm (artefacts)

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.d_min)


def tof_to_colour_depth(dist_m: np.ndarray, cm: ColourModel, tm: ToFModel,
                        z_near_cm: float | None = None) -> np.ndarray:
    """Splat each valid ToF pixel's square into the colour image as Z (cm); min Z where they overlap.

    ``z_near_cm``: readings nearer than this are dropped first (module docstring), so they do
    not hide a valid neighbour under the nearest-wins rule."""
    return _splat(dist_m, cm, tm, z_near_cm)[0]


def valid_readings(dist_m, tm: ToFModel, z_near_cm: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(distances m, rows, columns, n_dropped) of a ToF frame's readings that are measurements: in
    the sensor's valid rows, finite and > 0 (0 / NaN: no return), and not nearer than ``z_near_cm``
    (artefacts, module docstring; ``n_dropped`` counts those)."""
    d = np.asarray(dist_m, float)[: tm.valid_rows]
    yy, xx = np.nonzero(np.isfinite(d) & (d > 0))
    dropped = 0
    if yy.size and z_near_cm is not None:
        near = tm.z_from_tof(d[yy, xx]) < z_near_cm
        dropped = int(near.sum())
        yy, xx = yy[~near], xx[~near]
    return d, yy, xx, dropped


def _splat(dist_m, cm: ColourModel, tm: ToFModel, z_near_cm: float | None) -> tuple[np.ndarray, int]:
    z = np.full((cm.height, cm.width), np.inf, np.float32)
    d, yy, xx, dropped = valid_readings(dist_m, tm, z_near_cm)
    if yy.size:
        Z = tm.z_from_tof(d[yy, xx])
        # The ToF pixel square's corners, through world coordinates, into the colour image.
        X0, Y0 = tm.backproject(xx - 0.5, yy - 0.5, Z)
        X1, Y1 = tm.backproject(xx + 0.5, yy + 0.5, Z)
        u0, v0 = cm.project(X0, Y0, Z)
        u1, v1 = cm.project(X1, Y1, Z)
        c0 = np.clip(np.ceil(np.minimum(u0, u1) - 0.5), 0, cm.width).astype(int)
        c1 = np.clip(np.ceil(np.maximum(u0, u1) - 0.5), 0, cm.width).astype(int)
        r0 = np.clip(np.ceil(np.minimum(v0, v1) - 0.5), 0, cm.height).astype(int)
        r1 = np.clip(np.ceil(np.maximum(v0, v1) - 0.5), 0, cm.height).astype(int)
        # Far first, so nearer patches overwrite: the nearest measurement wins (section 4.2).
        for i in np.argsort(-Z):
            if c1[i] > c0[i] and r1[i] > r0[i]:
                z[r0[i]:r1[i], c0[i]:c1[i]] = Z[i]
        z = _close_gaps(z)
    z[~np.isfinite(z)] = np.nan
    return z, dropped


SPLAT_GAP_PX = 1  # colour px: an uncovered pixel this close to a square is a gap (closes gaps up to 2 px wide)


def _close_gaps(z: np.ndarray) -> np.ndarray:
    """Colour pixels no square covers but one within SPLAT_GAP_PX does take the nearest such Z.

    Two neighbouring ToF squares at different depths project (eqs. 7-8, 1-2, parallax of the
    ToF's offset) with their edges rounded apart, leaving 1-2 px lines across a leaf. Such a
    line is not a missing return: left as one, every patch it crosses was opened (eq. 13 with
    ``z_far_cm``), so leaf interiors got the background's range (seed 1, four pairs: opened
    leaf pixels 83 -> 56 % of those with a range on greenhouse, 89 -> 62 % on clean)."""
    g = 2 * SPLAT_GAP_PX + 1
    near = cv2.erode(z, np.ones((g, g), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
    return np.where(np.isfinite(z), z, near).astype(np.float32)


def disparity_range(dist_m: np.ndarray, cm: ColourModel, tm: ToFModel, baseline_cm: float,
                    r: int = R_PATCH, k: float = K_PAD, z_far_cm: float | None = None,
                    z_near_cm: float | None = None, reads_far: float = 0.0, reads_near: float = 0.0) -> DisparityRange:
    """Eqs. 13-15 for every colour pixel; ``baseline_cm`` is |s| of the stereo pair.

    ``z_far_cm``: a patch that also holds colour pixels without a ToF depth (an invalid,
    too-dark ToF pixel: in practice the far background) may see that far: its max Z is
    taken as ``z_far_cm``, so background pixels next to a leaf are not forced to the
    leaf's depth; ``math.inf``: any depth (``d_min`` = 0, see :func:`range_for`).
    ``None``: the paper's min/max over the measured pixels only.
    ``z_near_cm``: readings nearer than this are dropped (module docstring); ``None`` keeps all.
    ``reads_far`` / ``reads_near``: the ToF's known error modes as a fraction of Z. A reading
    may be up to ``reads_far`` too far (multipath: indirect light arrives late; a phase
    error from a second ToF on the same channel), so the true disparity may be up to
    ``(1 + reads_far)`` times the one of the nearest reading: ``d_max`` is widened by that
    factor before ``+ k``; likewise ``d_min`` by ``(1 - reads_near)`` before ``- k``.
    Proportional to the disparity, so the margin is bounded (a few px at the row's depths).
    """
    z, dropped = _splat(dist_m, cm, tm, z_near_cm)
    ok = np.isfinite(z)
    kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    zmin = cv2.erode(np.where(ok, z, np.float32(1e9)).astype(np.float32), kernel)
    fill = np.float32(0) if z_far_cm is None else np.float32(z_far_cm)
    zmax = cv2.dilate(np.where(ok, z, fill).astype(np.float32), kernel)
    zmax = np.where(zmin < 1e8, zmax, 0)
    have = zmax > 0
    s = abs(float(baseline_cm))
    with np.errstate(divide="ignore", invalid="ignore"):
        # (a patch opened to any depth gives -k: no disparity is below 0)
        d_min = np.where(have, np.maximum((1.0 - reads_near) * s * cm.f / zmax - k, 0), np.nan).astype(np.float32)
        d_max = np.where(have, (1.0 + reads_far) * s * cm.f / zmin + k, np.nan).astype(np.float32)
    return DisparityRange(z_tof=z, d_min=d_min, d_max=d_max, n_dropped=dropped)


def range_for(dist_m: np.ndarray, cm: ColourModel, tm: ToFModel, baseline_cm: float, p: Params) -> DisparityRange:
    """:func:`disparity_range` with the parameters' r, k, margins and opening (the one place that maps them).

    An opened patch (``open_missing``) sees as far as ``open_far_cm``; None = any depth. A
    missing return means too little light came back — the surface is beyond the ToF's reach
    or dark — which bounds its depth from neither side, so the honest far end is d = 0. Capped
    at ``z_far_cm`` (the first version), the background beyond the row (the greenhouse's wall
    at ~7 m, d ~ 8 px) lay outside every range next to a leaf (bench/stereo.py, docs/processing.md)."""
    z_open = (p.open_far_cm if p.open_far_cm is not None else math.inf) if p.open_missing else None
    return disparity_range(dist_m, cm, tm, abs(float(baseline_cm)), r=p.r, k=p.k, z_far_cm=z_open,
                           z_near_cm=p.z_near_cm, reads_far=p.tof_reads_far, reads_near=p.tof_reads_near)
