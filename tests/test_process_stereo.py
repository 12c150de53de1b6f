"""ToF search range (eqs. 13-15) and stereo over the whole image against the simulator's truth."""

import numpy as np
import pytest
from scipy.ndimage import maximum_filter, minimum_filter

from calibration.models import ColourModel
from processing.depth.pipeline import depth_from_disparity, depth_image
from processing.depth.quality import total_score
from processing.depth import tof_range
from processing.depth.tof_range import disparity_range, range_for
from processing.params import Params
from rigd.sim.params import TrolleyParams
from rigd.sim.render import render_trigger
from rigd.sim.scene import Scene

RIG = 1


@pytest.fixture(scope="module")
def pair():
    tp = TrolleyParams()
    scene = Scene.generate(1, tp, n_plants=3)
    r0 = render_trigger(scene, 3, depthcam=False, rigs=[RIG])
    r1 = render_trigger(scene, 4, depthcam=False, rigs=[RIG])
    cp = tp.rigs[RIG].camera
    name = tp.rigs[RIG].name
    cm, tm = ColourModel(cp.f), cp.tof_model()
    rng = disparity_range(r0.rigs[name].tof_distance, cm, tm, tp.baseline_cm)  # the paper's eq. 13
    t = r0.truth.rigs[name]
    d_true = tp.baseline_cm * cp.f / np.where(t.colour_depth > 0, t.colour_depth, np.nan)
    return dict(tp=tp, cm=cm, tm=tm, rng=rng, t=t, d_true=d_true, dist=r0.rigs[name].tof_distance,
                ref=r0.rigs[name].colour, partner=r1.rigs[name].colour, r1=r1, name=name)


def _clean_tof_coverage(p):
    """Leaf pixels whose ToF pixel and its 8 neighbours see the same leaf (not a mixed pixel)."""
    t, cm, tm = p["t"], p["cm"], p["tm"]
    yy, xx = np.nonzero(t.colour_leaf_id > 0)
    Z = t.colour_depth[yy, xx]
    X, Y = cm.backproject(xx, yy, Z)
    u, v = tm.project(X, Y, Z)
    ui = np.clip(np.round(u).astype(int), 0, tm.width - 1)
    vi = np.clip(np.round(v).astype(int), 0, tm.valid_rows - 1)
    tid = t.tof_leaf_id[: tm.valid_rows]
    pure = minimum_filter(tid, 3, mode="nearest") == maximum_filter(tid, 3, mode="nearest")
    ok = (tid[vi, ui] == t.colour_leaf_id[yy, xx]) & pure[vi, ui]
    m = np.zeros(t.colour_leaf_id.shape, bool)
    m[yy[ok], xx[ok]] = True
    return m & p["rng"].valid


def test_true_disparity_inside_tof_range(pair):
    rng, d = pair["rng"], pair["d_true"]
    cov = _clean_tof_coverage(pair)
    assert cov.sum() > 2000
    inside = (d[cov] >= rng.d_min[cov]) & (d[cov] <= rng.d_max[cov])
    assert inside.mean() >= 0.95, inside.mean()
    # The range is narrow where the ToF sees a leaf cleanly (that is its point).
    assert np.median(rng.d_max[cov] - rng.d_min[cov]) < 12


def test_tof_error_margins_widen_the_range_by_their_fraction(pair):
    # tof_reads_far / tof_reads_near: the ToF may read that fraction of Z too far / too near
    # (multipath), so the disparity bounds scale by (1 + far) and (1 - near) before +-k.
    base, k = pair["rng"], 1.0
    wide = disparity_range(pair["dist"], pair["cm"], pair["tm"], pair["tp"].baseline_cm, k=k,
                           reads_far=0.1, reads_near=0.05)
    ok = base.valid
    assert np.array_equal(ok, wide.valid)
    np.testing.assert_allclose(wide.d_max[ok], 1.1 * (base.d_max[ok] - k) + k, rtol=1e-5)
    np.testing.assert_allclose(wide.d_min[ok], 0.95 * (base.d_min[ok] + k) - k, rtol=1e-5)
    # ... and the range holds the true disparity on at least as many leaf pixels.
    leaf = ok & (pair["t"].colour_leaf_id > 0)
    d = pair["d_true"][leaf]
    inside = lambda r: np.mean((d >= r.d_min[leaf]) & (d <= r.d_max[leaf]))  # noqa: E731
    assert inside(wide) > inside(base)


