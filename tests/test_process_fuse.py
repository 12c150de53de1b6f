"""Issue 11: eq. 20 LOESS surface, robust quadric, leaves across views, plants (pure, fast)."""

import numpy as np
import pytest

from calibration.models import ColourModel
from processing.fuse import link, physical_leaves, place, row_results
from processing.measure.area import leaf_surface
from processing.measure.loess import SPANS, _model, loess_eq20, loess_fit, loess_predict, terrace_score
from processing.measure.quadric import eval_quadric, fit_quadric
from processing.params import Params
from processing.plants import UNKNOWN_PREFIX, assign_plants, label_positions, place_backfilled


def _grid(nx=60, ny=40):
    yy, xx = np.mgrid[0:ny, 0:nx]
    return xx.ravel().astype(float), yy.ravel().astype(float)


def test_loess_recovers_a_known_plane_and_paraboloid():
    # Guards scikit-misc's predictor layout: an (n, 2) C array would be read column-major.
    x, y = _grid()
    plane = 80 + 0.05 * x - 0.02 * y
    assert np.abs(loess_fit(x, y, plane, 0.1) - plane).max() < 1e-6
    bowl = 80 + 0.002 * (x - 30) ** 2 + 0.003 * (y - 20) ** 2
    # A linear local fit on a curved surface: small bias only (a wrong layout is off by cm).
    assert np.abs(loess_fit(x, y, bowl, 0.05) - bowl).mean() < 0.05


def test_eq20_grows_the_span_on_terraces_and_stops_on_smooth_noise():
    x, y = _grid(80, 60)
    true = 80 + 0.03 * x + 0.01 * y
    terrace = np.round(true / 1.0) * 1.0  # 1 cm depth steps: the 'rice terrace'
    assert terrace_score(np.zeros(100), 0.2) == 1.0  # all residuals in the 0 bin
    fit_t, span_t = loess_eq20(x, y, terrace)
    assert span_t > SPANS[0]
    assert terrace_score(terrace - fit_t, 0.2) < 0.1 or span_t == SPANS[-1]
    noisy = true + np.random.default_rng(0).normal(0, 0.5, true.size)
    _, span_n = loess_eq20(x, y, noisy)
    assert span_n == SPANS[0]  # no peak at 0: eq. 20 holds at once


def test_loess_predicts_other_points_with_the_same_layout():
    # The span search fits a subsample and predicts the rest: predict's predictors need the same
    # layout rule as the fit's (a C-ordered (n, 2) array would be read column-major there too).
    x, y = _grid(80, 60)
    bowl = 80 + 0.002 * (x - 40) ** 2 + 0.003 * (y - 30) ** 2 + 0.05 * x
    sub = (x % 2 == 0) & (y % 2 == 0)
    lo = _model(x[sub], y[sub], bowl[sub], 0.05)
    got = loess_predict(lo, x, y, (x[sub].min(), x[sub].max(), y[sub].min(), y[sub].max()))
    inside = np.isfinite(got)
    assert inside.mean() > 0.95 and not inside[(x == 79) | (y == 59)].any()  # no extrapolation
    assert np.abs(got[inside] - bowl[inside]).mean() < 0.05


def test_eq20_keeps_the_least_smoothing_on_depth_without_terraces():
    # Exact (unquantised) depth: every residual of a small span is in the 0 bin, so eq. 20 alone
    # would grow beta to the largest span and flatten the curved leaf; there are no terraces.
    x, y = _grid(80, 60)
    bowl = 80 + 0.001 * (x - 40) ** 2 + 0.001 * (y - 30) ** 2
    assert all(terrace_score(bowl - loess_fit(x, y, bowl, s), 0.2) >= 0.1 for s in SPANS[:-1])
    _, span = loess_eq20(x, y, bowl)
    assert span == SPANS[0]
    _, span_t = loess_eq20(x, y, np.round(bowl / 1.0) * 1.0)  # the same leaf with 1 cm terraces
    assert span_t > SPANS[0]


def test_mesh_measures_a_slanted_leaf_to_its_outline():
    # Exact depth on a plane tilted 40 degrees: the outline's pixels carry the slope too (corners
    # at the mean of the leaf pixels' depths only made the outline ring flat: area too small).
    cm, z, mask, true = _tilted_leaf()
    assert leaf_surface(z, mask, cm, surface="raw")["area_cm2"] == pytest.approx(true, rel=1e-3)


