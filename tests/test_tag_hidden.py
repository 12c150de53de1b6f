"""A fake's trigger tag stays out of what people look at (preview contact sheet, leaf overlays),
while the stored frames keep it."""

from __future__ import annotations

import cv2
import numpy as np

from drivers import tagging
from drivers.colour.fake import pattern_frame


def test_hide_u8_paints_the_tag_over_with_the_row_below():
    img = pattern_frame(37, rig=3)
    assert tagging.decode_u8(img) == (37, 3)
    shown = tagging.hide_u8(img)
    rows, cols = tagging.tag_region(img)
    assert tagging.decode_u8(shown) is None
    assert np.array_equal(shown[rows, cols], np.broadcast_to(img[rows.stop, cols], shown[rows, cols].shape))
    mask = np.ones(img.shape[:2], bool)
    mask[rows, cols] = False
    assert np.array_equal(shown[mask], img[mask])  # nothing else touched
    assert tagging.decode_u8(img) == (37, 3)  # the frame itself keeps its tag


def test_hide_u8_leaves_an_untagged_image_alone():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (480, 1280, 3), dtype=np.uint8)
    assert tagging.hide_u8(img) is img


def test_overlay_shows_no_tag(tmp_path):
    from processing.overlay import write_overlay

    rgb = np.full((480, 1280, 3), 40, np.uint8)
    rgb[8:, :, 1] = 60  # a dark scene, as under the flash
    tagging.encode_u8(rgb, 5, 1)
    out = cv2.imread(str(write_overlay(tmp_path / "o.png", rgb, np.zeros((480, 1280), np.int32), [],
                                       shown=tagging.hide_u8)))
    rows, cols = tagging.tag_region(rgb)
    assert np.array_equal(out[rows, cols], np.broadcast_to(out[rows.stop, cols], out[rows, cols].shape))
    assert not (out[rows, cols] == 255).all(axis=-1).any()  # no white stripe


def test_preview_shows_no_tag(tmp_path, monkeypatch):
    import matplotlib.axes

    from rigd.demo.run import run_demo

    shown = []
    real = matplotlib.axes.Axes.imshow
    monkeypatch.setattr(matplotlib.axes.Axes, "imshow",
                        lambda self, X, *a, **k: shown.append(np.asarray(X)) or real(self, X, *a, **k))
    s = run_demo(tmp_path, triggers=2, depthcam=False, quiet=True, preview=False)
    from rigd.session.preview import contact_sheet

    contact_sheet(s.session, tmp_path / "p.png", triggers=2)
    colour = [x for x in shown if x.ndim == 3]
    assert len(colour) == 2 * 4
    rows, cols = tagging.tag_region(colour[0])
    from rigd.session import open_session

    with open_session(s.session) as r:
        stored = [r.rig(f"rig{k}").colour(i) for i in range(2) for k in range(4)]
    assert [tagging.decode_u8(x) for x in stored] == [(i, k) for i in range(2) for k in range(4)]
    for x, y in zip(colour, stored):
        # (a dark region can read as the tag of trigger 0 on rig 0: compare the pixels, not the decode)
        assert np.array_equal(x[rows, cols], np.broadcast_to(y[rows.stop, cols], x[rows, cols].shape))
        assert np.array_equal(x[rows.stop:], y[rows.stop:])
