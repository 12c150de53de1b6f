"""A synthetic O3D201 scene with known truth: a plane at known Z with a box standing on it.

Distances are radial (what a ToF camera measures): ``d = Z * sqrt(1 + ((u-cx)^2 + (v-cy)^2) / f^2)``.
Pixels of a small "black felt" patch have too little light and are sent as -1
(the camera's way of marking invalid pixels).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from drivers.o3d201.protocol import COLS, ROWS


@dataclass(frozen=True)
class PlaneBoxScene:
    plane_z_m: float = 1.20
    box_z_m: float = 0.85  # top face of the box, camera frame Z
    box_rows: tuple[int, int] = (15, 30)  # [start, stop)
    box_cols: tuple[int, int] = (20, 40)
    dark_rows: tuple[int, int] = (0, 3)  # invalid patch (distance -1)
    dark_cols: tuple[int, int] = (60, 64)
    f_px: float = 88.0
    cx: float = 31.5
    cy: float = 23.5
    amplitude_ref: float = 1500.0  # amplitude at 1 m
    step_z_m: float = 0.0  # plane moves by this much per trigger index (0 = static)

    def z_map(self, index: int = 0) -> np.ndarray:
        z = np.full((ROWS, COLS), self.plane_z_m + self.step_z_m * index, np.float64)
        z[slice(*self.box_rows), slice(*self.box_cols)] = self.box_z_m
        return z

    def render(self, index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        v, u = np.mgrid[0:ROWS, 0:COLS].astype(np.float64)
        ray = np.sqrt(1.0 + ((u - self.cx) ** 2 + (v - self.cy) ** 2) / self.f_px ** 2)
        dist = self.z_map(index) * ray
        amp = self.amplitude_ref / dist ** 2
        dark = (slice(*self.dark_rows), slice(*self.dark_cols))
        dist[dark] = -1.0
        amp[dark] = 5.0
        return dist.astype(np.float32), amp.astype(np.float32)

    def __call__(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        return self.render(index)

    def truth(self) -> dict:
        d = asdict(self)
        d["kind"] = "plane_box"
        d["distance_model"] = "radial: d = Z*sqrt(1+((u-cx)^2+(v-cy)^2)/f^2); dark patch = -1"
        return d

    @classmethod
    def from_truth(cls, d: dict) -> PlaneBoxScene:
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()
              if k in cls.__dataclass_fields__}
        return cls(**kw)