def test_robust_quadric_ignores_a_patch_matched_to_the_background():
    x, y = _grid()
    z = 70 + 0.001 * (x - 30) ** 2 + 0.02 * y
    bad = (x > 40) & (y > 25)
    zb = np.where(bad, 250.0, z)
    model, inl = fit_quadric(x, y, zb)
    assert not inl[bad].any() and inl[~bad].mean() > 0.99
    assert np.abs(eval_quadric(model, x, y) - z).max() < 1e-6


def _tilted_leaf(step_cm=None, patch=False):
    """A 200 x 150 px rectangle on a plane tilted 40 degrees about the vertical axis, at ~80 cm."""
    cm = ColourModel(1100.0)
    h, w = 480, 1280
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    t = np.tan(np.radians(40))
    # Plane Z = 80 + t X with X = (x - xm) Z / f  ->  Z = 80 / (1 - t (x - xm) / f)
    z = 80.0 / (1 - t * (xx - cm.xm) / cm.f)
    mask = (xx >= 500) & (xx < 700) & (yy >= 150) & (yy < 300)
    # True area: the pixel-corner quad outline back-projected onto the plane.
    xs0, xs1 = 499.5, 699.5
    z0, z1 = (80.0 / (1 - t * (xs - cm.xm) / cm.f) for xs in (xs0, xs1))
    X0, X1 = ((xs - cm.xm) * zc / cm.f for xs, zc in ((xs0, z0), (xs1, z1)))
    width = np.hypot(X1 - X0, z1 - z0)
    # Height varies with Z along the leaf: integrate 150 px * Z / f over the width.
    s = np.linspace(0, 1, 2001)
    zz = z0 + s * (z1 - z0)
    true = float(np.trapezoid(150 * zz / cm.f, s) * width)
    if step_cm:
        z = np.round(z / step_cm) * step_cm
    if patch:
        z = z.copy()
        z[200:240, 520:560] = 250.0
    return cm, z.astype(np.float32), mask, true


@pytest.mark.parametrize("surface", ["loess", "local-linear"])
def test_smoothed_area_of_a_terraced_tilted_leaf_is_right_and_raw_is_worse(surface):
    cm, z, mask, true = _tilted_leaf(step_cm=1.2, patch=True)
    # local-linear at its default sigma 8 px leaves +3.3 % of ripple on these 12 px terraces; it met
    # 3 % only while the mesh flattened the outline's pixels (-0.5 %, now measured on the leaf's slope).
    out = leaf_surface(z, mask, cm, surface=surface, with_raw=True, sigma=12.0)
    assert out["area_cm2"] == pytest.approx(true, rel=0.03)
    assert abs(out["area_raw_cm2"] - true) > 5 * abs(out["area_cm2"] - true)
    if surface == "loess":
        assert out["span"] in SPANS


def _det(rig, trigger, cx, area, whole=True, facing=0.9, leaf=1):
    return dict(rig=rig, trigger=trigger, leaf=leaf, area_cm2=area, area_raw_cm2=area * 1.3, cx_cm=cx, cy_cm=-5.0,
                cz_cm=80.0, facing=facing, whole=whole, pixels=1000)


def test_leaves_are_linked_across_triggers_and_fused_from_whole_facing_views():
    pos = np.arange(10) * 5.0
    dets = []
    for t in range(6):
        # Leaf A at row x = 30 cm, leaf B at x = 45 cm; both move -5 cm per trigger in the camera frame.
        dets.append(_det("rig0", t, 30 - pos[t], 100.0 + t, whole=t < 5, leaf=1))
        dets.append(_det("rig0", t, 45 - pos[t], 60.0, facing=0.2 if t == 0 else 0.9, leaf=2))
    dets[2]["area_cm2"] = 300.0  # a bad view of A: the median is robust to it
    dets[2]["whole"] = False
    phys, tracks = physical_leaves(dets, pos, Params())
    assert len(phys) == 2
    assert tracks[0::2] == [tracks[0]] * 6 and tracks[1::2] == [tracks[1]] * 6
    a = next(p for p in phys if abs(p["x_cm"] - 30) < 1)
    b = next(p for p in phys if abs(p["x_cm"] - 45) < 1)
    assert a["n_views"] == 6 and a["n_used"] == 4  # trigger 1 partial, trigger 5 cut by the frame
    assert a["area_cm2"] == pytest.approx(np.median([100, 102, 103, 104]))
    assert b["n_used"] == 5 and b["area_cm2"] == 60.0 and b["spread"] == 0.0


