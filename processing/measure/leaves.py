"""Every leaf of one image measured: surface, area (smoothed and raw) and pose, one row each.

The per-image measuring step after detection, shared by :func:`processing.runner.process_image`
and bench/leaf_area.py's truth-mask mode, so both measure a leaf the same way whatever found it.
"""

from __future__ import annotations

import numpy as np

from calibration.models import ColourModel
from processing.measure.area import leaf_surface, mesh_area
from processing.measure.pose import leaf_pose
from processing.measure.tof_tilt import (ToFSamples, corrected, correction_plane, image_spread, leaf_offsets,
                                         slope_prior)
from processing.params import Params
from processing.segment.leaves import Leaf


def measure_leaves(z: np.ndarray, labels: np.ndarray, leaves: list[Leaf], cm: ColourModel,
                   params: Params, tof: ToFSamples | None = None) -> list[dict]:
    """One row per measurable leaf of ``leaves``; ``labels`` is the image's label map (0 = no leaf).

    ``tof``: the trigger's ToF frame as colour-image samples (:func:`processing.measure.tof_tilt.tof_samples`);
    with ``params.tof_tilt`` each leaf's tilt comes from its ToF samples where the ToF agrees with the
    stereo over the image (:mod:`processing.measure.tof_tilt`)."""
    p = params
    h, w = labels.shape
    # Each leaf in a window around its box (whole-image masks made every step scan 600k pixels):
    # wide enough for the local-linear kernel and the occlusion ring.
    pad = int(3 * p.smooth_sigma) + 3
    measured = []
    for lf in leaves:
        x0, y0, x1, y1 = lf.bbox
        wx0, wy0, wx1, wy1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)
        win = (slice(wy0, wy1), slice(wx0, wx1))
        mw = lf.mask[win]
        # A depth beyond the row's farthest plant is the background seen through or beside the
        # leaf (stereo matched past it): no depth there, as the detector's plant mask has it.
        with np.errstate(invalid="ignore"):
            zw = np.where(z[win] <= p.plant_z_max_cm, z[win], np.nan).astype(np.float32)
        srf = leaf_surface(zw, mw, cm, surface=p.surface, sigma=p.smooth_sigma, outlier_cm=p.outlier_cm,
                           b=p.loess_b, t_h=p.loess_T_h, span_min=p.loess_span_min, with_raw=True,
                           surface_tol_cm=p.surface_tol_cm,
                           noise_cm=p.loess_noise_cm, origin=(wx0, wy0), with_surface=True)
        if not srf["area_cm2"] > 0:
            continue  # a green region with no depth at all (every pixel failed the check): not measurable
        measured.append((lf, win, (wx0, wy0), mw, zw, srf))
    tilts = _tof_tilts(measured, tof, p) if tof is not None and p.tof_tilt else [None] * len(measured)
    rows = []
    for (lf, win, (wx0, wy0), mw, zw, srf), plane in zip(measured, tilts):
        if plane is not None:
            srf["surface"] = corrected(srf["surface"], mw, plane)
            srf["area_cm2"] = mesh_area(srf["surface"], mw, cm, wx0, wy0)
        x0, y0, x1, y1 = lf.bbox
        rows.append(dict(leaf=lf.label, area_cm2=srf["area_cm2"], area_raw_cm2=srf["area_raw_cm2"],
                         span=srf["span"], pixels=lf.pixels, depth_share=srf.get("inlier_share", 0.0), mean_z_cm=float(np.nanmean(zw[mw])),
                         median_disparity=lf.median_disparity, x0=x0, y0=y0, x1=x1, y1=y1, tof_tilt=plane is not None,
                         **leaf_pose(zw, mw, cm, labels[win], origin=(wx0, wy0), frame=(h, w),
                                     surface=srf.get("surface") if p.pose_from_surface else None)))
    return rows


def _tof_tilts(measured: list, tof: ToFSamples, p: Params) -> list:
    """Per measured leaf its ToF correction plane, or None (too few samples, or the image's ToF
    disagrees with the stereo by more than ``tof_agree_cm``: then none is used)."""
    offsets = [leaf_offsets(tof, srf["surface"], mw, origin) for _, _, origin, mw, _, srf in measured]
    if not image_spread([d for _, _, d in offsets]) <= p.tof_agree_cm:  # (NaN: no samples at all)
        return [None] * len(measured)
    priors = [slope_prior(srf["surface"], mw, tof.f, p.stereo_slope_err, p.stereo_slope_floor) if p.stereo_slope_err > 0
              else None for _, _, _, mw, _, srf in measured]
    return [correction_plane(u, v, d, p.tof_gate_cm, pr) for (u, v, d), pr in zip(offsets, priors)]


def labelled_leaves(label_map: np.ndarray, min_px: int) -> tuple[np.ndarray, list[Leaf]]:
    """Leaves of a given label map (a simulator's truth ids, hand-drawn masks; 0 = none) as the
    detector's :class:`Leaf` list, but keeping the map's ids (the detector's
    ``segment.leaves.leaves_from_labels`` renumbers nearest first); regions under ``min_px`` dropped."""
    out = []
    ids, n = np.unique(label_map[label_map > 0], return_counts=True)
    for lid, c in zip(ids, n):
        if c < min_px:
            continue
        m = label_map == lid
        ys, xs = np.nonzero(m)
        out.append(Leaf(label=int(lid), mask=m, pixels=int(c), median_disparity=float("nan"),
                        bbox=(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)))
    labels = np.where(np.isin(label_map, [lf.label for lf in out]), label_map, 0).astype(np.int32)
    return labels, out
