"""Camera models of seed 000 as small pure functions, both ways.

Units: world coordinates in cm (X along the trolley's travel, Y up the image
rows, Z away from the camera), image coordinates in pixels with pixel centres
at integer positions, so the image centre of a W-wide image is ``(W - 1) / 2``.

Colour pinhole, image i taken after the trolley moved ``s*i`` (eqs. 1-2)::

    x_i = (X - s*i) * f / Z + x_m        y_i = Y * f / Z + y_m

so the disparity of a point between images 0 and 1 is ``d = s*f/Z`` (eq. 5).

ToF camera at offsets X0, Y0 from the colour camera with focal f' (eqs. 7-8)::

    x'_i = (X - X0 - s*i) * f' / Z + x'_m    y'_i = (Y - Y0) * f' / Z + y'_m

and its depth z' (metres, as the O3D201 reports) maps to Z almost linearly::

    Z_cm = tof_gain * (100 * z') + tof_offset_cm

The O3D201 sends 64 x 50 pixels; rows 0..47 carry the 64 x 48 optical image of
the paper, so the ToF principal point is at the centre of those 48 rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COLOUR_WIDTH, COLOUR_HEIGHT = 1280, 480
TOF_WIDTH, TOF_ROWS, TOF_VALID_ROWS = 64, 50, 48


@dataclass(frozen=True)
class ColourModel:
    f: float  # focal length, px
    width: int = COLOUR_WIDTH
    height: int = COLOUR_HEIGHT

    @property
    def xm(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def ym(self) -> float:
        return (self.height - 1) / 2.0

    def project(self, X, Y, Z, shift_cm=0.0):
        """World (cm) -> pixel (x, y) in the image taken after travelling ``shift_cm`` (= s*i)."""
        X, Y, Z = np.asarray(X, float), np.asarray(Y, float), np.asarray(Z, float)
        return (X - shift_cm) * self.f / Z + self.xm, Y * self.f / Z + self.ym

    def backproject(self, x, y, Z, shift_cm=0.0):
        """Pixel (x, y) at depth Z (cm) -> world (X, Y) in cm."""
        x, y, Z = np.asarray(x, float), np.asarray(y, float), np.asarray(Z, float)
        return (x - self.xm) * Z / self.f + shift_cm, (y - self.ym) * Z / self.f

    def disparity(self, Z, baseline_cm):
        """Eq. 5: d = s f / Z."""
        return baseline_cm * self.f / np.asarray(Z, float)

    def depth(self, d, baseline_cm):
        """Inverse of eq. 5: Z = s f / d."""
        return baseline_cm * self.f / np.asarray(d, float)


@dataclass(frozen=True)
class ToFModel:
    f: float  # f', px
    x0_cm: float  # X0: ToF camera offset from the colour camera along X
    y0_cm: float  # Y0: along Y
    gain: float = 1.0  # Z_cm = gain * z'_cm + offset_cm
    offset_cm: float = 0.0
    width: int = TOF_WIDTH
    rows: int = TOF_ROWS
    valid_rows: int = TOF_VALID_ROWS

    @property
    def xm(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def ym(self) -> float:
        return (self.valid_rows - 1) / 2.0

    def project(self, X, Y, Z, shift_cm=0.0):
        """Eqs. 7-8: world (cm) -> ToF pixel (x', y')."""
        X, Y, Z = np.asarray(X, float), np.asarray(Y, float), np.asarray(Z, float)
        return (X - self.x0_cm - shift_cm) * self.f / Z + self.xm, (Y - self.y0_cm) * self.f / Z + self.ym

    def backproject(self, xp, yp, Z, shift_cm=0.0):
        xp, yp, Z = np.asarray(xp, float), np.asarray(yp, float), np.asarray(Z, float)
        return (xp - self.xm) * Z / self.f + self.x0_cm + shift_cm, (yp - self.ym) * Z / self.f + self.y0_cm

    def z_from_tof(self, z_m):
        """ToF distance (m) -> world depth Z (cm) through the near-linear line."""
        return self.gain * (100.0 * np.asarray(z_m, float)) + self.offset_cm

    def tof_from_z(self, Z_cm):
        """World depth Z (cm) -> noise-free ToF distance (m)."""
        return (np.asarray(Z_cm, float) - self.offset_cm) / self.gain / 100.0


def tof_to_colour(model_c: ColourModel, model_t: ToFModel, xp, yp, z_m, shift_cm=0.0):
    """ToF pixel + its distance -> colour pixel (x, y) and world Z (cm) (section 4.1's mapping)."""
    Z = model_t.z_from_tof(z_m)
    X, Y = model_t.backproject(xp, yp, Z, shift_cm)
    x, y = model_c.project(X, Y, Z, shift_cm)
    return x, y, Z
