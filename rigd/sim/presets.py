"""Scene presets: ``clean`` (sparse test scene, flash only) and ``greenhouse`` (as hard as seed 000's images).

    scene = make_scene(seed=1, preset="greenhouse", n_plants=6)
    scene.look                      # GreenhouseParams, or None for "clean"

``clean`` is the simulator as it was before presets existed, byte for byte (unit
tests rely on it). ``greenhouse`` adds the geometry of rigd/sim/greenhouse.py
(dense multi-stem peppers, fruits, flowers, the next row, posts, floor plastic,
labels on sticks) and the light and sensor effects of rigd/sim/effects.py. Every
knob lives in :class:`GreenhouseParams` and is written to truth.json.
"""

from __future__ import annotations

from enum import Enum

from pydantic import BaseModel, ConfigDict, Field

from rigd.sim.params import SceneParams, TrolleyParams

CLEAN, GREENHOUSE = "clean", "greenhouse"
PRESETS = (CLEAN, GREENHOUSE)
PROCESSING_DEFAULT = GREENHOUSE  # what the processing benchmarks render unless told otherwise
Preset = Enum("Preset", {p: p for p in PRESETS}, type=str)  # the choices of every --preset option


class GreenhouseParams(BaseModel):
    """Everything the greenhouse preset adds on top of SceneParams / TrolleyParams (cm, px, 0..1)."""

    model_config = ConfigDict(extra="forbid")

    # plants (SceneParams.leaves_per_plant is not used: each plant draws its own count)
    stems_min: int = Field(2, ge=1, le=4)
    stems_max: int = Field(3, ge=1, le=4)
    stem_spread_cm: float = Field(14.0, ge=0, description="half spread in X of the trained stems at the top")
    leaves_min: int = Field(30, ge=0)
    leaves_max: int = Field(80, ge=0)
    leaf_area_mean_cm2: float = Field(100.0, gt=0, description="area = min + (max-min) * Beta(a, b) with this mean")
    leaf_area_beta_a: float = Field(2.0, gt=0)
    leaf_reach_cm: float = Field(9.0, ge=0, description="leaves sit up to this far from their stem besides the petiole")
    fruits_min: int = Field(2, ge=0)
    fruits_max: int = Field(6, ge=0)
    flowers_min: int = Field(2, ge=0)
    flowers_max: int = Field(6, ge=0)
    leaf_z_min_cm: float = Field(45.0, gt=0)
    leaf_z_max_cm: float = Field(130.0, gt=0)
    # background and clutter
    next_row_gap_cm: tuple[float, float] = (150.0, 250.0)
    next_row_leaves_per_m: float = Field(140.0, ge=0, description="leaf cards per metre of the next row")
    post_spacing_cm: float = Field(320.0, gt=0)
    post_z_cm: float = Field(190.0, gt=0)
    post_width_cm: float = Field(8.0, gt=0)
    floor_albedo: float = Field(0.85, ge=0, le=1, description="white floor plastic")
    stick_labels: bool = True
    background_z_cm: float = Field(700.0, gt=0, description="greenhouse wall / roof plane")
    # light
    flash_offset_cm: tuple[float, float] = Field((10.0, -12.0), description="flash beside the camera (X, Y): "
                                                 "its shadows move between triggers")
    sun: float = Field(1.8, ge=0, description="direct sunlight irradiance, relative to the flash at flash_ref_cm")
    sun_elevation_deg: tuple[float, float] = (30.0, 60.0)
    sky: float = Field(0.12, ge=0, description="diffuse skylight irradiance")
    wall_light: float = Field(0.8, ge=0, description="daylight on what lies beyond the next row (the background plane)")
    wall_albedo: tuple[float, float, float] = (0.09, 0.17, 0.07)  # further rows of plants, seen as a dark green blur
    cloud_variation: float = Field(0.5, ge=0, le=1, description="sun strength varies per trigger in [1 - this, 1]")
    fleck_drift_cm: float = Field(6.0, ge=0, description="sun flecks move this far per trigger (fans, clouds)")
    fleck_jitter_cm: float = Field(8.0, ge=0, description="plus a random shift per trigger (leaves moving in the fans' air)")
    fleck_cover: float = Field(0.45, ge=0, le=1, description="share of the canopy in roof / canopy shade")
    specular: float = Field(0.8, ge=0, description="peak specular reflectance of waxy leaves and fruits")
    shininess: float = Field(25.0, gt=0)
    leaf_texture: float = Field(0.2, ge=0, description="contrast of the leaf surface texture relative to clean (waxy leaves are smooth)")
    vein_contrast: float = Field(0.3, ge=0)
    exposure: float = Field(1.0, gt=0, description="camera gain on every light (greenhouse leaves are darker than white)")
    vignetting: float = Field(0.7, ge=0, le=1, description="0 = none, 1 = natural cos^4 fall-off")
    # colour camera
    focus_cm: float = Field(85.0, gt=0)
    f_number: float = Field(2.8, gt=0)
    lens_focal_mm: float = Field(6.0, gt=0, description="sets the aperture diameter with f_number")
    motion_blur_px: float = Field(0.8, ge=0, description="horizontal blur length at 80 cm (sunlit part of the exposure)")
    read_noise: float = Field(3.0, ge=0, description="grey levels, before demosaicing")
    shot_noise: float = Field(0.35, ge=0, description="sigma^2 += shot_noise * signal (grey levels)")
    # ToF
    tof_flying_share: float = Field(0.6, ge=0, le=1, description="share of edge pixels that fly off the mixed value")
    tof_flying_spread: float = Field(0.4, ge=0, description="flying offset sigma, as a share of the edge's depth step")
    tof_multipath: float = Field(0.05, ge=0, description="indirect light, relative to the blurred direct amplitude")
    tof_multipath_extra_cm: float = Field(20.0, ge=0, description="extra path length of the indirect light")
    tof_sun_noise: float = Field(1.5, ge=0, description="noise sigma x (1 + this x sun irradiance)")
    tof_channels: list[tuple[int, int]] = Field(
        default_factory=lambda: [(0, 0), (1, 0), (2, 0), (1, 0)],
        description="(modulation frequency, time slot) per rig; rigs sharing both interfere")
    tof_interference: float = Field(0.25, ge=0, description="foreign amplitude share at 0 height difference")


def scene_params(preset: str, **updates) -> SceneParams:
    """SceneParams of a preset (greenhouse: a far wall instead of the dark plane at 2.5 m)."""
    check(preset)
    base = SceneParams(**updates)
    if preset == GREENHOUSE:
        # a far wall instead of the dark plane at 2.5 m; plants 30 cm apart, as in a commercial pepper row
        dense = {"background_z_cm": GreenhouseParams().background_z_cm, "plant_spacing_cm": 25.0}
        base = base.model_copy(update={k: v for k, v in dense.items() if k not in updates})
    return base


def look(preset: str) -> GreenhouseParams | None:
    check(preset)
    return GreenhouseParams() if preset == GREENHOUSE else None


def check(preset: str) -> str:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return preset


def make_scene(seed: int, preset: str = CLEAN, trolley: TrolleyParams | None = None, n_plants: int | None = None,
               params: SceneParams | None = None):
    """``Scene.generate`` for a preset."""
    from rigd.sim.scene import Scene

    return Scene.generate(seed, trolley, n_plants=n_plants, params=params, preset=preset)
