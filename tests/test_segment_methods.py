"""Leaf detection methods (processing/segment/) on a drawn scene whose truth is known pixel for pixel.

The scene has what the greenhouse images have and defeats eq. 19's depth edges: a green
textured background (the next row, the wall) that has no disparity on half its pixels, leaves
whose disparity is noisy with 40 % holes, two overlapping leaves at nearly the same depth, and a
stem crossing a leaf in front of it.
"""

import cv2
import numpy as np
import pytest

from processing.params import Params
from processing.segment.leaves import segment

H, W = 360, 640
D_FAR = 27.5  # disparity of the farthest plant depth (200 cm at f = 1100 px, s = 5 cm)


def _leaf(mask_list, centre, axes, angle):
    m = np.zeros((H, W), np.uint8)
    cv2.ellipse(m, centre, axes, angle, 0, 360, 1, -1)
    mask_list.append(m.astype(bool))


def drawn_scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    # Background: dark green blotches (the far rows), disparity 8 on half of its pixels.
    blot = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 3)
    rgb = np.stack([14 + 6 * blot, 30 + 14 * blot, 12 + 5 * blot], -1)
    disp = np.full((H, W), 8.0, np.float32)
    truth = np.zeros((H, W), np.int32)
    leaves: list[np.ndarray] = []
    _leaf(leaves, (150, 110), (95, 45), 20)  # 1: behind 2, same depth within 3 %
    _leaf(leaves, (250, 150), (90, 45), -25)  # 2: overlaps 1, in front
    _leaf(leaves, (470, 120), (90, 50), 10)  # 3: a stem crosses it
    _leaf(leaves, (330, 280), (80, 40), 0)  # 4: alone
    shade = [(40, 120, 35), (60, 160, 45), (50, 140, 40), (45, 130, 40)]
    depth = [68.0, 70.0, 64.0, 72.0]
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    for i, (m, c, d) in enumerate(zip(leaves, shade, depth), 1):
        gain = 1.0 + 0.002 * (xx - xx[m].mean())  # flash fall-off across the leaf
        rgb[m] = (np.array(c, np.float32) * gain[m, None])
        disp[m] = d + 0.01 * (yy[m] - yy[m].mean())  # a slightly tilted leaf
        truth[m] = i
    stem = (np.abs(xx - 470) < 6) & (yy > 40)
    rgb[stem] = (70, 175, 60)
    disp[stem] = 76.0
    truth[stem] = 0
    rgb = np.clip(rgb + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8)
    disp = disp + rng.normal(0, 1.5, disp.shape).astype(np.float32)
    disp[rng.random((H, W)) < 0.4] = np.nan  # the left-right check's holes (on the background: 50 %)
    disp[(truth == 0) & ~stem & (rng.random((H, W)) < 0.2)] = np.nan
    return rgb, disp, truth


def detected(labels: np.ndarray, truth: np.ndarray) -> list[float]:
    """Best IoU of a detection with each truth leaf."""
    out = []
    for lid in range(1, truth.max() + 1):
        tm = truth == lid
        out.append(max(((labels == k) & tm).sum() / ((labels == k) | tm).sum()
                       for k in range(1, labels.max() + 1)) if labels.max() else 0.0)
    return out


def test_default_finds_overlapping_and_stem_crossed_leaves_on_noisy_depth():
    rgb, disp, truth = drawn_scene()
    labels, leaves = segment(rgb, disp, params=Params(), d_far=D_FAR)
    ious = detected(labels, truth)
    # Every leaf (>= 90 %): leaf 3 only when its two halves beside the stem are merged into one
    # (each half alone has IoU < 0.5), leaves 1 and 2 only when kept apart.
    assert min(ious) >= 0.5, ious
    assert np.mean(ious) >= 0.75, ious
    # No detection on the green background or the stem: each is mostly one truth leaf.
    for lf in leaves:
        ids, cnt = np.unique(truth[lf.mask], return_counts=True)
        assert ids[np.argmax(cnt)] != 0 and cnt.max() / lf.pixels >= 0.8, (lf.label, dict(zip(ids, cnt)))
    assert labels.max() == len(leaves)
    meds = [lf.median_disparity for lf in leaves]
    assert meds == sorted(meds, reverse=True)  # nearest first, as Table 1 visits them


