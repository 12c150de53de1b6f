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
    assert r["ac_mm"] == pytest.approx(110.0, abs=2 * 0.78125)  # depth of the tip - depth of the base
    assert r["midline_mm"] == pytest.approx(true_3d, rel=0.02)
    ref = 600.0 + 127.5 * 0.78125
    assert r["rgb_mm"] == pytest.approx(r["chord_px"] * ref / P.rgb_f_px, rel=1e-6)
    ends_px = np.hypot(r["tip_x"] - r["base_x"], r["tip_y"] - r["base_y"])
    assert r["paper_mm"] == pytest.approx(np.hypot(ends_px * ref / P.rgb_f_px, r["ac_mm"]), rel=1e-6)


def test_a_stem_is_cut_off_by_the_opening():
    rgb, levels, _ = _tilted_leaf()
    cv2.line(rgb, (440, 480), (200, 900), (40, 160, 30), 6)  # a petiole/stem from the base
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    assert len(r) == 1 and r[0]["chord_px"] == pytest.approx(400, abs=6)


WASHED_OUT = (180, 230, 190)  # a specular highlight on a green leaf: bright, 2g - r - b ~0.15 (below exg_t)


def test_a_highlight_on_a_leaf_tip_stays_with_the_leaf_but_a_bright_object_beside_it_does_not():
    rgb, levels, true_3d = _tilted_leaf()
    band = rgb[:, 750:800]
    band[band.any(axis=2)] = WASHED_OUT  # a highlight across the leaf near its tip (reaches the rim: not a hole)
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    assert len(r) == 1 and r[0]["chord_px"] == pytest.approx(400, abs=4)
    assert r[0]["midline_mm"] == pytest.approx(true_3d, rel=0.02)
    # without the highlight rule the tip is lost
    off = measure_frame(rgb, levels, 600.0, 0.78125, LengthParams(highlight_grey=0)).rows
    assert off[0]["chord_px"] < 370
    # a bright object touching the leaf's end (mostly bordered by background) is not the leaf
    rgb2, levels2, _ = _tilted_leaf()
    cv2.rectangle(rgb2, (835, 380), (1000, 580), WASHED_OUT, -1)
    r2 = measure_frame(rgb2, levels2, 600.0, 0.78125, P).rows
    assert len(r2) == 1 and r2[0]["chord_px"] == pytest.approx(400, abs=6)


def test_no_depth_and_all_zero_levels_give_rgb_only_lengths_and_a_note():
    rgb, levels, _ = _tilted_leaf()
    for lv in (None, np.zeros_like(levels)):
        fr = measure_frame(rgb, lv, 600.0, 0.78125, P)
        assert len(fr.notes) == 1 and len(fr.rows) == 1
        r = fr.rows[0]
        assert np.isfinite(r["rgb_mm"]) and np.isnan(r["paper_mm"]) and np.isnan(r["midline_mm"])


def _depth_frame(shapes, z_of, offset=600.0, per=0.78125):
    """Green ellipses ((cx, cy), (a, b)) on black; depth levels z_of(x, y) (RGB px -> mm) on the
    depth pixels that fall inside an ellipse, level 0 elsewhere (nothing in range)."""
    rgb = np.zeros((H, W, 3), np.uint8)
    for c, ax in shapes:
        cv2.ellipse(rgb, c, ax, 0, 0, 360, (40, 160, 30), -1)
    k = P.depth_f_px / P.rgb_f_px
    xr = (np.arange(DW) - (DW - 1) / 2) / k + (W - 1) / 2
    yr = (np.arange(DH) - (DH - 1) / 2) / k + (H - 1) / 2
    X, Y = np.meshgrid(xr, yr)
    inside = rgb[np.clip(np.rint(Y).astype(int), 0, H - 1), np.clip(np.rint(X).astype(int), 0, W - 1), 1] > 0
    lv = np.where(inside, np.rint((z_of(X, Y) - offset) / per), 0)
    return rgb, np.clip(lv, 0, 255).astype(np.uint8)


def test_a_leaf_seen_end_on_gets_base_and_tip_from_the_depth():
    # in the image 120 px along x, 180 px across; in depth it runs 640 -> 780 mm along x, so in
    # 3-D it is longer along x than across: the ends are at the x extremes, not the outline's longest chord
    cx, cy, a, b = 640, 480, 60, 90
    z_of = lambda x, y: 640.0 + (x - (cx - a)) / (2 * a) * 140.0  # noqa: E731
    rgb, levels = _depth_frame([((cx, cy), (a, b))], z_of)
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    assert len(r) == 1
    r = r[0]
    assert r["chord_px"] == pytest.approx(2 * b, abs=4)  # RGB alone: across the leaf
    assert sorted([r["base_x"], r["tip_x"]]) == pytest.approx([cx - a, cx + a], abs=4)
    zb, zt = 640.0, 780.0
    xb, xt = (cx - a - (W - 1) / 2) * zb / P.rgb_f_px, (cx + a - (W - 1) / 2) * zt / P.rgb_f_px
    assert r["midline_mm"] == pytest.approx(np.hypot(xt - xb, zt - zb), rel=0.03)
    assert r["ac_mm"] == pytest.approx(zt - zb, abs=3)


