"""Frame sources for the fake devices: ``source(index) -> frame`` callables over one scene.

The fakes' contracts (docs/ARCHITECTURE.md): colour ``source(index) -> RGB (480, 1280, 3)``,
ToF ``source(index) -> (distance, amplitude)`` float32 (50, 64), depth camera
``source(index) -> (rgb (960, 1280, 3), levels (235, 237))``. Each device renders
only its own stream; the index is the trigger number. Results are deterministic,
so a small per-source cache (repeated requests after a reconnect) is safe.

    scene = Scene.generate(1)
    src = SceneSources(scene)
    FakeO3D201(source=src.tof(0)); FakeColourCapture(source=src.colour(0)); FakeDepthCamBackend(source=src.depthcam())
"""

from __future__ import annotations

from functools import lru_cache

from rigd.sim.render import render_colour, render_depthcam, render_tof
from rigd.sim.scene import Scene


class SceneSources:
    def __init__(self, scene: Scene, noise: bool = True, cache: int = 8):
        self.scene = scene
        self.noise = noise
        self.cache = cache
        scene.soup, scene.texture, scene.noise_bank, scene.effects  # build the shared state once, before threads use it

    def _rig(self, rig: int | str) -> int:
        if isinstance(rig, str):
            return [r.name for r in self.scene.trolley.rigs].index(rig)
        return int(rig)

    def colour(self, rig: int | str):
        r = self._rig(rig)

        @lru_cache(maxsize=self.cache)
        def source(index: int):
            return render_colour(self.scene, r, int(index), self.noise)[0]

        return source

    def tof(self, rig: int | str):
        r = self._rig(rig)

        @lru_cache(maxsize=self.cache)
        def source(index: int):
            dist, amp, _ = render_tof(self.scene, r, int(index), self.noise)
            return dist, amp

        return source

    def depthcam(self):
        @lru_cache(maxsize=self.cache)
        def source(index: int):
            rgb, levels, _, _ = render_depthcam(self.scene, int(index), self.noise)
            return rgb, levels

        return source
