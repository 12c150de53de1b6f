"""The link step: a track whose last views drifted onto a neighbour (pieces of its leaf, partly
hidden views) still takes its leaf back when the leaf is seen whole again (``link_anchor``)."""

import numpy as np

from processing.fuse import link, place
from processing.params import Params

POS = np.arange(8) * 5.0  # trolley travel per trigger, cm


def _det(trigger, x_row, y, area, truth):
    """A clear whole detection at (x_row along the row, y); ``truth`` = the drawn leaf it shows."""
    return dict(rig="rig0", trigger=trigger, leaf=truth, area_cm2=area, cx_cm=x_row - POS[trigger], cy_cm=y,
                cz_cm=80.0, whole=True, occluded=0.0)


def _drawn_row():
    """Leaf A (16 cm²) at y = 0 and its neighbour B (12 cm²) at y = 12. A is whole at triggers 0-2,
    then only pieces of it are found, each nearer B (y 3.5, 7), while B is hidden; at trigger 5
    both are whole again."""
    dets = [_det(t, 10.0, 0.0, 16.0, "A") for t in (0, 1, 2)]
    dets += [_det(t, 10.0, 12.0, 12.0, "B") for t in (0, 1, 2)]
    dets += [_det(3, 10.0, 3.5, 12.0, "A"), _det(4, 10.0, 7.0, 12.0, "A")]
    dets += [_det(5, 10.0, 0.5, 16.0, "A"), _det(5, 10.0, 12.0, 12.0, "B")]
    return place(dets, POS)


def _tracks_of(placed, tracks):
    out = {}
    for d, k in zip(placed, tracks):
        out.setdefault(d["leaf"], set()).add(k)
    return out


def test_anchor_keeps_a_leaf_on_its_track():
    placed = _drawn_row()
    by_leaf = _tracks_of(placed, link(placed, Params(link_anchor=True)))
    assert len(by_leaf["A"]) == 1 and len(by_leaf["B"]) == 1
    assert by_leaf["A"] != by_leaf["B"]


def test_from_the_last_view_only_the_leaf_is_split():
    """The rule off: the drifted track's last view is out of reach of A's whole view (a new track)."""
    placed = _drawn_row()
    by_leaf = _tracks_of(placed, link(placed, Params(link_anchor=False)))
    assert len(by_leaf["A"]) == 2
