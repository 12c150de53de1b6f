"""Parameters of the ToF leaf segmentation (stored with every result, like processing.params)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class TofParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    # jump-edge filter (seed 001 section IV): mixed/flying pixels at depth edges are dropped
    jump_cm: float = Field(3.0, gt=0, description="a neighbour agrees if its depth is within this")
    jump_min_nbrs: int = Field(3, ge=0, le=8, description="a pixel needs this many agreeing 8-neighbours")
    # Felzenszwalb on [log amplitude, depth / depth_unit] (seed 001 step 1 segments the intensity alone;
    # a weak depth channel still cuts a leaf off the row behind it). Seeds: k=150, sigma=0.5 on 200x200 px
    fz_scale: float = Field(60.0, gt=0, description="Felzenszwalb scale k (larger = bigger segments)")
    fz_sigma: float = Field(0.5, ge=0, description="Gaussian pre-smoothing, ToF px")
    fz_min_size: int = Field(3, ge=1, description="smallest Felzenszwalb segment, ToF px")
    depth_unit_cm: float = Field(20.0, gt=0, description="depth difference that weighs as much as a factor e "
                                                        "in amplitude in the Felzenszwalb features")
    # merging over the adjacency graph (seed 001 steps 3-5)
    d3d_cm: float = Field(2.5, gt=0, description="segments are neighbours if adjacent boundary points are "
                                                 "closer than this in 3-D (seed 001: d_3D = 5 cm)")
    d_merge_cm2: float = Field(3.0, gt=0, description="merge if min(E_i/j, E_j/i) and the merged fit's mean "
                                                      "square error stay below this (seed 001: d_merge = 15 cm², "
                                                      "seed 002: 1-5 cm²; 3 detects more leaves than 1 on "
                                                      "every simulated row tried, bench/tof_segment.py)")
    amp_merge: float = Field(0.35, gt=0, description="and the median log amplitudes differ by less than this "
                                                     "(beyond the seeds: leaves touching at one depth)")
    min_fit_px: int = Field(8, ge=1, description="pieces smaller than this have no surface of their own: "
                                                 "merges with them are judged by the merged fit")
    ridge: float = Field(0.5, ge=0, description="shrinks the quadratic terms of small segments' fits")
    # removal (seed 001: too small, too steep, off the plant)
    min_px: int = Field(10, ge=3, description="smallest leaf, ToF px")
    max_tilt_deg: float = Field(75.0, gt=0, le=90, description="normal further than this from the view axis "
                                                                "= seen edge-on, removed")
    plant_z_max_cm: float = Field(145.0, gt=0, description="segments whose median depth is beyond this are "
                                                            "the background / next row, removed")
    min_height_cm: float = Field(45.0, ge=0, description="segments lower above the floor than this are pots "
                                                         "and their labels (needs the rig's height)")
    plant_z_min_cm: float = Field(20.0, ge=0, description="nearer than this = not the plant (trolley parts)")
    # probing target (seed 001 section VI)
    probe_min_px: float = Field(3.0, ge=1, description="a target needs this clearance (Euclidean, ToF px) "
                                                       "from the leaf border and from invalid pixels")
    probe_min_leaf_px: int = Field(30, ge=1, description="no target on a smaller leaf (seed 001: small leaves "
                                                         "failed most, their depth and normal are poorest)")
    probe_max_rms_cm: float = Field(0.8, gt=0, description="no target on a leaf whose surface fits worse "
                                                            "(its normal is not to be trusted)")
    # confirmation across triggers (beyond the seeds): a frame's errors that change from one
    # trigger to the next (interference of another ToF on the same channel, flying pixels, sun
    # noise) tilt the fitted normal differently in each; the leaf itself only moves by the
    # encoder's travel. A candidate target stands only where every neighbouring trigger that
    # sees it has a leaf surface there, at the same depth and with the same normal.
    confirm_deg: float = Field(10.0, gt=0, le=90, description="largest normal difference to a neighbouring "
                                                               "trigger's surface at the target")
    confirm_dz_cm: float = Field(1.5, gt=0, description="largest depth difference to that surface at the target")
    confirm_triggers: int = Field(2, ge=1, description="neighbouring triggers on each side checked (with 1, a "
                                                       "rippled frame could agree with its one neighbour by chance)")
