"""Leaf segmentation (excess green + combined edges, eq. 19) on simulated images with true disparity."""

import numpy as np

from processing.segment.leaves import combined_edges, excess_green, segment
from rigd.sim.params import TrolleyParams
from rigd.sim.render import render_trigger
from rigd.sim.scene import Scene


def test_segment_finds_fully_visible_leaves_and_not_stems():
    tp = TrolleyParams()
    scene = Scene.generate(1, tp, n_plants=3)
    found = total = 0
    purity = []
    for rig in (1, 2):
        r = render_trigger(scene, 3, depthcam=False, rigs=[rig])
        n = tp.rigs[rig].name
        t = r.truth.rigs[n]
        # True disparity (eq. 5) isolates the segmentation from stereo errors.
        disp = np.where(t.colour_depth > 0, tp.baseline_cm * tp.rigs[rig].camera.f / t.colour_depth, np.nan)
        labels, leaves = segment(r.rigs[n].colour, disp.astype(np.float32))
        assert labels.max() == len(leaves)
        for lf in leaves:
            purity.append(np.mean(t.colour_kind[lf.mask] == 1))  # kind 1 = leaf
        # Nearest first (Table 1's order).
        meds = [lf.median_disparity for lf in leaves]
        assert meds == sorted(meds, reverse=True)
        for lid, s in t.leaves.items():
            if not s.complete:
                continue
            total += 1
            tm = t.colour_leaf_id == lid
            best = max(((lf.mask & tm).sum() / (lf.mask | tm).sum() for lf in leaves), default=0)
            found += best >= 0.5
    assert total >= 5
    assert found / total >= 0.4, (found, total)
    # Stems are as green as leaves: the opening must keep them out of the leaves.
    assert np.median(purity) >= 0.9, purity


def test_edges_and_excess_green():
    rgb = np.zeros((40, 40, 3), np.uint8)
    rgb[:, :20] = (20, 80, 20)  # green
    rgb[:, 20:] = (80, 20, 20)  # red
    exg = excess_green(rgb)
    # 2g - r - b on chromaticities: (160 - 40) / 120 = 1 and (40 - 100) / 120 = -0.5.
    assert abs(exg[0, 0] - 1.0) < 1e-4 and abs(exg[0, 39] + 0.5) < 1e-4
    disp = np.full((40, 40), 50, np.float32)
    disp[20:] = 60  # a depth step across the rows
    m = combined_edges(rgb, disp)
    # Colour edge alone stays below T_c = 0.5 (at most gamma); the depth step alone reaches 1 - gamma.
    assert 0.2 < m[5, 20] <= 0.4 + 1e-6
    assert m[20, 5] >= 0.55
    assert m[5, 5] < 0.05
