"""Leaf length from the RGB-D camera (processing.length) against known geometry."""

import cv2
import numpy as np
import pytest

from processing.length.measure import levels_to_mm, measure_frame
from processing.length.params import LengthParams

P = LengthParams()
H, W, DH, DW = 960, 1280, 235, 237


def _tilted_leaf(z_base_mm=650.0, z_tip_mm=760.0, offset=600.0, per=0.78125):
    """A green ellipse (major axis along x, 400 px) on black; its depth rises linearly base -> tip."""
    rgb = np.zeros((H, W, 3), np.uint8)
    cx, cy, a, b = 640, 480, 200, 80
    cv2.ellipse(rgb, (cx, cy), (a, b), 0, 0, 360, (40, 160, 30), -1)
    # depth image: the same plane, sampled at the depth pixels (shared centre, f ratio)
    k = P.depth_f_px / P.rgb_f_px
    xr = (np.arange(DW) - (DW - 1) / 2) / k + (W - 1) / 2  # depth column -> RGB x
    s = np.clip((xr - (cx - a)) / (2 * a), 0, 1)
    z = z_base_mm + s * (z_tip_mm - z_base_mm)
    levels = np.tile(np.rint((z - offset) / per), (DH, 1)).astype(np.uint8)
    base = np.array([cx - a - (W - 1) / 2, 0.0]) * z_base_mm / P.rgb_f_px
    tip = np.array([cx + a - (W - 1) / 2, 0.0]) * z_tip_mm / P.rgb_f_px
    true_3d = float(np.linalg.norm(np.r_[tip - base, z_tip_mm - z_base_mm]))
    return rgb, levels, true_3d


def test_levels_map_through_the_given_calibration_not_a_constant():
    lv = np.array([[0, 1, 255]], np.uint8)
    mm = levels_to_mm(lv, 550.0, 1.25)
    assert np.isnan(mm[0, 0]) and mm[0, 1] == 551.25 and mm[0, 2] == 550.0 + 255 * 1.25


def test_tilted_leaf_lengths_match_the_geometry():
    rgb, levels, true_3d = _tilted_leaf()
    fr = measure_frame(rgb, levels, 600.0, 0.78125, P)
    assert fr.notes == [] and len(fr.rows) == 1
    r = fr.rows[0]
    assert r["chord_px"] == pytest.approx(400, abs=4)
    assert {round(r["base_x"]), round(r["tip_x"])} <= {440, 441, 839, 840}
    assert 0.85 * 110.0 <= r["ac_mm"] <= 110.0  # 2-98 % of the leaf's levels: robust, a little short
    assert r["midline_mm"] == pytest.approx(true_3d, rel=0.03)
    ref = 600.0 + 127.5 * 0.78125
    assert r["rgb_mm"] == pytest.approx(r["chord_px"] * ref / P.rgb_f_px, rel=1e-6)
    assert r["paper_mm"] == pytest.approx(np.hypot(r["rgb_mm"], r["ac_mm"]), rel=1e-6)


def test_a_stem_is_cut_off_by_the_opening():
    rgb, levels, _ = _tilted_leaf()
    cv2.line(rgb, (440, 480), (200, 900), (40, 160, 30), 6)  # a petiole/stem from the base
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    assert len(r) == 1 and r[0]["chord_px"] == pytest.approx(400, abs=6)


def test_no_depth_and_all_zero_levels_give_rgb_only_lengths_and_a_note():
    rgb, levels, _ = _tilted_leaf()
    for lv in (None, np.zeros_like(levels)):
        fr = measure_frame(rgb, lv, 600.0, 0.78125, P)
        assert len(fr.notes) == 1 and len(fr.rows) == 1
        r = fr.rows[0]
        assert np.isfinite(r["rgb_mm"]) and np.isnan(r["paper_mm"]) and np.isnan(r["midline_mm"])