def test_eq19_interiors_fail_on_this_depth():
    """The evidence for the default: on the same scene eq. 19's depth edges break the leaves up."""
    rgb, disp, truth = drawn_scene()
    ious = detected(segment(rgb, disp, params=Params(segment_method="interiors"), d_far=D_FAR)[0], truth)
    assert sum(i >= 0.5 for i in ious) < len(ious), ious


@pytest.mark.parametrize("method", ["table1", "watershed", "interiors"])
def test_methods_on_clean_depth(method):
    """With exact disparity every method finds the separate leaves; Table 1 walks nearest first."""
    rgb, _, truth = drawn_scene(1)
    depth = np.array([0, 68.0, 70.0, 64.0, 72.0], np.float32)
    disp = np.where(truth > 0, depth[truth], 8.0).astype(np.float32)
    labels, leaves = segment(rgb, disp, params=Params(segment_method=method), d_far=D_FAR)
    ious = detected(labels, truth)
    assert ious[3] >= 0.8 and ious[1] >= 0.5, ious  # the lone leaf and the front one of the pair
    if method == "table1":
        # Nearest plane first: leaf 4 (d = 72), leaf 2 (70), leaf 1 (68), leaf 3 (64); each leaf's
        # main region (its rim of edge pixels may be grown as a region of its own, as in the paper).
        main = [np.bincount(labels[truth == k][labels[truth == k] > 0]).argmax() for k in (4, 2, 1, 3)]
        assert main == sorted(main), main


def test_params_choose_the_method_and_reject_unknown():
    from processing.errors import ProcessingError
    from processing.params import make_params

    assert Params().segment_method == "watershed"
    with pytest.raises(ProcessingError, match="segment_method"):
        make_params({"segment_method": "grabcut"})


def as_seen(rgb, disp, truth, rng):
    """A drawn scene as the pipeline gets it: 2 grey levels of sensor noise on the colour, 1 px of
    noise on the disparity and the left-right check's holes on 40 % of it."""
    rgb = np.clip(rgb + rng.normal(0, 2, rgb.shape), 0, 255).astype(np.uint8)
    disp = disp + rng.normal(0, 1.0, disp.shape).astype(np.float32)
    disp[rng.random((H, W)) < 0.4] = np.nan
    return rgb, disp, truth


def highlight_and_narrow_scene(seed: int = 0):
    """A broad leaf with a specular highlight (white added over a third of it: the chromaticity
    moves towards grey, the body colour stays), and a narrow tapering leaf (18 px at its widest:
    its interior, inside the outline's edge pixels, is narrower than the opening's 17 px disk) beside it; dark background, noisy holed disparity."""
    rng = np.random.default_rng(seed)
    rgb = np.full((H, W, 3), 3.0, np.float32)
    disp = np.full((H, W), 8.0, np.float32)
    truth = np.zeros((H, W), np.int32)
    m1 = np.zeros((H, W), np.uint8)
    cv2.ellipse(m1, (220, 180), (150, 80), 10, 0, 360, 1, -1)
    m2 = np.zeros((H, W), np.uint8)
    cv2.ellipse(m2, (500, 180), (80, 9), 70, 0, 360, 1, -1)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    for i, (m, c, d) in enumerate(((m1, (30, 90, 20), 66.0), (m2, (25, 80, 18), 62.0)), 1):
        m = m.astype(bool)
        rgb[m] = c
        disp[m] = d + 0.01 * (yy[m] - yy[m].mean())
        truth[m] = i
    # Highlight: a patch on the upper part of leaf 1 (edge blurred by 1.5 px), white added: +100 grey levels.
    spot = cv2.GaussianBlur(((((xx - 190) / 70) ** 2 + ((yy - 140) / 35) ** 2) < 1).astype(np.float32), (0, 0), 1.5)
    rgb[truth == 1] += 100 * spot[truth == 1, None]
    return as_seen(rgb, disp, truth, rng)


def test_highlight_stays_on_its_leaf_and_narrow_leaf_is_found():
    rgb, disp, truth = highlight_and_narrow_scene()
    ious = detected(segment(rgb, disp, params=Params(), d_far=D_FAR)[0], truth)
    assert ious[0] >= 0.95 and ious[1] >= 0.6, ious
    # Each mechanism is what finds its leaf: without the specular-free colour test the highlight
    # is a leaf of its own, without the narrow pass the narrow leaf is opened away.
    no_gloss = detected(segment(rgb, disp, params=Params(merge_gloss=100), d_far=D_FAR)[0], truth)
    no_narrow = detected(segment(rgb, disp, params=Params(narrow_r=0), d_far=D_FAR)[0], truth)
    assert no_gloss[0] < 0.85 and no_narrow[1] < 0.5, (no_gloss, no_narrow)


