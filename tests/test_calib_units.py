"""Pieces of the calibration: LDA, eq. 6 fit, matching, captures and calibration file round trips."""

import json

import numpy as np
import pytest

from calibration.board import BoardGeometry, parse_z_range
from calibration.calib import Calibration, FitPoints, Provenance, RigCalibration, load_calibration, parse_calibration
from calibration.captures import CaptureWriter, load_captures
from calibration.detect import Blob, FisherLDA, match_shots
from calibration.errors import CalibrationError
from calibration.solve import fit_depth_line, fit_focal


def test_fisher_lda_separates_and_scores_class_means_0_and_1():
    rng = np.random.default_rng(0)
    cov = [[1.0, 0.9], [0.9, 1.0]]  # correlated: the Fisher direction is not the mean difference
    x0 = rng.multivariate_normal([0, 0], cov, 4000)
    x1 = rng.multivariate_normal([1.0, 0.0], cov, 4000)
    lda = FisherLDA.fit(x0, x1)
    assert abs(lda.score(x0.mean(0)) - 0) < 1e-6 and abs(lda.score(x1.mean(0)) - 1) < 1e-6  # float32 scores
    err = (np.mean(lda.score(x0) > 0.5) + np.mean(lda.score(x1) < 0.5)) / 2
    # Bayes error for this pair: Phi(-Mahalanobis/2), Mahalanobis^2 = 1/(1-0.81)
    from math import erf, sqrt

    bayes = 0.5 * (1 + erf(-sqrt(1 / 0.19) / 2 / sqrt(2)))
    assert err < bayes + 0.02
    with pytest.raises(CalibrationError):
        FisherLDA.fit(x0[:3], x1)


def test_fit_focal_is_eq6_least_squares_and_rejects_outliers():
    rng = np.random.default_rng(1)
    s, f = 5.0, 1137.0
    z = rng.uniform(40, 135, 300)
    d = s * f / z + rng.normal(0, 0.05, 300)
    f_hat, use = fit_focal(d, z, s, floor_px=0.05)
    a = (s / z)[:, None]
    f_ls = np.linalg.lstsq(a, d, rcond=None)[0][0]  # argmin ||d - s f / Z||^2
    assert use.all() and abs(f_hat - f_ls) < 1e-6 * f
    d_bad = d.copy()
    d_bad[:15] += 12.0  # mismatched squares
    f_rob, use = fit_focal(d_bad, z, s, floor_px=0.05)
    assert not use[:15].any() and abs(f_rob / f - 1) < 1e-3


def test_fit_depth_line():
    zp = np.linspace(38, 134, 30)
    Z = 1.02 * zp + 1.7
    Z[4] += 9
    g, o, use = fit_depth_line(zp, Z)
    assert abs(g - 1.02) < 1e-6 and abs(o - 1.7) < 1e-4 and not use[4]


def test_match_shots_uses_square_size_not_f():
    # two f values give different d; both are matched with no prior f
    for f in (900.0, 1300.0):
        z, s, side, pitch = 80.0, 5.0, 6.0, 14.0
        px = f / z
        b0 = [Blob("front", 300 + k * pitch * px, 200, (side * px) ** 2) for k in range(6)]
        b1 = [Blob("front", b.x - s * px + 0.1, 200.2, b.area) for b in b0]
        pairs = match_shots(b0, b1, s, {"front": side}, pitch)
        assert len(pairs) == 6 and all(abs(a.x - b.x - s * px) < 0.2 for a, b in pairs)


def test_parse_z_range():
    assert parse_z_range("40:120:5") == [40 + 5 * i for i in range(17)]
    assert parse_z_range("50,60") == [50, 60]
    with pytest.raises(ValueError):
        parse_z_range("120:40:5")


