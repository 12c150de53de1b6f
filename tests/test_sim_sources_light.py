"""Fake-device sources agree with render_trigger; flash falls off with d^2; sunlight brightens the top."""

import numpy as np
import pytest

from rigd.sim.params import TrolleyParams
from rigd.sim.render import render_colour, render_trigger
from rigd.sim.scene import Scene
from rigd.sim.sources import SceneSources


def test_sources_serve_the_same_frames_as_render_trigger():
    scene = Scene.generate(4, n_plants=2)
    src = SceneSources(scene)
    r = render_trigger(scene, 5)
    assert np.array_equal(src.colour("rig1")(5), r.rigs["rig1"].colour)
    dist, amp = src.tof(3)(5)
    assert np.array_equal(dist, r.rigs["rig3"].tof_distance) and np.array_equal(amp, r.rigs["rig3"].tof_amplitude)
    rgb, levels = src.depthcam()(5)
    assert np.array_equal(rgb, r.depth_rgb) and np.array_equal(levels, r.depth_levels)
    assert not np.array_equal(src.colour(0)(5), src.colour(0)(6))  # the trolley moved


def _centre_green(Z, trolley):
    scene = Scene.empty(trolley)
    scene.add_square_leaf((0.0, -35.0, Z), 30.0)
    img, _ = render_colour(scene, 0, 0, noise=False)
    # pixel (640, 240) sees nearly the same world point (0.02 cm apart) at both Z: same texture value
    return float(img[240, 640, 1])


def test_flash_falls_off_with_distance_squared():
    t = TrolleyParams()
    ratio = _centre_green(80.0, t) / _centre_green(120.0, t)
    assert ratio == pytest.approx((120.0 / 80.0) ** 2, rel=0.03)


def test_background_dark_under_flash_and_sunlight_gradient():
    dark = Scene.empty(TrolleyParams())
    sunny = Scene.empty(TrolleyParams(sunlight=0.8))
    low_d, _ = render_colour(dark, 0, 0, noise=False)
    low_s, _ = render_colour(sunny, 0, 0, noise=False)
    top_s, _ = render_colour(sunny, 3, 0, noise=False)
    assert low_d.mean() < 6  # background at 2.5 m, flash only: nearly black
    assert low_s.mean() > low_d.mean()
    assert top_s.mean() > 2 * low_s.mean()  # sunlight brighter up high
