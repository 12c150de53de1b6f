"""Leaf length from one RGB-D frame (seed 003): tip and base, BC, AC, L = sqrt(BC² + AC²), 3-D midline.

The paper marked tip and base by hand in ImageJ. Here, with depth, each leaf's pixels are
lifted into 3-D (local planes through its own depth samples) and base and tip are the ends
of the longest 3-D chord between outline points, so a leaf seen end-on (whose outline's
longest 2-D chord runs across it) still gets its real ends; without depth they are the ends
of the outline's longest 2-D chord. The base is the end nearer to what the opening cut off
(the petiole).
  rgb_mm    the outline's longest 2-D chord with the paper's fixed RGB scale (one distance
            for the whole image, ``ref_distance_mm``): the RGB-only length L3
  bc_mm     BC: base -> tip across the line of sight, each end at its own depth
  ac_mm     AC: the depth difference of tip and base (the right angle's other side)
  paper_mm  L = sqrt(BC_fixed² + AC²) with BC_fixed the base -> tip distance in the fixed RGB
            scale: the paper's corrected L4
  midline_mm  3-D length along the midline: the centres of the lifted pixels as a smooth
            curve from base to tip (no straight-slope assumption)
Pure: arrays + the level -> mm mapping in, rows out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from processing.length.leaves import (centres_on, depth_in_rgb, depth_pixel_centres, depth_sample_xy, leaf_masks,
                                      plant_mask)
from processing.length.params import LengthParams
from processing.length.surface import fit_inverse_depth, surface_depth
from processing.length.visible import facing, why_incomplete


def levels_to_mm(levels: np.ndarray, offset_mm: float, mm_per_level: float) -> np.ndarray:
    """depth_mm = offset + level x mm_per_level; level 0 = no depth (NaN) (drivers/depthcam/PROTOCOL.md)."""
    lv = np.asarray(levels, float)
    return np.where(lv > 0, offset_mm + lv * mm_per_level, np.nan)


@dataclass
class LengthFrame:
    labels: np.ndarray  # RGB-sized int32, 0 = none
    rows: list[dict]
    midlines: dict[int, np.ndarray] = field(default_factory=dict)  # leaf -> (N, 2) RGB x, y
    notes: list[str] = field(default_factory=list)


def _ends(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two ends (x, y) of the longest chord of the mask (over its convex hull's corners)."""
    import cv2

    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.vstack([c.reshape(-1, 2) for c in cs])
    hull = cv2.convexHull(pts).reshape(-1, 2).astype(float)
    d = np.linalg.norm(hull[:, None] - hull[None], axis=-1)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    return hull[i], hull[j]


def _px(pt: np.ndarray, h: int, w: int) -> tuple[int, int]:
    return min(max(int(round(pt[1])), 0), h - 1), min(max(int(round(pt[0])), 0), w - 1)