def test_fusion_prefers_unhidden_views_showing_the_whole_leaf():
    pos = np.arange(10) * 5.0
    dets = [_det("rig0", t, 30 - pos[t], 100.0) for t in range(6)]
    for t, d in enumerate(dets):
        d["pixels"] = 4000
    dets[0].update(area_cm2=70.0, pixels=2800)  # a stem in front: fewer pixels, smaller area
    dets[1].update(area_cm2=75.0, pixels=3000)
    dets[2].update(area_cm2=60.0, occluded=0.4)  # partly behind a nearer leaf
    dets[3].update(area_cm2=104.0)
    (a,), _ = physical_leaves(dets, pos, Params())
    assert a["n_views"] == 6 and a["n_used"] == 3
    assert a["area_cm2"] == pytest.approx(100.0)


def test_a_view_that_bled_into_the_background_does_not_set_the_fullest_bar():
    # The detector's mask of one view ran into the background: more pixels and a larger area, but
    # most of the added pixels have no depth on the leaf's surface (low depth_share).
    pos = np.arange(10) * 5.0
    dets = [_det("rig0", t, 30 - pos[t], 100.0 + t) for t in range(5)]
    for d in dets:
        d.update(pixels=4000, depth_share=0.7)
    dets[2].update(area_cm2=250.0, pixels=7000, depth_share=0.3)
    (a,), _ = physical_leaves(dets, pos, Params())
    assert a["n_used"] == 4 and a["area_cm2"] < 105.0


def test_other_rigs_and_far_detections_are_not_linked():
    pos = np.arange(4) * 5.0
    dets = [_det("rig0", 0, 10.0, 50), _det("rig1", 0, 10.0, 50), _det("rig0", 1, 10.0 - 5 + 6, 50)]
    assert len(set(link(place(dets, pos), Params()))) == 3


def test_plants_by_label_position_unknown_marked_and_no_guessing():
    pos = np.arange(40) * 5.0
    plants = [dict(plant_id="P01", first_trigger=0), dict(plant_id="unknown-1", first_trigger=8),
              dict(plant_id="P03", first_trigger=16)]
    xs = label_positions(plants, pos, half_view_cm=45.0, step_cm=5.0)
    assert xs[1] == pytest.approx(40 + 42.5) and xs[2] == pytest.approx(80 + 42.5)
    assert xs[0] == pytest.approx(xs[1] - 40)  # back-filled first plant: one spacing before
    leaves = [dict(x_cm=x, y_cm=-50.0, area_cm2=10.0) for x in (40.0, 50.0, 85.0, 130.0)]
    out, rows = assign_plants(leaves, plants, xs)
    assert [lf["plant_id"] for lf in out] == ["P01", "P01", "unknown-1", "P03"]
    by = {r["plant_id"]: r for r in rows}
    assert by["unknown-1"]["known"] is False and by["P01"]["known"] is True
    assert by["P01"]["n_leaves"] == 2 and by["P01"]["total_area_cm2"] == 20.0
    assert by["P01"]["mean_height_cm"] == 50.0
    out, rows = assign_plants(leaves, [], [])
    assert {lf["plant_id"] for lf in out} == {""} and rows[0]["known"] is False and rows[0]["n_leaves"] == 4


def test_unknown_prefix_is_the_daemons():
    from rigd.plants import UNKNOWN_PREFIX as daemon_rule

    assert UNKNOWN_PREFIX == daemon_rule


def test_row_results_ties_detections_to_physical_leaves_and_plants():
    pos = np.arange(10) * 5.0
    dets = [_det("rig0", t, 30 - pos[t], 80.0) for t in range(4)]
    placed, phys, plants = row_results(dets, pos, [dict(plant_id="P01", first_trigger=0)], 45.0)
    assert {d["physical"] for d in placed} == {0} and phys[0]["plant_id"] == "P01"
    assert plants[0]["n_leaves"] == 1 and plants[0]["total_area_cm2"] == 80.0


def test_back_filled_first_plant_with_one_other_label_uses_the_nominal_spacing():
    pos = np.arange(20) * 5.0
    plants = [dict(plant_id="P01", first_trigger=0), dict(plant_id="P02", first_trigger=4)]
    xs = label_positions(plants, pos, half_view_cm=45.0, step_cm=5.0, spacing_cm=40.0)
    assert xs == [pytest.approx(20 + 42.5 - 40), pytest.approx(20 + 42.5)]


def test_back_filled_plant_moves_to_the_middle_of_its_leaves():
    plants = [dict(plant_id="P01", first_trigger=0), dict(plant_id="P02", first_trigger=4)]
    leaves = [dict(x_cm=x, area_cm2=50.0) for x in (2.0, 8.0, 10.0, 12.0, 18.0, 33.0, 38.0, 43.0)]
    xs = place_backfilled(leaves, plants, [-2.0, 38.0], start=0, spacing_cm=40.0)
    assert xs[1] == 38.0 and xs[0] == pytest.approx(10.0, abs=2.0)
    # A plant with a label reading of its own stays where the reading puts it.
    assert place_backfilled(leaves, [dict(plants[0], first_trigger=1), plants[1]], [-2.0, 38.0], 0, 40.0) == [-2.0, 38.0]