def test_leaves_touching_at_one_depth_split_at_the_neck():
    rgb, levels = _depth_frame([((400, 480), (230, 80)), ((830, 480), (230, 80))], lambda x, y: 0 * x + 700.0)
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    assert len(r) == 2
    for row in r:  # each whole leaf: 460 px long, 3-D length at 700 mm (the neck region goes to one or the other)
        assert row["midline_mm"] == pytest.approx(460 * 700.0 / P.rgb_f_px, rel=0.06)


def test_a_leaf_in_range_does_not_merge_with_the_green_beyond_the_range():
    # one leaf in range, a second green ellipse overlapping it with no depth (beyond the camera's range)
    rgb, levels = _depth_frame([((500, 480), (200, 80))], lambda x, y: 0 * x + 700.0)
    cv2.ellipse(rgb, (850, 430), (200, 120), 0, 0, 360, (40, 160, 30), -1)
    cv2.ellipse(rgb, (500, 480), (200, 80), 0, 0, 360, (40, 160, 30), -1)
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    ranged = [x for x in r if np.isfinite(x["midline_mm"])]
    assert len(r) == 2 and len(ranged) == 1
    assert ranged[0]["midline_mm"] == pytest.approx(400 * 700.0 / P.rgb_f_px, rel=0.04)


def _pointed_leaf(x0=440, length=400, half_w=20, cy=480):
    """The simulator's leaf outline (rigd/sim/mesh.py): half-width half_w x sqrt(1 - (2u - 1)²) at
    u = 0, 1/8, ..., 1, a polygon pointed at both ends, on black."""
    u = np.linspace(0, 1, 9)
    hw = half_w * np.sqrt(np.clip(1 - (2 * u - 1) ** 2, 0, None))
    x = x0 + u * length
    pts = np.concatenate([np.stack([x, cy - hw], 1), np.stack([x, cy + hw], 1)[::-1]])
    rgb = np.zeros((H, W, 3), np.uint8)
    cv2.fillPoly(rgb, [np.rint(pts).astype(np.int32)], (40, 160, 30))
    return rgb


def test_slender_tips_the_opening_takes_come_back_but_a_petiole_does_not():
    # 400 px long, 40 px wide at most: narrower than the 15 px opening over ~30 px at each end
    rgb = _pointed_leaf()
    cv2.line(rgb, (440, 480), (300, 760), (40, 160, 30), 6)  # a petiole from the base, off the leaf's axis
    r = measure_frame(rgb, None, 600.0, 0.78125, P).rows
    assert len(r) == 1
    base, tip = sorted([r[0]["base_x"], r[0]["tip_x"]])
    assert tip == pytest.approx(840, abs=5)  # the free tip whole
    assert 440 <= base <= 440 + 16  # the base's point up to what the finer opening (8 px) takes with the petiole
    assert r[0]["chord_px"] == pytest.approx(400 - (base - 440), abs=3)
    # the opening alone loses both tips
    assert measure_frame(rgb, None, 600.0, 0.78125, LengthParams(tip_hull_ratio=0)).rows[0]["chord_px"] < 370


def test_leaves_not_wholly_seen_are_marked_not_dropped():
    # cut by the image border
    rgb = np.zeros((H, W, 3), np.uint8)
    cv2.ellipse(rgb, (100, 480), (200, 80), 0, 0, 360, (40, 160, 30), -1)
    r = measure_frame(rgb, None, 600.0, 0.78125, P).rows
    assert len(r) == 1 and r[0]["complete"] == "border"
    # its far end runs beyond the depth range (levels above 255 -> 0): the depth stops at the limit
    z_of = lambda x, y: 700.0 + (x - 440) / 400 * 160.0  # noqa: E731  (x 840 -> 860 mm > 799.2)
    rgb, levels = _depth_frame([((640, 480), (200, 80))], z_of)
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    assert [x["complete"] for x in r] == ["range"]
    # the same leaf wholly in range
    rgb, levels = _depth_frame([((640, 480), (200, 80))], lambda x, y: 700.0 + (x - 440) / 400 * 60.0)
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    assert [x["complete"] for x in r] == ["ok"]


def test_a_leaf_seen_edge_on_is_marked_not_dropped():
    # 400 x 50 px in the image; its depth climbs 3.4 mm per px across it (y): its plane is seen
    # ~78 deg from face-on (cos ~0.2), where the camera sees the near half of a real leaf
    cy = 480
    rgb, levels = _depth_frame([((640, cy), (200, 25))], lambda x, y: 700.0 + (y - cy) * 3.4)
    r = measure_frame(rgb, levels, 600.0, 0.78125, P).rows
    assert [x["complete"] for x in r] == ["edge-on"]
    assert np.isfinite(r[0]["midline_mm"])  # measured all the same
    # tilted less (cos ~0.8): complete
    rgb, levels = _depth_frame([((640, cy), (200, 25))], lambda x, y: 700.0 + (y - cy) * 0.5)
    assert [x["complete"] for x in measure_frame(rgb, levels, 600.0, 0.78125, P).rows] == ["ok"]
    assert [x["complete"] for x in measure_frame(rgb, levels, 600.0, 0.78125,
                                                 LengthParams(min_facing=0.9)).rows] == ["edge-on"]


