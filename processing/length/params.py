"""Parameters of the RGB-D leaf length (stored with every result)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class LengthParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    # the camera's intrinsics (defaults: the simulated seed-003 camera; set them from yours)
    rgb_f_px: float = Field(1000.0, gt=0, description="RGB focal length, px")
    depth_f_px: float = Field(190.0, gt=0, description="depth image focal length, px (same centre as the RGB)")
    ref_distance_mm: float | None = Field(None, gt=0, description="distance of the fixed RGB-only scale "
                                                                  "(seed 003: the pot); None = mid depth range")
    # segmentation (seed 003 section 2.3)
    exg_t: float = Field(0.3, description="threshold on 2g - r - b of the chromaticities")
    min_grey: float = Field(6.0, ge=0, description="darker pixels (R+G+B)/3 are not plant")
    open_px: int = Field(15, ge=1, description="side of the square opening element that cuts the stem off "
                                               "(seed 003: 5-15 px)")
    depth_cut_mm: float = Field(12.0, gt=0, description="a depth step this much beyond the local slope between "
                                                        "pixels separates two leaves")
    max_hole_px: int = Field(4000, ge=0, description="holes in the plant mask up to this size (shade, "
                                                     "highlights) are filled, RGB px")
    highlight_grey: float = Field(2.0, ge=0, description="a specular highlight is this x brighter than the plant's "
                                                         "median grey (processing/length/leaves.highlights); 0 = off")
    highlight_exg: float = Field(0.1, description="... and still greenish: 2g - r - b above this (below exg_t)")
    highlight_border: float = Field(0.6, ge=0, le=1, description="... and this share of the ring around it is plant")
    block_reach_px: int = Field(3, ge=0, description="plant pixels the depth split took from a leaf (beyond the "
                                                     "range, far side of a step) within this of it (~ half a depth "
                                                     "pixel: its true edge lies before the next depth pixel's "
                                                     "centre) are shared out by the colour edge "
                                                     "(leaves.claim_blocks); 0 = off")
    neck_ratio: float = Field(0.7, ge=0, le=1, description="touching leaves are split where the neck is "
                                                          "narrower than this x the smaller one's width")
    tip_hull_ratio: float = Field(2.0, ge=0, description="a piece the opening removed goes back to the one leaf "
                                                         "it touches when the leaf's convex hull grows by at most "
                                                         "this x the piece's area (a tip; a stem sticks out); 0 = off")
    min_area_px: int = Field(800, ge=1, description="smallest leaf, RGB px")
    min_width_ratio: float = Field(0.1, ge=0, le=1, description="minor/major axis below this = a stem piece")
    # is the leaf wholly seen (processing/length/visible.py)
    border_px: int = Field(2, ge=1, description="a leaf this close to the image border is cut by it, RGB px")
    end_radius_px: int = Field(20, ge=1, description="the end of a leaf: this radius around base and tip, RGB px")
    range_margin_mm: float = Field(2.0, ge=0, description="depth this close to the camera's range limits at an end: "
                                                          "the leaf may go on beyond the range")
    end_no_depth_samples: int = Field(2, ge=1, description="this many depth samples on the leaf without depth (level "
                                                             "0: beyond the range) within end_radius_px of an end: "
                                                             "that end is not measured")
    end_gap_px: int = Field(6, ge=1, description="what lies this close to a leaf's end is beside it (~ one depth "
                                                 "pixel), RGB px")
    occluder_px: int = Field(25, ge=1, description="this many RGB px nearer than an end (by depth_cut_mm) beside it: "
                                                   "the end may be hidden (~ one depth pixel)")
    min_facing: float = Field(0.35, ge=0, le=1, description="a leaf whose plane is seen at more than arccos(this) "
                                                          "from face-on (0.35: 70 deg) is edge-on: its near half "
                                                          "hides the midrib")
    # depth
    midline_samples: int = Field(40, ge=5, description="points along the midline")
    min_depth_share: float = Field(0.5, ge=0, le=1, description="a leaf needs depth on this share of its "
                                                                "pixels for AC and the 3-D length")
