"""processing.stereo.match on a constructed pair with known disparities; the eq. 9 energy and
its optimisers; quality score eqs. 16-18; the tuning loop; bad input; the import rule."""

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from processing.depth.energy import cost_volume, edge_weights, energy
from processing.depth.quality import quality, total_score
from processing.errors import ProcessingError
from processing.params import Params, describe, load_params, save_params
from processing.stereo import _labels, match, match_detail, resolve_range
from processing.tune import Sample, tune

D_BG, D_FG = 4, 12
FG = (slice(20, 45), slice(50, 80))  # rows, columns of the foreground square in the left image


@pytest.fixture(scope="module")
def pair():
    """Textured background at disparity 4, a textured square at 12 in front of it."""
    rng = np.random.default_rng(3)
    H, W = 64, 128
    bg = rng.integers(20, 235, (H, W + 40, 3)).astype(np.uint8)
    fg = rng.integers(20, 235, (H, W + 40, 3)).astype(np.uint8)
    left = bg[:, :W].copy()
    left[FG] = fg[FG]
    right = np.empty_like(left)
    truth = np.full((H, W), float(D_BG), np.float32)
    truth[FG] = D_FG
    xs = np.arange(W)
    for y in range(H):
        in_fg = (FG[0].start <= y < FG[0].stop) & (xs + D_FG >= FG[1].start) & (xs + D_FG < FG[1].stop)
        right[y] = np.where(in_fg[:, None], fg[y, np.minimum(xs + D_FG, W + 39)], bg[y, xs + D_BG])
    # Left pixels whose partner is hidden behind the square in the right image (occluded).
    occ = np.zeros((H, W), bool)
    occ[FG[0], FG[1].start - (D_FG - D_BG):FG[1].start] = True
    return left, right, truth, occ


def test_known_disparities_and_occlusion_marked(pair):
    left, right, truth, occ = pair
    r = match_detail(left, right, 0, 20)
    ok = np.isfinite(r.disparity)
    inside = np.zeros_like(ok)
    inside[:, D_BG:] = True  # the left strip has no partner pixel in the right image
    vis = inside & ~occ
    assert np.mean(np.abs(r.disparity[vis & ok] - truth[vis & ok]) <= 0.5) > 0.97
    assert ok[vis].mean() > 0.93
    # Occluded pixels and the no-partner strip fail the left-right check: marked, not filled.
    assert r.occluded[occ].mean() > 0.8 and np.isnan(r.disparity[occ]).mean() > 0.8
    assert r.occluded[:, :D_BG].mean() > 0.8
    assert np.isfinite(r.raw).all()  # before marking every pixel has a disparity
    # Middlebury convention and channel order: BGR in gives the same answer.
    assert np.array_equal(match(left[..., ::-1], right[..., ::-1], 0, 20), r.disparity, equal_nan=True)


def test_marked_pixels_get_the_background_side_in_filled(pair):
    left, right, truth, occ = pair
    r = match_detail(left, right, 0, 20)
    # The mask stays (disparity NaN there); ``filled`` has a disparity at every pixel and
    # equals ``disparity`` wherever that has one.
    assert np.isfinite(r.filled).all() and np.isnan(r.disparity[r.occluded]).all()
    keep = np.isfinite(r.disparity)
    assert np.array_equal(r.filled[keep], r.disparity[keep])
    # Pixels hidden behind the square in the right view belong to the background (D_BG),
    # not to the square in front (D_FG); so does the no-partner strip without a ToF range.
    hidden = occ & r.occluded
    assert hidden.sum() > 100 and np.mean(np.abs(r.filled[hidden] - D_BG) <= 1) > 0.9
    assert not np.any(np.abs(r.filled[hidden] - D_FG) <= 3)
    assert np.mean(np.abs(r.filled[:, :D_BG] - D_BG) <= 1) > 0.8  # unmarked strip pixels keep their label
    assert np.array_equal(match(left, right, 0, 20, fill=True), r.filled)
    # In the strip no candidate has a partner pixel (eq. 10 is T_d for all): there the ToF
    # range's midpoint is the only measurement and is what ``filled`` takes.
    d_min, d_max = truth - 2, truth + 2
    d_min[:, :D_BG], d_max[:, :D_BG] = 5.0, 9.0
    rt = match_detail(left, right, d_min, d_max)
    assert rt.no_partner[:, :D_BG].all() and np.all(rt.filled[:, :D_BG] == 7.0)
    assert np.isnan(rt.disparity[:, :D_BG]).all()


def test_range_arrays_with_full_range_fallback(pair):
    left, right, truth, occ = pair
    d_min = np.full(truth.shape, np.nan, np.float32)
    d_max = d_min.copy()
    d_min[:, 64:], d_max[:, 64:] = truth[:, 64:] - 2, truth[:, 64:] + 2  # a 'ToF range' on the right half
    r = match_detail(left, right, d_min, d_max, params=dict(d_full_min=0, d_full_max=20))
    assert r.has_range[:, 64:].all() and not r.has_range[:, :64].any()
    assert r.full_range == (0, 20)
    vis = ~occ & ~r.occluded
    vis[:, :D_BG] = False
    assert np.mean(np.abs(r.disparity[vis] - truth[vis]) <= 0.5) > 0.97
    # Default full range = the widest range the arrays span.
    assert match_detail(left, right, d_min, d_max).full_range == (2, 14)