def test_a_leaf_end_without_depth_is_not_complete():
    # a flat leaf at 700 mm, well inside the range, but the depth camera returns nothing (level 0)
    # on its last 40 px: that end is not measured, whatever the mask
    rgb, levels = _depth_frame([((640, 480), (200, 80))], lambda x, y: 0 * x + 700.0)
    k = P.depth_f_px / P.rgb_f_px
    xr = (np.arange(DW) - (DW - 1) / 2) / k + (W - 1) / 2
    whole = (rgb[..., 1] > 0).astype(np.int32)
    assert [x["complete"] for x in measure_frame(rgb, levels, 600.0, 0.78125, P, labels=whole).rows] == ["ok"]
    levels[:, xr > 800] = 0
    r = measure_frame(rgb, levels, 600.0, 0.78125, P, labels=whole).rows
    assert [x["complete"] for x in r] == ["range"]


def test_simulated_greenhouse_frame_lengths_against_the_midribs():
    # row 8, trigger 9 of the greenhouse preset: two leaves the truth shows whole and in the
    # depth range (bench/leaf_length.py scores them); found, marked complete, 3-D midline
    # within 5 % of the simulator's midrib arc length
    from processing.length.score import matches
    from rigd.sim.presets import GREENHOUSE, make_scene
    from rigd.sim.render import leaf_ids, render_depthcam

    scene = make_scene(8, GREENHOUSE)
    rgb, levels, sf, _ = render_depthcam(scene, 9)
    d = scene.trolley.depthcam
    fr = measure_frame(rgb, levels, d.depth_offset_mm, d.depth_mm_per_level, P)
    got = dict(matches(fr.labels, leaf_ids(sf), fr.rows, {88, 218}))
    assert set(got) == {88, 218}
    for tid, row in got.items():
        assert row["complete"] == "ok"
        assert row["midline_mm"] == pytest.approx(10.0 * scene.leaves[tid - 1].length_cm, rel=0.05)


def test_a_leaf_keeps_its_edge_where_the_depth_pixels_beside_it_see_beyond_the_range():
    # a slanted leaf at 700 mm in front of darker green beyond the range (level 0): every depth pixel
    # whose centre falls off the leaf takes its ~5 x 5 RGB pixels from the leaf (a staircase along
    # the outline); the colour edge gives them back
    rgb = np.zeros((H, W, 3), np.uint8)
    cv2.rectangle(rgb, (300, 250), (1000, 720), (20, 90, 15), -1)
    leaf = np.zeros((H, W), np.uint8)
    cv2.ellipse(leaf, (640, 480), (220, 70), 30, 0, 360, 1, -1)
    rgb[leaf > 0] = (40, 160, 30)
    k = P.depth_f_px / P.rgb_f_px
    xr = np.clip(np.rint((np.arange(DW) - (DW - 1) / 2) / k + (W - 1) / 2).astype(int), 0, W - 1)
    yr = np.clip(np.rint((np.arange(DH) - (DH - 1) / 2) / k + (H - 1) / 2).astype(int), 0, H - 1)
    levels = np.where(leaf[np.ix_(yr, xr)] > 0, np.rint((700.0 - 600.0) / 0.78125), 0).astype(np.uint8)

    def iou(params):
        fr = measure_frame(rgb, levels, 600.0, 0.78125, params)
        ranged = [r for r in fr.rows if np.isfinite(r["midline_mm"])]
        assert len(ranged) == 1
        m, t = fr.labels == ranged[0]["leaf"], leaf > 0
        return (m & t).sum() / (m | t).sum(), ranged[0]

    on, row = iou(P)
    off, _ = iou(LengthParams(block_reach_px=0))
    assert on >= 0.985 and off <= 0.98 and row["complete"] == "ok"
    assert row["chord_px"] == pytest.approx(440, abs=6)


def test_simulated_leaf_edge_beside_green_beyond_the_range_comes_back():
    # greenhouse row 23, trigger 15, leaf 217: its upper-left edge lies against green beyond the
    # depth range; the depth pixels there took a staircase of blocks (its base among them)
    from rigd.sim.presets import GREENHOUSE, make_scene
    from rigd.sim.render import leaf_ids, render_depthcam

    scene = make_scene(23, GREENHOUSE)
    rgb, levels, sf, _ = render_depthcam(scene, 15)
    truth = leaf_ids(sf) == 217
    d = scene.trolley.depthcam

    def cover(params):
        lab = measure_frame(rgb, levels, d.depth_offset_mm, d.depth_mm_per_level, params).labels
        best = np.bincount(lab[truth][lab[truth] > 0]).argmax()
        m = lab == best
        return (m & truth).sum() / truth.sum(), (m & ~truth).sum() / m.sum()

    (c_on, extra_on), (c_off, _) = cover(P), cover(LengthParams(block_reach_px=0))
    assert c_on >= 0.945 and c_off < 0.935 and extra_on < 0.04