def test_near_tof_artefacts_are_dropped(pair):
    # Flying pixels at a leaf/background edge scatter along their rays, a few down to cm
    # (the greenhouse preset: Z of 7 cm). Kept, one sets d_max = s f / Z ~ 780 px and the
    # image's label set past the 512 the matcher takes; nearer than z_near_cm they are dropped.
    tp, cm, tm = pair["tp"], pair["cm"], pair["tm"]
    dist = pair["dist"].copy()
    ok = np.argwhere(np.isfinite(dist[: tm.valid_rows]) & (dist[: tm.valid_rows] > 0))
    fly = ok[:: len(ok) // 5][:5]
    dist[fly[:, 0], fly[:, 1]] = 0.07
    p = Params()
    kept = disparity_range(dist, cm, tm, tp.baseline_cm)
    assert np.nanmax(kept.d_max) > 512
    rng = disparity_range(dist, cm, tm, tp.baseline_cm, z_near_cm=p.z_near_cm)
    assert rng.n_dropped == 5
    assert np.nanmax(rng.d_max) <= tp.baseline_cm * cm.f / p.z_near_cm + p.k
    dep = depth_image(pair["ref"], pair["partner"], dist, cm, tm, tp.baseline_cm, p)
    d0, n = dep.match.labels
    assert d0 + n - 1 <= tp.baseline_cm * cm.f / p.z_near_cm + p.k
    leaf = pair["t"].colour_leaf_id > 0
    assert np.nanmedian(np.abs(dep.disparity[leaf] - pair["d_true"][leaf])) < 1.0


def test_splat_closes_the_gaps_between_tof_squares(pair, monkeypatch):
    # Neighbouring ToF squares at different depths are rounded apart by a pixel or two; such a
    # line is not a missing return (it would open every patch it crosses), so the splat closes
    # it, and leaves the footprint of a real missing return (no square near) without a depth.
    tp, cm, tm, dist = pair["tp"], pair["cm"], pair["tm"], pair["dist"]
    z = pair["rng"].z_tof
    monkeypatch.setattr(tof_range, "_close_gaps", lambda z: z)
    raw = disparity_range(dist, cm, tm, tp.baseline_cm).z_tof
    ok = np.isfinite(raw)
    gap = np.zeros(ok.shape, bool)
    gap[:, 1:-1] |= ~ok[:, 1:-1] & ok[:, :-2] & ok[:, 2:]
    gap[1:-1] |= ~ok[1:-1] & ok[:-2] & ok[2:]
    assert gap.sum() > 500  # 1 px lines (this pair: 920 px)
    assert np.isfinite(z[gap]).all()
    far = maximum_filter(ok, 5) == 0  # no square within 2 px
    assert far.sum() > 10000 and np.isnan(z[far]).all()
    np.testing.assert_array_equal(z[ok], raw[ok])


def test_tof_splat_matches_true_depth(pair):
    z, t = pair["rng"].z_tof, pair["t"]
    m = (t.colour_leaf_id > 0) & np.isfinite(z)
    assert np.median(np.abs(z[m] - t.colour_depth[m])) < 1.5  # cm: alignment of eqs. 7-8 and 1-2


def _depth(p, method, tof):
    return depth_image(p["ref"], p["partner"], p["dist"], p["cm"], p["tm"], p["tp"].baseline_cm,
                       Params(method=method, use_tof=tof))


@pytest.fixture(scope="module")
def results(pair):
    return {(m, tof): _depth(pair, m, tof) for m in ("sgm", "guided") for tof in (True, False)}


def test_depth_over_the_whole_image(pair, results):
    t, d_true = pair["t"], pair["d_true"]
    leaf = t.colour_leaf_id > 0
    dep = results[("sgm", True)]
    # The ToF covers only part of the colour image; every leaf pixel still gets a disparity
    # (or is marked by the left-right check), and the leaves outside the ToF range too.
    assert 0.05 < dep.tof_share < 0.9
    outside = leaf & ~dep.match.has_range
    assert outside.sum() > 2000
    assert np.isfinite(dep.match.raw[leaf]).all()
    err_out = np.abs(dep.disparity[outside] - d_true[outside])
    assert np.nanmedian(err_out) < 1.0, np.nanmedian(err_out)
    # Depth through eq. 5 agrees (cm) on the leaves.
    z = depth_from_disparity(dep.disparity, pair["cm"].f, pair["tp"].baseline_cm)
    assert np.nanmedian(np.abs(z[leaf] - t.colour_depth[leaf])) < 1.5


def test_every_method_with_and_without_tof(pair, results):
    leaf = pair["t"].colour_leaf_id > 0
    for (m, tof), dep in results.items():
        e = np.abs(dep.disparity[leaf] - pair["d_true"][leaf])
        assert np.nanmedian(e) < 1.0, (m, tof, np.nanmedian(e))
        # Occlusion marking: some leaf-border pixels are marked, most leaf pixels are kept.
        assert 0.0 < dep.match.occluded[leaf].mean() < 0.5, (m, tof)
        assert np.isnan(dep.disparity[dep.match.occluded]).all()


PAPER_ENERGY = dict(data_term="abs", tof_reads_far=0.0, tof_reads_near=0.0)  # eq. 10, eqs. 14-15 as printed


@pytest.fixture(scope="module")
def paper_results(pair):
    """sgm on the paper's own energy (eq. 10 data term, no ToF error margins), with and without ToF."""
    return {tof: depth_image(pair["ref"], pair["partner"], pair["dist"], pair["cm"], pair["tm"],
                             pair["tp"].baseline_cm, Params(method="sgm", use_tof=tof, **PAPER_ENERGY))
            for tof in (True, False)}


def test_tof_range_beats_gc_on_the_quality_score(pair, paper_results):
    # Seed 000 Table 3: on the paper's energy, GC+ToF's sum of S over the labelled leaves beats
    # GC's (by >= 23 %). (The census default makes GC itself much better; see the next test.)
    lab = pair["t"].colour_leaf_id
    s_tof = total_score(paper_results[True].disparity, lab)
    s_gc = total_score(paper_results[False].disparity, lab)
    assert s_tof >= 1.23 * s_gc > 0, (s_tof, s_gc)


def test_default_tof_range_ranks_above_gc_on_the_quality_score_clean(pair, results):
    # The default method keeps the ranking on the clean test pair (+18 % on this one pair; the
    # bench's four clean pairs: +117 %, docs/processing.md).
    lab = pair["t"].colour_leaf_id
    s_tof = total_score(results[("sgm", True)].disparity, lab)
    s_gc = total_score(results[("sgm", False)].disparity, lab)
    assert s_tof > s_gc > 0, (s_tof, s_gc)


BENCH_PAIRS = ((1, 3), (2, 3), (2, 5), (3, 4))  # (rig, trigger), bench/stereo.py's simulated rows


@pytest.mark.slow  # ~12 s quiet (27 s at load 7): 4 renders, 8 matches; one pair's score is too noisy to rank on
def test_default_tof_range_beats_gc_on_the_quality_score_greenhouse():
    # Seed 000's claim (Table 3: GC+ToF's sum of S >= 1.23 x GC's) for the default method on the
    # greenhouse preset, summed over the bench's four pairs (+51 %). It holds because a missing ToF
    # return (too little light: the far wall at ~7 m) opens the patch to any depth (open_far_cm =
    # None) and the splat's 1-2 px gaps do not open patches: capped at z_far_cm = 260 cm with the
    # gaps it was +13 % here, the background beside the leaves stuck at d >= 21 px (truth ~8 px).
    tp = TrolleyParams()
    scene = Scene.generate(1, tp, n_plants=4, preset="greenhouse")
    shots = {i: render_trigger(scene, i, depthcam=False, rigs=[1, 2, 3]) for i in (3, 4, 5, 6)}
    total = {True: 0.0, False: 0.0}
    for rig, i in BENCH_PAIRS:
        name, cp = tp.rigs[rig].name, tp.rigs[rig].camera
        a, b = shots[i].rigs[name], shots[i + 1].rigs[name]
        for tof in total:
            dep = depth_image(a.colour, b.colour, a.tof_distance, ColourModel(cp.f), cp.tof_model(), tp.baseline_cm,
                              Params(use_tof=tof))
            total[tof] += total_score(dep.disparity, shots[i].truth.rigs[name].colour_leaf_id)
    assert total[True] >= 1.23 * total[False] > 0, total


def test_open_patch_sees_any_depth_or_its_cap(pair):
    # A patch holding a colour pixel without a ToF depth: d_min = 0 (any depth, the default), or the
    # disparity of open_far_cm when that caps it; patches of measured pixels only are unchanged.
    tp, cm, tm, dist = pair["tp"], pair["cm"], pair["tm"], pair["dist"]
    p = Params()
    far, capped, closed = (range_for(dist, cm, tm, tp.baseline_cm, p.model_copy(update=u))
                           for u in ({}, {"open_far_cm": 260.0}, {"open_missing": False}))
    opened = far.valid & (far.d_min < closed.d_min)
    assert 0.05 < opened.mean() < 0.5
    assert np.all(far.d_min[opened] == 0)
    d_cap = (1 - p.tof_reads_near) * tp.baseline_cm * cm.f / 260.0 - p.k
    np.testing.assert_allclose(capped.d_min[opened], np.minimum(d_cap, closed.d_min[opened]), rtol=1e-5)
    rest = far.valid & ~opened
    np.testing.assert_array_equal(far.d_min[rest], closed.d_min[rest])
    np.testing.assert_array_equal(far.d_max[far.valid], closed.d_max[far.valid])


def test_default_data_term_is_more_accurate_on_leaves_than_eq10(pair, results, paper_results):
    # Why census + margins is the default: with the ToF range, the leaves' disparity error is
    # lower than with the paper's eq. 10 on the same pair (and GC is improved as well).
    leaf = pair["t"].colour_leaf_id > 0
    d_true = pair["d_true"]

    def err(dep):
        return float(np.nanmedian(np.abs(dep.disparity[leaf] - d_true[leaf])))

    assert err(results[("sgm", True)]) < err(paper_results[True]), (err(results[("sgm", True)]),
                                                                    err(paper_results[True]))
    assert err(results[("sgm", False)]) < err(paper_results[False])


def test_stereo_backward_pair_matches_forward(pair):
    # Reference = later image, partner = earlier one (negative baseline): the same disparities.
    tp, cm, tm, name = pair["tp"], pair["cm"], pair["tm"], pair["name"]
    r1 = pair["r1"]
    dep = depth_image(r1.rigs[name].colour, pair["ref"], r1.rigs[name].tof_distance, cm, tm, -tp.baseline_cm)
    t1 = r1.truth.rigs[name]
    leaf = t1.colour_leaf_id > 0
    d_true = tp.baseline_cm * cm.f / t1.colour_depth[leaf]
    assert np.nanmedian(np.abs(dep.disparity[leaf] - d_true)) < 1.0