def _midline(mask: np.ndarray, base: np.ndarray, tip: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) centres of the mask's cross-sections perpendicular to base -> tip."""
    h, w = mask.shape
    v = tip - base
    L = float(np.linalg.norm(v))
    u = v / max(L, 1e-9)
    perp = np.array([-u[1], u[0]])
    t = np.linspace(0.0, L, n)
    half = int(L) + 1
    off = np.arange(-half, half + 1, dtype=float)
    P = base + t[:, None, None] * u + off[None, :, None] * perp  # (n, offsets, 2)
    xi = np.clip(np.rint(P[..., 0]).astype(int), 0, w - 1)
    yi = np.clip(np.rint(P[..., 1]).astype(int), 0, h - 1)
    inside = mask[yi, xi]
    offs = np.zeros(n)
    for k in range(n):
        ins = np.flatnonzero(inside[k])
        if len(ins) == 0:
            continue
        # the run of inside offsets nearest the chord
        runs = np.split(ins, np.flatnonzero(np.diff(ins) > 1) + 1)
        r = min(runs, key=lambda r: 0 if r[0] <= half <= r[-1] else min(abs(r[0] - half), abs(r[-1] - half)))
        offs[k] = off[(r[0] + r[-1]) // 2]
    # a midrib bends smoothly: a parabola through the centres, pinned to the ends (base, tip)
    s = t / max(L, 1e-9)
    basis = s * (1 - s)
    a = float(np.dot(basis, offs) / max(np.dot(basis, basis), 1e-9))
    return base + t[:, None] * u + (a * basis)[:, None] * perp


def _unproject(P: np.ndarray, shape: tuple[int, int], f: float) -> np.ndarray:
    h, w = shape
    return np.stack([P[:, 0] * f / P[:, 2] + (w - 1) / 2, P[:, 1] * f / P[:, 2] + (h - 1) / 2], 1)


def _leaf_3d(mask: np.ndarray, depth_rgb: np.ndarray, sample_xy: tuple[np.ndarray, np.ndarray], f: float,
             n_mid: int, radius: int = 10, tol_mm: float = 25.0):
    """(base xyz, tip xyz, 3-D midline (n_mid, 3)) of one leaf from its pixels lifted into 3-D, or None.

    Depth per pixel: a plane through the leaf's own depth samples within ``radius`` px (at
    the depth pixels' centres, ``sample_xy``) that lie within ``tol_mm`` of a smooth surface
    fitted to the whole leaf, so the leaf behind and mixed border pixels are left out while a
    tip that bends away from the smooth fit keeps its depth, and a window cut off by the
    leaf's outline is not biased towards the leaf's middle; the surface where too few
    samples are near. Ends: the longest 3-D chord between outline points,
    so a leaf seen end-on (its outline's longest 2-D chord runs across it) still gets its
    base and tip. Midline: the centres of the lifted pixels, as offsets from that chord,
    fitted by s(1 - s)(a + b s) (pinned at both ends), then its arc length."""
    import cv2

    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    step = max(1, int(np.sqrt(len(xs) / 3000)))
    sub = (ys % step == 0) & (xs % step == 0)
    z = depth_rgb[ys[sub], xs[sub]]
    ok = np.isfinite(z)
    coef = fit_inverse_depth(np.stack([xs[sub], ys[sub]], 1)[ok].astype(float), z[ok], (h, w), f)
    if coef is None:
        return None
    y0, y1 = max(ys.min() - radius, 0), min(ys.max() + radius + 1, h)
    x0, x1 = max(xs.min() - radius, 0), min(xs.max() + radius + 1, w)
    m = mask[y0:y1, x0:x1]
    gy, gx = np.mgrid[y0:y1, x0:x1]
    fit = surface_depth(coef, np.stack([gx.ravel(), gy.ravel()], 1), (h, w), f).reshape(m.shape)
    zb = depth_rgb[y0:y1, x0:x1]
    # a depth sample is the leaf's only where the depth pixel's centre lies on the leaf: near the
    # outline the nearest sample may have been taken on the surface beside it (a nearer leaf)
    centre_on = centres_on(mask, sample_xy[0][x0:x1], sample_xy[1][y0:y1])
    with np.errstate(invalid="ignore"):
        valid = m & centre_on & np.isfinite(zb) & (np.abs(zb - fit) <= tol_mm)
    sx = np.broadcast_to(sample_xy[0][x0:x1][None, :] - x0, m.shape)
    sy = np.broadcast_to(sample_xy[1][y0:y1][:, None] - y0, m.shape)
    zv = np.where(valid, zb, 0.0)
    vf = valid.astype(np.float64)
    zs = fit.copy()
    zm = zs[m]
    todo = np.ones(len(zm), bool)
    gx_m, gy_m = gx[m] - x0, gy[m] - y0
    for r in (radius, 3 * radius):  # a wider window where the near one holds too few samples (a tip
        k = (2 * r + 1, 2 * r + 1)  # beyond the camera's range), the whole-leaf surface last

        def box(a):
            return cv2.boxFilter(np.ascontiguousarray(a, np.float64), -1, k, normalize=False,
                                 borderType=cv2.BORDER_CONSTANT)[m]

        n, Sx, Sy, Sz = box(vf), box(vf * sx), box(vf * sy), box(zv)
        Sxx, Sxy, Syy, Sxz, Syz = box(vf * sx * sx), box(vf * sx * sy), box(vf * sy * sy), box(zv * sx), box(zv * sy)
        nn = np.maximum(n, 1e-9)
        spread = (Sxx / nn - (Sx / nn) ** 2) * (Syy / nn - (Sy / nn) ** 2) - (Sxy / nn - Sx * Sy / nn**2) ** 2
        plane = todo & (spread > 4.0**2)  # the samples span >= ~4 px both ways: a local plane is determined
        if plane.any():
            A = np.stack([np.stack([Sxx, Sxy, Sx], -1), np.stack([Sxy, Syy, Sy], -1),
                          np.stack([Sx, Sy, n], -1)], -2)[plane]
            coef = np.linalg.solve(A + 1e-9 * np.eye(3), np.stack([Sxz, Syz, Sz], -1)[plane][..., None])[..., 0]
            zm[plane] = coef[:, 0] * gx_m[plane] + coef[:, 1] * gy_m[plane] + coef[:, 2]
            todo &= ~plane
    zv_ok = zb[valid]
    if len(zv_ok) == 0:
        return None
    # no extrapolation beyond the depths the leaf shows (+- tol): a fit over a leaf with few
    # samples on one side must not fling its far end away
    zm = np.clip(zm, float(zv_ok.min()) - tol_mm, float(zv_ok.max()) + tol_mm)
    zs[m] = zm
    if not np.all(np.isfinite(zm)) or np.any(zm <= 0):
        return None

    def xyz(px: np.ndarray) -> np.ndarray:
        zz = zs[px[:, 1].astype(int) - y0, px[:, 0].astype(int) - x0]
        return np.stack([(px[:, 0] - (w - 1) / 2) * zz / f, (px[:, 1] - (h - 1) / 2) * zz / f, zz], 1)

    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    rim = np.vstack([c.reshape(-1, 2) for c in cs])
    R = xyz(rim[:: max(1, len(rim) // 600)])
    d = np.linalg.norm(R[:, None] - R[None], axis=-1)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    base, tip = R[i], R[j]
    Lc = float(d[i, j])
    P = xyz(np.stack([xs[sub], ys[sub]], 1))
    ax = (tip - base) / max(Lc, 1e-9)
    s = (P - base) @ ax / max(Lc, 1e-9)
    off = P - base - np.outer(s * Lc, ax)
    inside = (s > 0) & (s < 1)
    B = np.stack([s * (1 - s), s * s * (1 - s)], 1)[inside]
    coef = np.linalg.lstsq(B, off[inside], rcond=None)[0] if inside.sum() >= 4 else np.zeros((2, 3))
    t = np.linspace(0.0, 1.0, n_mid)
    mid = base + np.outer(t * Lc, ax) + np.stack([t * (1 - t), t * t * (1 - t)], 1) @ coef
    return base, tip, mid


def _leaf_samples(mask: np.ndarray, depth_mm: np.ndarray, centres: tuple[np.ndarray, np.ndarray],
                  p: LengthParams) -> tuple[np.ndarray, np.ndarray]:
    """((N, 3) mm: the depth samples whose depth pixel's centre (``centres``,
    :func:`depth_pixel_centres`) lies on the leaf, lifted into 3-D; (M, 2) RGB px: where such
    samples have no depth (level 0))."""
    h, w = mask.shape
    sx, sy = centres
    on = centres_on(mask, sx, sy)
    ok = np.isfinite(depth_mm)
    r, c = np.nonzero(on & ok)
    z = depth_mm[r, c]
    pts = np.stack([(sx[c] - (w - 1) / 2) * z / p.rgb_f_px, (sy[r] - (h - 1) / 2) * z / p.rgb_f_px, z], 1)
    r0, c0 = np.nonzero(on & ~ok)
    return pts, np.stack([sx[c0], sy[r0]], 1)


def measure_frame(rgb: np.ndarray, levels: np.ndarray | None, offset_mm: float, mm_per_level: float,
                  params: LengthParams | None = None, labels: np.ndarray | None = None) -> LengthFrame:
    """Every leaf of one RGB-D frame; ``levels`` None = no depth frame (RGB-only lengths).

    ``labels`` (RGB-sized int, 0 = none) replaces the segmentation with given leaf masks
    (bench/leaf_length.py --masks truth: the length path alone on the simulator's leaves)."""
    p = params or LengthParams()
    notes = []
    depth = None
    if levels is not None:
        depth = levels_to_mm(levels, offset_mm, mm_per_level)
        if not np.isfinite(depth).any():
            notes.append("depth levels all 0 (nothing in the depth camera's range): RGB-only lengths")
            depth = None
    else:
        notes.append("no depth frame: RGB-only lengths")
    if labels is None:
        labels, plant = leaf_masks(rgb, depth, p)
    else:
        plant = plant_mask(rgb, p) | (labels > 0)
    h, w = labels.shape
    ref = p.ref_distance_mm or (offset_mm + 127.5 * mm_per_level)
    depth_rgb = depth_in_rgb(depth, (h, w), p) if depth is not None else None
    sample_xy = depth_sample_xy((h, w), depth.shape, p) if depth is not None else None
    centres = depth_pixel_centres((h, w), depth.shape, p) if depth is not None else None
    range_mm = (offset_mm + mm_per_level, offset_mm + 255 * mm_per_level)  # levels 1..255
    cut = plant & (labels == 0)  # what the opening removed: stems and petioles
    cut_dist = ndimage.distance_transform_edt(~cut) if cut.any() else None
    rows, mids = [], {}
    for i, sl in enumerate(ndimage.find_objects(labels), 1):
        if sl is None:
            continue
        mask = labels == i
        a, b = _ends(mask)  # RGB alone: the outline's longest chord
        chord_px = float(np.linalg.norm(b - a))
        row = dict(leaf=i, pixels=int(mask.sum()), chord_px=chord_px, rgb_mm=chord_px * ref / p.rgb_f_px,
                   bc_mm=np.nan, ac_mm=np.nan, paper_mm=np.nan, midline_mm=np.nan, depth_mm=np.nan,
                   depth_share=0.0)
        pts = None
        if depth_rgb is not None:
            z = depth_rgb[mask]
            share = float(np.isfinite(z).mean())
            row["depth_share"] = share
            got = _leaf_3d(mask, depth_rgb, sample_xy, p.rgb_f_px, p.midline_samples) if share >= p.min_depth_share else None
            if got is not None:
                base3, tip3, mid3 = got
                a, b = _unproject(np.stack([base3, tip3]), (h, w), p.rgb_f_px)
                ac = float(abs(tip3[2] - base3[2]))  # the height difference AC of the right-angle model
                ends_px = float(np.linalg.norm(b - a))
                row.update(depth_mm=float(np.nanmedian(z)), bc_mm=float(np.linalg.norm((tip3 - base3)[:2])),
                           ac_mm=ac, paper_mm=float(np.hypot(ends_px * ref / p.rgb_f_px, ac)),
                           midline_mm=float(np.sum(np.linalg.norm(np.diff(mid3, axis=0), axis=1))))
                pts = _unproject(mid3, (h, w), p.rgb_f_px)
        if cut_dist is not None and cut_dist[_px(b, h, w)] < cut_dist[_px(a, h, w)]:
            a, b = b, a  # the base is the end nearer to what the opening cut off (the petiole)
            if pts is not None:
                pts = pts[::-1]
        if pts is None:
            pts = _midline(mask, a, b, p.midline_samples)
        pts3, no_depth = _leaf_samples(mask, depth, centres, p) if depth is not None else (np.zeros((0, 3)), np.zeros((0, 2)))
        row.update(base_x=float(a[0]), base_y=float(a[1]), tip_x=float(b[0]), tip_y=float(b[1]),
                   complete=why_incomplete(mask, (a, b), depth_rgb, plant, range_mm, p, facing(pts3), no_depth))
        mids[i] = pts
        rows.append(row)
    return LengthFrame(labels, rows, mids, notes)
