"""rigd.qr decoder against seeded synthetic pot labels with exact corner truth."""

import cv2
import numpy as np
import pytest

from rigd.qr import decode_plain, order_corners, pot_band
from tests.qr_unloaded import decode, decode_report
from rigd.qr.synth import LabelScene, qr_modules, random_pair, render, render_many
from rigd.qr.text import bytes_to_text


def _found(codes, text):
    return [c for c in codes if c.text == text]


def _corner_error(code, truth):
    return float(np.abs(np.asarray(code.corners) - order_corners(truth)).max())


def test_at_least_99_percent_of_simulated_pot_labels_decode_and_beat_pyzbar():
    """200 labels at 55-120 cm, two per frame (one pot leaving the view, the next entering)."""
    rng = np.random.default_rng(20261213)
    n, ours, plain, worst = 0, 0, 0, 0.0
    for i in range(100):
        scenes = random_pair(rng, (f"R12-P{2 * i:04d}", f"R12-P{2 * i + 1:04d}"))
        frame, corners = render_many(scenes)
        codes = decode(frame, roi=pot_band(frame.shape))
        plain_codes = decode_plain(frame)
        for scene, truth in zip(scenes, corners):
            n += 1
            hits = _found(codes, scene.text)
            ours += bool(hits)
            plain += bool(_found(plain_codes, scene.text))
            if hits:
                worst = max(worst, _corner_error(hits[0], truth))
        assert all(c.text in {s.text for s in scenes} for c in codes), "decoded a text that is not there"
    assert n == 200
    assert ours / n >= 0.99, f"decoded {ours}/{n}"
    assert ours >= plain
    assert worst < 4.0, f"corner error up to {worst:.1f} px"


def test_beats_plain_pyzbar_on_hard_labels():
    """Far (95-120 cm: ~2 px per module), strong flash glare, more blur."""
    rng = np.random.default_rng(7)
    ours = plain = 0
    for i in range(12):
        scenes = random_pair(rng, (f"R12-P{2 * i:04d}", f"R12-P{2 * i + 1:04d}"), hard=True)
        frame, _ = render_many(scenes)
        codes, plain_codes = decode(frame, roi=pot_band(frame.shape), budget_ms=150), decode_plain(frame)
        ours += sum(bool(_found(codes, s.text)) for s in scenes)
        plain += sum(bool(_found(plain_codes, s.text)) for s in scenes)
    assert ours > plain, (ours, plain)
    assert ours >= plain + 6, (ours, plain)  # a real margin, not one lucky label


@pytest.mark.parametrize("kind", ["small", "glare", "blur"])
def test_each_hard_condition_alone_where_plain_pyzbar_fails(kind):
    base = dict(text="R12-P0007", distance_cm=80.0, yaw_deg=12.0, pitch_deg=-8.0, roll_deg=5.0, seed=3)
    scene = {
        "small": LabelScene(**{**base, "distance_cm": 118.0, "defocus_px": 0.6}),
        "glare": LabelScene(**base, glare=110.0, glare_radius=0.3, glare_at=(0.45, 0.55)),
        "blur": LabelScene(**base, defocus_px=1.3, motion_px=2.0),
    }[kind]
    frame, corners = render(scene)
    assert not _found(decode_plain(frame), scene.text), "scene too easy to show anything"
    hits = _found(decode(frame), scene.text)
    assert hits and _corner_error(hits[0], corners) < 4.0


def _big_code(text, module_px=8, invert=False):
    m = qr_modules(text)
    img = np.where(np.kron(m, np.ones((module_px, module_px), np.uint8)) > 0, 20, 235).astype(np.uint8)
    img = cv2.copyMakeBorder(img, 60, 60, 60, 60, cv2.BORDER_CONSTANT, value=235)
    side = m.shape[0] * module_px
    truth = np.array([[60, 60], [60 + side, 60], [60 + side, 60 + side], [60, 60 + side]], float)
    return (255 - img if invert else img), truth


def test_inverted_polarity_decodes_where_plain_pyzbar_does_not():
    img, truth = _big_code("P-INV-01", invert=True)
    assert not _found(decode_plain(img), "P-INV-01")
    hits = _found(decode(img), "P-INV-01")
    assert hits and _corner_error(hits[0], truth) < 3.0