def test_captures_round_trip(tmp_path):
    w = CaptureWriter(tmp_path / "C", BoardGeometry(), 5.0, "sim", planned_z_cm=[50.0])
    rng = np.random.default_rng(0)
    shots = [(rng.integers(0, 255, (480, 1280, 3), dtype=np.uint8), rng.random((50, 64)).astype(np.float32),
              rng.random((50, 64)).astype(np.float32)) for _ in range(2)]
    w.add_position("rig2", 50.0, shots)
    cs = load_captures(tmp_path / "C" / "captures.json")
    pos = cs.positions("rig2")[0]
    for i in range(2):
        c, d, a = cs.load_shot("rig2", pos, i)
        assert np.array_equal(c, shots[i][0]) and np.array_equal(d, shots[i][1]) and np.array_equal(a, shots[i][2])


def _cal():
    r = RigCalibration(name="rig0", f=1100.0, f_tof=88.0, x0_cm=2.0, y0_cm=-3.0, tof_gain=1.0, tof_offset_cm=1.5,
                       rms_px=0.02, rms_tof_px=0.08, rms_xy_cm=0.1, rms_depth_cm=0.02, n_positions=17,
                       points=FitPoints(colour=[(40.0, 137.5, 1)]))
    return Calibration(provenance=Provenance(captures=["x"], baseline_cm=5.0, board=BoardGeometry()),
                       rigs={"rig0": r})


def test_calibration_json_round_trip_and_models(tmp_path):
    p = _cal().save(tmp_path / "c.json")
    cal = load_calibration(p)
    assert cal == _cal().model_copy(update={"provenance": cal.provenance})
    assert cal.rig("rig0").colour_model().f == 1100.0
    tm = cal.rig("rig0").tof_model()
    assert (tm.f, tm.x0_cm, tm.y0_cm, tm.gain, tm.offset_cm) == (88.0, 2.0, -3.0, 1.0, 1.5)
    with pytest.raises(CalibrationError, match="no rig 'rig7'"):
        cal.rig("rig7")


@pytest.mark.parametrize("mutate,msg", [
    (lambda d: d.update(format_version=2), "format_version 2"),
    (lambda d: d["rigs"]["rig0"].update(f=-1), "rigs.rig0.f"),
    (lambda d: d.pop("provenance"), "provenance"),
])
def test_calibration_file_errors_name_the_field(mutate, msg):
    d = json.loads(_cal().to_json())
    mutate(d)
    with pytest.raises(CalibrationError, match=msg):
        parse_calibration(json.dumps(d), "c.json")


def test_manifest_paths_must_stay_inside_the_capture(tmp_path):
    w = CaptureWriter(tmp_path / "C", BoardGeometry(), 5.0, "sim")
    z = np.zeros((50, 64), np.float32)
    w.add_position("rig0", 60.0, [(np.zeros((480, 1280, 3), np.uint8), z, z)] * 2)
    man = json.loads((tmp_path / "C" / "captures.json").read_text())
    man["rigs"]["rig0"][0]["shots"][0]["colour"] = "../../etc/passwd"
    (tmp_path / "C" / "captures.json").write_text(json.dumps(man))
    with pytest.raises(CalibrationError, match="inside the capture directory"):
        load_captures(tmp_path / "C")


from hypothesis import given, settings, strategies as st  # noqa: E402

_json = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=8),
                     lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
                     max_leaves=20)


@settings(max_examples=60, deadline=None)
@given(doc=st.fixed_dictionaries({"format": st.just("rigd-board-captures"), "format_version": st.just(1)},
                                 optional={"created_utc": _json, "source": _json, "baseline_cm": _json,
                                           "board": _json, "planned_z_cm": _json, "rigs": _json}),
       raw=st.binary(max_size=64))
def test_any_broken_manifest_is_a_calibration_error(tmp_path_factory, doc, raw):
    d = tmp_path_factory.mktemp("fuzz")
    for text in (json.dumps(doc).encode(), raw):
        (d / "captures.json").write_bytes(text)
        with pytest.raises(CalibrationError, match="captures.json|capture"):
            load_captures(d)