def test_optimisers_lower_the_eq9_energy(pair):
    left, right, _, _ = pair
    p = Params()
    lo, hi, _, _ = resolve_range(left.shape[:2], 0, 20, p)
    C = cost_volume(left, right, lo, hi, 0, 21, p.T_d)
    w = edge_weights(left, p.T_e, p.alpha_v, p.n_v)
    e_wta = energy(C, np.argmin(C, axis=2), w, p.T_k)
    e_sgm = match_detail(left, right, 0, 20, params=dict(icm_iters=0), want_energy=True).energy
    e_icm = match_detail(left, right, 0, 20, want_energy=True).energy
    assert e_icm <= e_sgm < e_wta
    # Eq. 9 by hand for one labelling: data + weighted truncated-linear differences.
    lab = np.zeros(left.shape[:2], np.int64)
    lab[:, 64:] = 9
    data = np.take_along_axis(C, lab[..., None], 2).sum() / 8
    smooth = (w["h"][:, 64] * min(9, p.T_k)).sum() / 8
    assert energy(C, lab, w, p.T_k) == pytest.approx(data + smooth)
    maxflow = pytest.importorskip("maxflow")  # the optional rigd[gc] extra (GPL)
    assert maxflow
    e_gc = match_detail(left, right, 0, 20, method="expansion", want_energy=True).energy
    assert e_gc <= e_icm + 1e-6


def test_quality_score_prefers_sharp_edges_and_smooth_surfaces(pair):
    _, _, truth, _ = pair
    labels = np.zeros(truth.shape, np.int32)
    labels[FG] = 1
    sharp = quality(truth, labels, min_px=50)[0]
    assert sharp.P_s == pytest.approx(0.0, abs=1e-6) and sharp.S_e > 0
    from scipy.ndimage import gaussian_filter

    blurred = total_score(gaussian_filter(truth, 3), labels)
    noisy = truth + np.random.default_rng(0).normal(0, 0.5, truth.shape).astype(np.float32)
    assert total_score(truth, labels) > blurred
    assert quality(noisy, labels, min_px=50)[0].P_s > sharp.P_s + 0.05


def test_tuning_loop_raises_the_score(pair, tmp_path):
    left, right, truth, _ = pair
    labels = np.zeros(truth.shape, np.int32)
    labels[FG] = 1
    s = Sample(depth=lambda p: match(left, right, 0, 20, params=p), labels=labels)
    start = Params(T_k=1, alpha_v=0.5)  # weak smoothing: a noisy surface
    best, best_s, hist = tune([s], start, grid={"T_k": [1, 6], "alpha_v": [0.5, 4.0]}, iterations=1)
    assert best_s >= hist[0]["score"] and best_s == max(h["score"] for h in hist)
    assert (best.T_k, best.alpha_v) != (1, 0.5)
    path = save_params(best, tmp_path / "tuned.json", comment="test")
    assert load_params(path) == best


def test_params_describe_every_parameter():
    rows = describe()
    assert {r["name"] for r in rows} == set(Params.model_fields)
    paper = {r["symbol"]: r["default"] for r in rows if r["symbol"]}
    assert {k: paper[k] for k in ("T_e", "T_d", "T_k", "alpha_v", "n_v", "r", "k")} == \
        dict(T_e=25, T_d=20, T_k=6, alpha_v=4, n_v=4, r=10, k=1)
    assert all("unit" in r and "eq" in r for r in rows)


@pytest.mark.parametrize("call, words", [
    (lambda L, R: match(L, R[:, :100], 0, 20), ["right is 100 x 64", "one size"]),
    (lambda L, R: match(L[..., 0], R, 0, 20), ["left", "(H, W, 3)"]),
    (lambda L, R: match(L, R, np.zeros((10, 10)), np.ones((10, 10))), ["d_min", "(10, 10)", "(64, 128)"]),
    (lambda L, R: match(L, R, 10, 5), ["d_min > d_max", "d_min=10 > d_max=5"]),
    (lambda L, R: match(L, R, np.full((64, 128), 3.2), np.full((64, 128), 3.7)), ["empty", "[3.2, 3.7]"]),
    (lambda L, R: match(L, R), ["no disparity range", "d_full_min"]),
    (lambda L, R: match(L, R, 0, 20, params={"T_x": 1}), ["unknown parameter 'T_x'"]),
    (lambda L, R: match(L, R, 0, 20, params={"T_k": 0}), ["T_k=0"]),
    (lambda L, R: match(L, R, 0, 20, method="sift"), ["method 'sift'"]),
])
def test_bad_input_names_the_value(pair, call, words):
    left, right, _, _ = pair
    with pytest.raises(ProcessingError) as ei:
        call(left, right)
    for w_ in words:
        assert w_ in str(ei.value), (w_, str(ei.value))


def test_cli_bad_params_file_exits_2(cli, tmp_path):
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps({"T_d": 20, "T_x": 3}))
    r = cli("process", str(tmp_path / "any.h5"), "-o", str(tmp_path / "r.h5"), "--params", str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "unknown parameter 'T_x'" in r.stderr
    bad.write_text("{not json")
    r = cli("process", str(tmp_path / "any.h5"), "-o", str(tmp_path / "r.h5"), "--params", str(bad))
    assert r.returncode == 2 and "not JSON" in r.stderr


FORBIDDEN = ("rigd.daemon", "rigd.sim", "rigd.cli", "rigd.demo", "drivers")


def test_processing_imports_only_calibration_and_the_session_reader():
    root = Path(__file__).resolve().parents[1] / "processing"
    seen = set()
    for f in root.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
            for n in names:
                seen.add(n)
                assert not n.startswith(FORBIDDEN), f"{f.name} imports {n}"
                if n.startswith("rigd"):
                    assert n.startswith("rigd.session.reader") or n == "rigd.session.errors", f"{f.name}: {n}"
    assert "calibration.models" in seen