def test_roi_limits_the_search_and_corners_stay_in_image_coordinates():
    img, truth = _big_code("P-ROI-01")
    canvas = np.full((480, 1280), 235, np.uint8)
    canvas[150 : 150 + img.shape[0], 700 : 700 + img.shape[1]] = img
    truth = truth + [700, 150]
    assert decode(canvas, roi=(0, 0, 600, 480)) == []
    hits = _found(decode(canvas, roi=(600, 100, 680, 380)), "P-ROI-01")
    assert hits and _corner_error(hits[0], truth) < 3.0
    with pytest.raises(ValueError, match="outside"):
        decode(canvas, roi=(2000, 0, 10, 10))


def test_damaged_label_is_reported_as_detected_but_unread():
    img, truth = _big_code("P-DAMAGED-01", module_px=10)
    rng = np.random.default_rng(1)
    (x0, y0), (x1, y1) = truth[0].astype(int), truth[2].astype(int)
    # Scramble everything but the three finder patterns (7 modules + separator each).
    keep = 8 * 10
    noise = rng.integers(0, 2, size=(y1 - y0, x1 - x0)).astype(np.uint8)
    noise = np.kron(noise[::10, ::10], np.ones((10, 10), np.uint8))[: y1 - y0, : x1 - x0] * 215 + 20
    region = img[y0:y1, x0:x1]
    mask = np.ones_like(region, bool)
    mask[:keep, :keep] = mask[:keep, -keep:] = mask[-keep:, :keep] = False
    region[mask] = noise[mask]
    rep = decode_report(img, budget_ms=300)
    assert rep.codes == []
    assert rep.detected_but_unread
    centre = np.mean(rep.unread[0], axis=0)
    assert np.abs(centre - truth.mean(axis=0)).max() < 15


def test_no_label_means_no_codes_and_no_unread():
    rng = np.random.default_rng(5)
    leaves = cv2.GaussianBlur(rng.integers(0, 255, (480, 1280, 3)).astype(np.uint8), (0, 0), 4)
    rep = decode_report(leaves, budget_ms=60)
    assert rep.codes == [] and rep.unread == []


def test_budget_zero_runs_only_the_plain_pass():
    frame, _ = render(LabelScene(text="R12-P0001", distance_cm=118.0, glare=200.0, defocus_px=1.0, seed=2))
    rep = decode_report(frame, budget_ms=0)
    assert rep.attempts == 1 and rep.out_of_time


def test_the_wall_clock_cap_stops_a_large_cpu_budget():
    """On a loaded trolley PC the wall cap ends the search even when CPU budget is left."""
    from rigd.qr import decode_report as capped

    frame, _ = render(LabelScene(text="R12-P0001", distance_cm=118.0, glare=200.0, defocus_px=1.0, seed=2))
    rep = capped(frame, budget_ms=10_000, max_wall_ms=0)
    assert rep.attempts == 1 and rep.out_of_time


def test_bad_images_raise_value_error():
    with pytest.raises(ValueError, match="shape"):
        decode(np.zeros((4, 4, 3, 2), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        decode(np.zeros((0, 5), np.uint8))


def test_payload_bytes_to_text():
    assert bytes_to_text("R12-P0001".encode()) == "R12-P0001"
    assert bytes_to_text("測試".encode("utf-8")) == "測試"
    assert bytes_to_text("ﾃﾞｻﾞｲﾝ".encode("shift_jis")) == "ﾃﾞｻﾞｲﾝ"
    assert bytes_to_text(b"\xff\xfe\xfd") == "\xff\xfe\xfd"


def test_order_corners_is_clockwise_from_top_left_whatever_the_input_order():
    sq = np.array([[10, 10], [50, 12], [48, 52], [8, 50]], float)
    for k in range(4):
        assert np.array_equal(order_corners(np.roll(sq, k, axis=0)), sq)
        assert np.array_equal(order_corners(np.roll(sq[::-1], k, axis=0)), sq)


def test_concurrent_decoders_in_worker_threads_agree_with_serial_results():
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(99)
    frames = [render_many(random_pair(rng, (f"T{i}A", f"T{i}B")))[0] for i in range(6)]
    serial = [sorted(c.text for c in decode(f, budget_ms=400)) for f in frames]
    with ThreadPoolExecutor(3) as pool:
        parallel = list(pool.map(lambda f: sorted(c.text for c in decode(f, budget_ms=400)), frames))
    assert parallel == serial
    assert sum(len(s) for s in serial) >= 10


def test_sixteen_bit_and_float_images_are_stretched_not_rejected():
    img, _ = _big_code("P-16BIT")
    assert _found(decode(img.astype(np.uint16) * 257), "P-16BIT")
    assert _found(decode(img.astype(np.float32) / 255.0), "P-16BIT")