def green_background_scene(seed: int = 0):
    """One leaf before a textured green background that passes the plant mask and whose disparity
    says near (the next row at ~120 cm, as on the greenhouse preset): blotches too fine to be
    interior of their own, so nothing but the growth's stopping rule keeps them off the leaf."""
    rng = np.random.default_rng(seed)
    blot = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 1.5)
    blot /= blot.std()
    rgb = np.stack([14 + 5 * blot, 34 + 12 * blot, 10 + 4 * blot], -1)
    disp = np.full((H, W), 45.0, np.float32)
    truth = np.zeros((H, W), np.int32)
    m = np.zeros((H, W), np.uint8)
    cv2.ellipse(m, (320, 180), (150, 70), 15, 0, 360, 1, -1)
    m = m.astype(bool)
    rgb[m] = (30, 90, 22)
    disp[m] = 66.0
    truth[m] = 1
    return as_seen(cv2.GaussianBlur(rgb, (0, 0), 1.0), disp, truth, rng)  # the lens blurs the outline


@pytest.mark.parametrize("seed", [0, 1])
def test_growth_stops_at_the_outline_on_a_green_background(seed):
    """Grown to the colour edge's ridge the leaf keeps its outline; grown grow_px over every plant
    pixel it takes a ring of the green background (its area too large)."""
    rgb, disp, truth = green_background_scene(seed)
    leaf = truth == 1

    def bleed_and_cover(grow_ridge: bool) -> tuple[float, float]:
        labels, _ = segment(rgb, disp, params=Params(grow_ridge=grow_ridge, merge_body_any=True), d_far=D_FAR)
        det = labels == np.bincount(labels[leaf]).argmax()
        return 1 - (det & leaf).sum() / det.sum(), (det & leaf).sum() / leaf.sum()

    bleed, cover = bleed_and_cover(True)
    assert bleed < 0.015 and cover > 0.98, (bleed, cover)
    assert bleed_and_cover(False)[0] > 0.025


def two_lights_scene(seed: int = 0):
    """A leaf whose two halves are lit differently (a sharp light boundary across it, as a sunlit
    patch's): white added on the left (diffuse light), the body colour scaled up on the right (the
    flash), so the right half is both brighter and more saturated. Their (r, g) chromaticities
    differ by ~0.13, far beyond merge_chroma; their body colour C - min(R, G, B) is the same."""
    rng = np.random.default_rng(seed)
    rgb = np.full((H, W, 3), 3.0, np.float32)
    disp = np.full((H, W), 8.0, np.float32)
    truth = np.zeros((H, W), np.int32)
    m = np.zeros((H, W), np.uint8)
    cv2.ellipse(m, (320, 180), (170, 80), 0, 0, 360, 1, -1)
    leaf = m.astype(bool)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    body = np.array((30, 90, 20), np.float32)
    rgb[leaf & (xx < 320)] = 0.8 * body + 25
    rgb[leaf & (xx >= 320)] = 1.3 * body + 5
    disp[leaf] = 66.0 + 0.01 * (yy[leaf] - 180)
    truth[leaf] = 1
    return as_seen(cv2.GaussianBlur(rgb, (0, 0), 1.0), disp, truth, rng)


@pytest.mark.parametrize("seed", [0, 1])
def test_halves_lit_differently_are_one_leaf_by_body_colour(seed):
    """With ``merge_body_any`` the halves join because their body colours agree, whichever is
    brighter or more saturated; the highlight rule (the brighter half the less saturated) keeps
    them apart."""
    rgb, disp, truth = two_lights_scene(seed)
    on = Params(grow_ridge=True, merge_body_any=True)
    assert detected(segment(rgb, disp, params=on, d_far=D_FAR)[0], truth)[0] >= 0.9
    off = on.model_copy(update=dict(merge_body_any=False))
    assert detected(segment(rgb, disp, params=off, d_far=D_FAR)[0], truth)[0] < 0.6
