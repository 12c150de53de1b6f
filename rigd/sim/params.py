"""Camera and rig parameters the simulator renders with, saved beside its output as ground truth.

One pydantic model so every renderer (scene, board, depth camera) and every
test reads the same truth. Lengths in cm unless the name says otherwise.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator

from calibration.models import ColourModel, ToFModel


class _M(BaseModel):
    # NaN/inf render silently broken images (every ToF pixel invalid): refused for every parameter
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class CameraParams(_M):
    """Truth for one rig's colour + ToF pair (what calibration must recover)."""

    f: float = Field(1100.0, gt=0, description="colour focal length, px")
    tof_f: float = Field(88.0, gt=0, description="ToF focal length f', px")
    x0: float = Field(2.0, description="X0, cm")
    y0: float = Field(-3.0, description="Y0, cm")
    tof_gain: float = Field(1.0, gt=0, description="Z_cm = tof_gain * z'_cm + tof_offset_cm")
    tof_offset_cm: float = 1.5
    # PMD-like noise: sigma_m = tof_noise_m * (z / 1 m)^2 * (amp_ref / amplitude)^0.5
    tof_noise_m: float = Field(0.004, ge=0)
    tof_amp_ref: float = Field(1000.0, gt=0)
    tof_min_amplitude: float = Field(60.0, ge=0, description="pixels below are invalid (distance -1? see docs)")
    colour_noise: float = Field(2.0, ge=0, description="sigma of additive pixel noise, grey levels")

    def colour_model(self) -> ColourModel:
        return ColourModel(f=self.f)

    def tof_model(self) -> ToFModel:
        return ToFModel(f=self.tof_f, x0_cm=self.x0, y0_cm=self.y0, gain=self.tof_gain, offset_cm=self.tof_offset_cm)


class DepthCamParams(_M):
    """Seed 003's RGB-D camera: RGB 1280x960, depth 237x235 as 8-bit levels over 600-800 mm."""

    rgb_f: float = Field(1000.0, gt=0)
    depth_f: float = Field(190.0, gt=0)
    depth_offset_mm: float = 600.0
    depth_mm_per_level: float = Field(0.78125, gt=0)
    x_offset_cm: float = 0.0
    y_offset_cm: float = 0.0


class RigParams(_M):
    name: str
    height_cm: float
    camera: CameraParams = CameraParams()


def default_rigs() -> list[RigParams]:
    """Four rigs stacked to cover ~3 m of plant height."""
    return [RigParams(name=f"rig{i}", height_cm=h) for i, h in enumerate((35.0, 110.0, 185.0, 260.0))]


class TrolleyParams(_M):
    baseline_cm: float = Field(5.0, gt=0, description="travel between triggers, s")
    rigs: list[RigParams] = Field(default_factory=default_rigs)
    depthcam: DepthCamParams = DepthCamParams()
    flash: bool = True
    sunlight: float = Field(0.0, ge=0, le=1, description="strength of a sunlight gradient, 0 = none")


class SceneParams(_M):
    """What the scene generator builds (a greenhouse row seen sideways); saved with the truth.

    World frame (cm): X along the trolley's travel, Y pointing *down* (so image
    rows grow with Y, as in ``calibration.models``; a point at height h above
    the floor has Y = -h), Z away from the cameras. See docs/simulator.md.
    """

    n_plants: int = Field(6, ge=0, le=500)
    first_plant_x_cm: float = 10.0
    plant_spacing_cm: float = Field(40.0, gt=0)
    leaves_per_plant: int = Field(60, ge=0, le=400)
    leaf_area_min_cm2: float = Field(20.0, gt=0)
    leaf_area_max_cm2: float = Field(200.0, gt=0)
    leaf_z_min_cm: float = Field(55.0, gt=0)
    leaf_z_max_cm: float = Field(120.0, gt=0)
    plant_top_cm: float = Field(290.0, gt=0, description="height of the highest leaf attachment")
    stem_z_min_cm: float = Field(80.0, gt=0, description="stem (and pot centre) distance from the cameras")
    stem_z_max_cm: float = Field(92.0, gt=0)
    pot_width_cm: float = Field(18.0, gt=0, description="square pot; its front face is at stem Z - width/2")
    pot_bottom_cm: float = 15.0
    pot_top_cm: float = 45.0
    label_size_cm: float = Field(8.0, gt=0, description="side of the square QR card incl. quiet zone")
    label_height_cm: float | None = Field(None, description="label centre height; None = lowest rig's height")
    pipe_heights_cm: list[float] = Field(default_factory=lambda: [12.0, 24.0])
    pipe_z_cm: float = 100.0
    pipe_radius_cm: float = Field(2.5, gt=0)
    background_z_cm: float = Field(250.0, gt=0)
    flash_ref_cm: float = Field(80.0, gt=0, description="distance at which a white surface facing the flash is full scale")
    tof_amp_at_1m: float = Field(2000.0, gt=0, description="ToF amplitude of a white surface facing the camera at 1 m")
    tof_supersample: int = Field(3, ge=1, le=7, description="k x k samples per ToF pixel (mixed pixels at edges); 1 = point sampling")
    depth_noise_levels: float = Field(0.5, ge=0, description="sigma of the depth camera's level noise")

    @field_validator("tof_supersample")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError("must be odd (one sample sits on the pixel centre)")
        return v