def test_leaf_ends_are_the_long_axis_ends_higher_first():
    from processing.fuse.ends import leaf_ends

    cm = ColourModel(800.0)
    h, w = 480, 640
    yy, xx = np.mgrid[0:h, 0:w]
    # A blade hanging down to the right: long axis from (200, 150) to (360, 270) px.
    a, b = np.array([200.0, 150.0]), np.array([360.0, 270.0])
    c, ax = (a + b) / 2, (b - a) / np.linalg.norm(b - a)
    s = (xx - c[0]) * ax[0] + (yy - c[1]) * ax[1]
    t = -(xx - c[0]) * ax[1] + (yy - c[1]) * ax[0]
    labels = np.where((s / 100.0) ** 2 + (t / 40.0) ** 2 <= 1, 3, 0)
    row = leaf_ends(labels, [dict(leaf=3, cz_cm=80.0, x0=0, y0=0, x1=w, y1=h)], cm)[0]
    top, bottom = cm.backproject(a[0], a[1], 80.0), cm.backproject(b[0], b[1], 80.0)
    # The ends are the outermost 5 % of the pixels: inside the outline by a few pixels (0.1 cm each).
    assert row["top_x_cm"] == pytest.approx(top[0], abs=1.0) and row["top_y_cm"] == pytest.approx(top[1], abs=1.0)
    assert row["bottom_x_cm"] == pytest.approx(bottom[0], abs=1.0)
    assert row["bottom_y_cm"] == pytest.approx(bottom[1], abs=1.0)
    assert np.isnan(leaf_ends(labels, [dict(leaf=3, cz_cm=np.nan)], cm)[0]["top_x_cm"])


def test_a_leaf_goes_to_the_plant_its_higher_end_is_nearest():
    plants = [dict(plant_id="P01", first_trigger=1), dict(plant_id="P02", first_trigger=5)]
    xs = [0.0, 20.0]
    hanging = dict(x_cm=12.0, y_cm=-50.0, area_cm2=50.0, top_x_cm=5.0, bottom_x_cm=19.0)  # from P01 towards P02
    no_ends = dict(x_cm=12.0, y_cm=-50.0, area_cm2=50.0)  # an older table: by its centroid
    pointing_up = dict(x_cm=8.0, y_cm=-50.0, area_cm2=50.0, top_x_cm=14.0, bottom_x_cm=1.0)
    out, _ = assign_plants([hanging, no_ends, pointing_up], plants, xs, lower_cm=10.0)
    assert [lf["plant_id"] for lf in out] == ["P01", "P02", "P02"]
    # The lower end counts when it is more than lower_cm nearer than the higher one.
    out, _ = assign_plants([pointing_up], plants, xs, lower_cm=4.0)
    assert out[0]["plant_id"] == "P01"


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_higher_end_assigns_more_simulated_leaf_area_to_its_own_plant_than_the_centroid(seed):
    """Truth geometry of a dense simulated row (greenhouse preset: plants ~25 cm apart, leaves
    reaching past the neighbour's stem): the ends of each leaf's long axis, as the image gives
    them (world y grows downwards like image rows), put more leaf area on the right plant."""
    from processing.fuse.ends import mask_ends
    from rigd.sim.params import TrolleyParams
    from rigd.sim.presets import make_scene

    scene = make_scene(seed, "greenhouse", TrolleyParams(), n_plants=3)
    xs = [pl.x_cm for pl in scene.plants]
    plants = [dict(plant_id=str(pl.index)) for pl in scene.plants]
    leaves = []
    for lf in scene.leaves:
        v = lf.mesh.vertices
        (tx, _), (bx, _) = mask_ends(v[:, 1], v[:, 0])
        leaves.append(dict(x_cm=float(v[:, 0].mean()), y_cm=0.0, area_cm2=lf.area_cm2, top_x_cm=tx, bottom_x_cm=bx,
                           truth=str(lf.plant_index)))
    by_ends, _ = assign_plants(leaves, plants, xs)
    by_centroid, _ = assign_plants([{k: v for k, v in lf.items() if "_x_" not in k} for lf in leaves], plants, xs)

    def own(out):
        return sum(lf["area_cm2"] for lf in out if lf["plant_id"] == lf["truth"]) / sum(lf["area_cm2"] for lf in out)

    assert own(by_ends) >= own(by_centroid) + 0.03, (own(by_ends), own(by_centroid))
