"""Geometry of the two-layer calibration board (seed 000, Fig. 4a).

The board is fronto-parallel to the rig. Its **front layer** is a grid of
square tiles (red in the simulator) standing ``gap_cm`` in front of a large
flat **back layer** (light grey) that carries its own, smaller squares (blue)
at the diagonal gaps of the front grid. Because the front tiles are physical
plates, the 64x48 ToF camera sees them as regions at the front depth Z
against the back plane at Z + gap, which is how ToF squares are found
("known Z as a cue to perform thresholding"). Tiles are 6 cm so that even at
120 cm they span > 4 ToF pixels.

Board coordinates: (u, v) in cm in the board plane, origin at the centre
tile, u along the travel direction (X), v along image rows (Y).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class BoardGeometry(BaseModel):
    model_config = ConfigDict(extra="forbid")

    front_square_cm: float = Field(6.0, gt=0, description="side of a front-layer tile")
    front_pitch_cm: float = Field(14.0, gt=0, description="centre-to-centre spacing of tiles")
    front_cols: int = Field(9, ge=1)
    front_rows: int = Field(5, ge=1)
    gap_cm: float = Field(15.0, gt=0, description="back layer lies this far behind the front layer")
    back_square_cm: float = Field(4.5, gt=0, description="side of a back-layer square")
    back_cols: int = Field(10, ge=0, description="back squares sit at the diagonal gaps of the front grid")
    back_rows: int = Field(6, ge=0)
    back_width_cm: float = Field(240.0, gt=0, description="extent of the flat back layer")
    back_height_cm: float = Field(130.0, gt=0)

    def front_centres(self) -> np.ndarray:
        """(N, 2) tile centres (u, v) in cm, row-major."""
        return _grid(self.front_cols, self.front_rows, self.front_pitch_cm)

    def back_centres(self) -> np.ndarray:
        """(M, 2) back-square centres (u, v), offset half a pitch from the tiles."""
        return _grid(self.back_cols, self.back_rows, self.front_pitch_cm)

    def layer_z(self, z_front_cm: float, layer: str) -> float:
        """Depth of a layer when the front layer is at ``z_front_cm``."""
        return z_front_cm + (self.gap_cm if layer == "back" else 0.0)

    def square_cm(self, layer: str) -> float:
        return self.back_square_cm if layer == "back" else self.front_square_cm


def _grid(cols: int, rows: int, pitch: float) -> np.ndarray:
    # an even count of columns is centred half a pitch off an odd one: the diagonal gaps
    u = (np.arange(cols) - (cols - 1) / 2.0) * pitch
    v = (np.arange(rows) - (rows - 1) / 2.0) * pitch
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


# A board capture is placed by hand, position by position: a few dozen is a thorough one.
MAX_POSITIONS = 200


def parse_z_range(text: str) -> list[float]:
    """'40:120:5' -> [40, 45, ..., 120]; '60' -> [60]; '40,60,80' -> those (at most MAX_POSITIONS)."""
    text = text.strip()
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3 or not np.all(np.isfinite(parts)) or parts[2] <= 0 or parts[1] < parts[0]:
                raise ValueError
            n = int(round((parts[1] - parts[0]) / parts[2])) + 1
            zs = None
        else:
            zs = [float(p) for p in text.split(",") if p.strip()]
            if not np.all(np.isfinite(zs)):
                raise ValueError
            n = len(zs)
    except ValueError:
        raise ValueError(f"bad Z range {text!r}: expected START:STOP:STEP in cm, e.g. 40:120:5") from None
    _check_count(text, n)  # before building the list: a tiny STEP must not eat the memory
    return zs if zs is not None else [round(parts[0] + i * parts[2], 6) for i in range(n)]


def _check_count(text: str, n: int) -> None:
    if n > MAX_POSITIONS:
        raise ValueError(f"Z range {text!r} gives {n} board positions, at most {MAX_POSITIONS} "
                         f"(use a larger STEP)")
