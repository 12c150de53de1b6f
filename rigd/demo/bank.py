"""Pre-rendered simulator frames that the fakes serve.

Rendering a trigger of four rigs takes most of a second, so the demo renders the
row once up front (with a progress bar) and the fakes serve from memory; a fake's
``source(index)`` returns the frames of scene trigger ``index`` (wrapping around
past the end, which is what lets the acquisition benchmark run as long as it likes).
Only the label sightings of the truth are kept (the per-pixel masks are large).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rigd.sim.params import TrolleyParams
from rigd.sim.presets import scene_params
from rigd.sim.render import render_trigger
from rigd.sim.scene import Scene

# A label counts as "visible" for the truth when the whole card is in frame and mostly unoccluded.
VISIBLE_FRACTION = 0.9


@dataclass
class BankFrame:
    colour: list[np.ndarray]  # per rig, RGB (480, 1280, 3)
    tof: list[tuple[np.ndarray, np.ndarray]]  # per rig, (distance m, amplitude)
    depth: tuple[np.ndarray, np.ndarray] | None  # (rgb (960,1280,3), levels (235,237))
    labels: list[str]  # plant ids whose labels rig0 sees this trigger (truth)


class FrameBank:
    def __init__(self, seed: int, n_triggers: int, *, depthcam: bool = True, n_plants: int | None = None,
                 trolley: TrolleyParams | None = None, progress: Callable[[int], None] | None = None,
                 preset: str = "clean"):
        self.trolley = trolley or TrolleyParams()
        params = scene_params(preset)
        if n_plants is None:
            # Enough plants for the row the trolley travels past.
            n_plants = max(1, math.ceil(n_triggers * self.trolley.baseline_cm / params.plant_spacing_cm) + 1)
        self.scene = Scene.generate(seed, self.trolley, n_plants=n_plants, params=params, preset=preset)
        self.rig_names = [r.name for r in self.trolley.rigs]
        self.frames: list[BankFrame] = []
        for i in range(n_triggers):
            r = render_trigger(self.scene, i, depthcam=depthcam)
            rig0 = r.truth.rigs[self.rig_names[0]]
            labels = [s.plant_id for s in rig0.labels if s.in_frame and s.fraction >= VISIBLE_FRACTION]
            self.frames.append(BankFrame(
                colour=[r.rigs[n].colour for n in self.rig_names],
                tof=[(r.rigs[n].tof_distance, r.rigs[n].tof_amplitude) for n in self.rig_names],
                depth=(r.depth_rgb, r.depth_levels) if depthcam else None,
                labels=labels))
            if progress:
                progress(i)

    def __len__(self) -> int:
        return len(self.frames)

    def _at(self, index: int) -> BankFrame:
        return self.frames[index % len(self.frames)]

    # Sources in the shapes each fake expects (copies: fakes stamp trigger tags into what they get).
    def colour_source(self, rig: int) -> Callable[[int], np.ndarray]:
        return lambda index: self._at(index).colour[rig].copy()

    def tof_source(self, rig: int) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
        def src(index: int):
            d, a = self._at(index).tof[rig]
            return d.copy(), a.copy()
        return src

    def depth_source(self) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
        def src(index: int):
            frame = self._at(index).depth
            assert frame is not None, "bank rendered without the depth camera"
            return frame[0].copy(), frame[1].copy()
        return src

    def plants_seen(self, n_triggers: int | None = None) -> list[str]:
        """Truth: plant ids in the order rig0 first sees their labels."""
        seen: list[str] = []
        for f in self.frames[: n_triggers or len(self.frames)]:
            for pid in f.labels:
                if pid not in seen:
                    seen.append(pid)
        return seen
