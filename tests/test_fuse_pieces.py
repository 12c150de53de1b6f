"""Issue 11, the row step: a leaf detected whole in some triggers and as pieces in others is one
physical leaf with its whole-view area; two neighbouring leaves stay two (pure tables)."""

import numpy as np
import pytest

from processing.fuse import fuse, physical_leaves, place
from processing.fuse.pieces import composite
from processing.params import Params

PX_PER_CM = 10.0  # image scale at the leaves' depth (80 cm)
POS = np.arange(12) * 5.0  # trolley travel per trigger, cm


def _det(trigger, x_row, y, w_cm, h_cm, area, leaf, whole=True, occluded=0.0):
    """A detection whose box is w_cm x h_cm around its centroid (x_row along the row, y camera-local);
    pixels in proportion to its area (40 px per cm²)."""
    cx = x_row - POS[trigger]
    u, v = 640 + cx * PX_PER_CM, 480 + y * PX_PER_CM
    hw, hh = w_cm * PX_PER_CM / 2, h_cm * PX_PER_CM / 2
    return dict(rig="rig0", trigger=trigger, leaf=leaf, area_cm2=area, area_raw_cm2=area * 1.3, pixels=int(40 * area),
                cx_cm=cx, cy_cm=y, cz_cm=80.0, facing=0.9, whole=whole, occluded=occluded, depth_share=0.8,
                x0=int(u - hw), y0=int(v - hh), x1=int(u + hw), y1=int(v + hh),
                top_x_cm=cx, top_y_cm=y - h_cm / 2, bottom_x_cm=cx, bottom_y_cm=y + h_cm / 2)


def _leaf_in_pieces(x_row, y, area, split: dict[int, int], triggers, leaf0=1):
    """One leaf (12 x 10 cm box) over ``triggers``: whole, or in ``split[t]`` pieces side by side
    (strips across its width, areas 45 / 55 % or 40 / 35 / 25 %) that tile it."""
    shares = {2: (0.45, 0.55), 3: (0.40, 0.35, 0.25)}
    dets = []
    for t in triggers:
        n = split.get(t, 1)
        if n == 1:
            dets.append(_det(t, x_row, y, 12, 10, area * (1 + 0.02 * (t % 3)), leaf0))
            continue
        left = x_row - 6
        for j, s in enumerate(shares[n]):
            w = 12 * s
            dets.append(_det(t, left + w / 2, y, w, 10, area * s, leaf0 + j))
            left += w
    return dets


def _leaves_of(phys, x_row, tol=3.0):
    return [p for p in phys if abs(p["x_cm"] - x_row) < tol]


def test_pieces_of_a_leaf_seen_whole_elsewhere_join_its_track_and_keep_its_whole_area():
    dets = _leaf_in_pieces(30.0, 0.0, 100.0, {3: 2, 4: 3, 6: 2}, range(8))
    phys, tracks = physical_leaves(dets, POS, Params())
    assert len(phys) == 1 and len(set(tracks)) == 1  # every piece is the leaf's
    (leaf,) = phys
    assert leaf["n_views"] == 8  # one view per image: the pieces of one image are one composite view
    assert leaf["area_cm2"] == pytest.approx(102.0, abs=2.5)  # from the views detected whole
    assert leaf["whole"]
    off, _ = physical_leaves(dets, POS, Params(fuse_pieces=False))
    assert len(off) > 1  # without the rule the pieces start leaves of their own


def test_a_leaf_in_pieces_before_its_first_whole_view_is_still_one_leaf():
    # Split in the first triggers it is seen, whole afterwards: the reference comes from the later views.
    dets = _leaf_in_pieces(30.0, 0.0, 100.0, {0: 2, 1: 3}, range(6))
    phys, tracks = physical_leaves(dets, POS, Params())
    assert len(phys) == 1 and phys[0]["n_views"] == 6
    assert phys[0]["area_cm2"] == pytest.approx(102.0, abs=2.5)
    assert len(physical_leaves(dets, POS, Params(fuse_pieces=False))[0]) > 1


def test_two_neighbouring_leaves_are_not_merged_while_a_split_one_is_joined():
    # Leaf A (100 cm², box 24..36 cm along the row) split in triggers 3 and 4; leaf B (40 cm², box
    # 31.2..37.2 cm, over A's right edge) beside it in every trigger. In trigger 5 B hides A's right
    # 40 %: A's visible part (60 cm², centroid 27.6 cm) and B touch, and together they have A's size
    # and nearly A's centroid - but B is seen beside A's whole views: another leaf, not a piece of A.
    dets = _leaf_in_pieces(30.0, 0.0, 100.0, {3: 2, 4: 2}, range(8))
    b = [_det(t, 34.2, 0.0, 6, 10, 40.0, leaf=9) for t in range(8)]
    a5 = next(d for d in dets if d["trigger"] == 5)
    a5.update(area_cm2=60.0, pixels=2400, cx_cm=a5["cx_cm"] - 2.4, occluded=0.4, x1=a5["x0"] + 72)
    phys, tracks = physical_leaves(dets + b, POS, Params())
    a, bb = _leaves_of(phys, 29.0), _leaves_of(phys, 34.2, tol=1.0)
    assert len(a) == 1 and len(bb) == 1 and len(phys) == 2
    assert bb[0]["n_views"] == 8 and bb[0]["area_cm2"] == pytest.approx(40.0)
    assert {tracks[len(dets) + i] for i in range(8)} == {bb[0]["leaf_id"]}  # every view of B is B's
    assert a[0]["area_cm2"] == pytest.approx(102.0, abs=2.5)
    assert len(physical_leaves(dets + b, POS, Params(fuse_pieces=False))[0]) > 2


def test_composite_sums_areas_and_joins_the_ends():
    dets = _leaf_in_pieces(30.0, 0.0, 100.0, {0: 3}, [0])
    for d, (top, bottom) in zip(dets, [(-4.0, 3.0), (-5.0, 4.0), (-3.0, 5.0)]):
        d.update(top_y_cm=top, bottom_y_cm=bottom, top_x_cm=d["cx_cm"], bottom_x_cm=d["cx_cm"] + 1)
    c = composite(place(dets, POS))
    assert c["area_cm2"] == pytest.approx(100.0) and c["pixels"] == sum(d["pixels"] for d in dets)
    assert c["pieces"] == 3 and c["x_cm"] == pytest.approx(30.0, abs=0.01)  # area-weighted centroid
    assert c["top_y_cm"] == -5.0 and c["bottom_y_cm"] == 5.0  # the highest top, the lowest bottom
    assert c["x0"] == min(d["x0"] for d in dets) and c["x1"] == max(d["x1"] for d in dets)


def test_a_speck_the_track_held_is_not_the_leafs_measure():
    # A leaf seen only cut by the frame (150 cm² of it in view) and, for one trigger, a 10 cm² speck the
    # track held: the speck is "whole" but under piece_share of the leaf's fullest view.
    views = [_det(0, 30.0, 0.0, 3, 3, 10.0, 1)] + [_det(t, 30.0, 0.0, 12, 14, 150.0, 1, whole=False) for t in (1, 2)]
    placed = place(views, POS)
    (leaf,) = fuse(placed, [0, 0, 0], Params())
    assert not leaf["whole"] and leaf["area_cm2"] == 150.0  # a partial leaf, not a 10 cm² whole one
    (off,) = fuse(placed, [0, 0, 0], Params(piece_share=0.0))
    assert off["whole"] and off["area_cm2"] == 10.0
