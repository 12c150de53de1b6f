"""Every parameter of the processing stage, in one pydantic model (stored with every result).

Each field carries its paper symbol (seed 000), its unit and the equation it belongs to in
``json_schema_extra`` so ``describe()`` can print the table docs/processing.md shows, and
``rigd process --params FILE`` / ``rigd process tune`` read and write the same model.
A params file is JSON (``{"T_d": 20, ...}``, any subset); an unknown key or a value out of
its bounds is one :class:`~processing.errors.ProcessingError` naming the key.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from processing.errors import ProcessingError

METHODS = ("sgm", "guided", "expansion")


def _p(default, symbol: str, unit: str, eq: str, what: str, **bounds):
    return Field(default, description=what, json_schema_extra={"symbol": symbol, "unit": unit, "eq": eq},
                 **bounds)


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)

    # --- depth: ToF search range (section 4.2) ---
    use_tof: bool = _p(True, "", "", "4.2", "restrict the search to the ToF range (False = the paper's GC)")
    r: int = _p(10, "r", "colour px", "13", "half-size of the patch the ToF depth range is taken over",
                ge=0, le=50)
    k: float = _p(1.0, "k", "px", "14-15", "widening of the ToF disparity range on each side", ge=0, le=20)
    tof_reads_far: float = _p(0.05, "", "fraction of Z", "14-15", "the ToF may read up to this much too far "
                              "(multipath, a second ToF on its channel): d_max = (1 + this) s f / Z_min + k",
                              ge=0, le=0.5)
    tof_reads_near: float = _p(0.05, "", "fraction of Z", "14-15", "the ToF may read up to this much too near: "
                               "d_min = (1 - this) s f / Z_max - k", ge=0, le=0.5)
    open_missing: bool = _p(True, "", "", "13", "a ToF patch holding pixels without a ToF depth may see "
                            "as far as open_far_cm (False: the paper's min/max over measured pixels only)")
    open_far_cm: float | None = _p(None, "", "cm", "13", "how far an opened ToF patch may see: a missing return "
                                   "(too little light: beyond the ToF's reach, or dark) bounds nothing, so None = "
                                   "any depth (d_min = 0); a number caps it (the first version: z_far_cm)", gt=0)
    d_full_min: float | None = _p(None, "", "px", "4.2", "full-range fallback, low end "
                                  "(None: the lowest ToF range of the image, else 0)")
    d_full_max: float | None = _p(None, "", "px", "4.2", "full-range fallback, high end "
                                  "(None: the highest ToF range of the image)")
    z_near_cm: float = _p(50.0, "", "cm", "4.2", "nearest depth of the row: full range without the ToF "
                          "(the GC baseline), d_full_max = s f / z_near; ToF readings nearer are dropped "
                          "(flying pixels)", gt=0)
    z_far_cm: float = _p(260.0, "", "cm", "4.2", "farthest depth of the row (background): d_full_min = s f / z_far",
                         gt=0)
    # --- depth: the energy of eq. 9 ---
    method: Literal["sgm", "guided", "expansion"] = _p(
        "sgm", "", "", "9", "optimiser: sgm (semi-global paths, default), guided (cost filtering), "
        "expansion (alpha-expansion, needs rigd[gc])")
    T_d: float = _p(20.0, "T_d", "grey levels", "10", "data-term truncation (mean |RGB difference|)", gt=0)
    bt: bool = _p(True, "", "", "10", "sampling-insensitive |I - I'| (Birchfield-Tomasi half-pixel interval) "
                  "in the data term; False = the plain pixel difference of eq. 10")
    data_term: Literal["abs", "census"] = _p(
        "census", "", "", "10", "data term: abs = eq. 10's mean |RGB difference| (the paper); census = Hamming distance of 7x7 "
        "census codes, half the bits differing = T_d (robust to a brightness change between the views)")
    T_e: float = _p(25.0, "T_e", "grey levels", "12", "intensity-edge threshold (sum |RGB difference|)", ge=0)
    T_k: int = _p(6, "T_k", "px", "11", "smoothness truncation", ge=1, le=64)
    alpha_v: float = _p(4.0, "alpha_v", "energy / px", "12", "smoothness weight across an intensity edge", ge=0)
    n_v: float = _p(4.0, "n_v", "", "12", "smoothness factor on surfaces (weight n_v alpha_v)", ge=0)
    sgm_paths: Literal[4, 8] = _p(4, "", "", "9", "semi-global aggregation paths (4: rows and columns, 8: + diagonals)")
    icm_iters: int = _p(3, "", "", "9", "ICM sweeps on eq. 9 after SGM (each lowers the energy; stops when "
                        "no label moves; 0 = plain SGM)",
                        ge=0, le=100)
    lr_tol: float = _p(1.0, "", "px", "4.1", "left-right consistency tolerance; 0 = no check "
                       "(inconsistent pixels become NaN)", ge=0)
    gf_radius: int = _p(4, "", "px", "", "guided-filter window radius (method guided)", ge=1, le=30)
    gf_eps: float = _p(1e-3, "", "(grey/255)^2", "", "guided-filter regulariser (method guided)", gt=0)
    expansion_cycles: int = _p(2, "", "", "9", "alpha-expansion cycles over all labels (method expansion)",
                               ge=1, le=10)
    # --- segment: leaf detection (section 5) ---
    gamma: float = _p(0.4, "gamma", "", "19", "weight of the colour edges in M = gamma M(I) + (1-gamma) M(d)",
                      ge=0, le=1)
    T_c: float = _p(0.5, "T_c", "", "19", "combined-edge threshold for leaf interiors", gt=0)
    exg_t: float = _p(0.10, "", "", "5", "excess-green threshold 2g - r - b")
    min_grey: float = _p(5.0, "", "grey levels", "5", "minimum brightness of a plant pixel", ge=0)
    edge_i: float = _p(120.0, "", "Lab / px", "19", "colour Sobel magnitude that counts as a full edge", gt=0)
    edge_d: float = _p(1.5, "", "px / px", "19", "disparity Sobel magnitude that counts as a full edge", gt=0)
    plant_z_max_cm: float = _p(200.0, "", "cm", "5", "farthest plant depth: green pixels whose stereo depth is "
                               "farther are background (greenhouse wall, other rows)", gt=0)
    segment_method: Literal["watershed", "table1", "interiors"] = _p(
        "watershed", "", "", "5", "leaf detection: watershed (colour interiors split at necks, merged by "
        "their quadric disparity surfaces; default), table1 (seed 000 Table 1 as written), interiors "
        "(eq. 19 thresholded interiors + opening, the first version)")
    plane_tol: float = _p(1.0, "", "px", "Table 1", "table1: pixels this close to the largest disparity left "
                          "form the nearest plane", gt=0)
    max_seeds: int = _p(400, "", "", "Table 1", "table1: most seeds tried per image", ge=1)
    t_int: float = _p(0.25, "", "", "5", "watershed: colour-edge magnitude (M(I) scaled as in eq. 19) below "
                      "which a plant pixel is leaf interior", gt=0, le=1)
    near_win: int = _p(31, "", "px", "5", "watershed: window of the near/far vote that keeps green background "
                       "(next row, wall) out of the plant mask where the disparity is missing or noisy", ge=1)
    near_local_win: int = _p(7, "", "px", "5", "watershed: ... a pixel whose own small window's disparities are "
                             "mostly (80 %) near stays a plant pixel (a small leaf before a far background whose "
                             "disparity is valid would be outvoted in near_win)", ge=1)
    merge_edge: float = _p(0.35, "", "", "5", "watershed: two touching segments merge only across a boundary "
                           "whose mean colour edge is below this", ge=0)
    merge_tol: float = _p(0.05, "", "share of d", "5", "watershed: ... and when one quadric disparity surface "
                          "through both holds half of each one's inliers within this share (at least 1 px)", gt=0)
    merge_chroma: float = _p(0.015, "", "", "5", "watershed: ... and their mean chromaticities (r, g) = "
                             "(R, G) / (R + G + B) differ by less than this (L1)", gt=0)
    merge_hue: float = _p(0.02, "", "", "5", "watershed: ... or, when the brighter segment is the less saturated one "
                          "(a specular highlight: white added), their specular-free chromaticities (R - m, B - m) / "
                          "sum(C - m), m = min(R, G, B), differ by less than this (L1)", gt=0)
    merge_gloss: float = _p(1.15, "", "", "5", "watershed: ... and it is at least this much brighter", ge=1)
    merge_body_any: bool = _p(False, "", "", "5", "watershed: the specular-free test alone decides, whichever "
                              "segment is the brighter or the more saturated (one leaf lit by white added in one part, "
                              "by more of the flash in another; off: highlights only, as above)")
    merge_concave: float = _p(0.05, "", "", "5", "watershed: ... and the union's solidity (pixels / convex hull) "
                              "is at most this below the less solid part's (two leaves crossing leave notches)", ge=0)
    grow_ridge: bool = _p(False, "", "", "5", "watershed: a segment grows back over its edge pixels only up to "
                          "the colour edge's ridge (a watershed of M(I) against the pixels beyond grow_px), not "
                          "grow_px everywhere (green background beside a leaf)")
    neck_ratio: float = _p(0.85, "", "", "5", "watershed: two interior peaks stay apart only across a neck whose "
                           "depth (distance to the interior's edge) is below this share of the lower peak's", gt=0, le=1)
    narrow_r: int = _p(4, "", "px", "5", "watershed: interiors the opening by open_r removed whole are opened by this "
                       "smaller radius instead (narrow leaves)", ge=0)
    max_texture: float = _p(0.11, "", "1 / px", "5", "watershed: a segment whose interior's mean "
                            "|grad log grey| is above this is the blotchy background, not a leaf", gt=0)
    min_px: int = _p(300, "", "px", "5", "smallest leaf interior", ge=1)
    open_r: int = _p(8, "", "px", "5", "opening radius that cuts stems off the interiors", ge=0)
    grow_px: int = _p(8, "", "px", "5", "how far a leaf grows back over edge pixels", ge=0)
    # --- measure: leaf area (section 6) ---
    smooth_sigma: float = _p(8.0, "", "px", "20", "width of the local linear depth smoothing", ge=0)
    outlier_cm: float = _p(1.0, "", "cm", "20", "depth this far from its 5x5 median is left out of the fit",
                           gt=0)
    surface: Literal["loess", "local-linear", "raw"] = _p(
        "loess", "", "", "20", "leaf surface: loess (linear LOESS, span by eq. 20), local-linear (fixed "
        "Gaussian width smooth_sigma), raw (no smoothing, the 'rice terrace')")
    loess_b: float = _p(0.2, "b", "cm", "20", "residual-histogram bin width of the span rule", gt=0)
    loess_T_h: float = _p(0.1, "T_h", "", "20", "span rule: stop growing beta once "
                          "min(h(0)-h(-b), h(0)-h(b))/h(0) < T_h", gt=0, le=1)
    loess_span_min: float = _p(0.02, "beta", "share of px", "20", "smallest LOESS span tried, the one used on "
                               "leaves without terraces (simulated leaves, exact depth: RMSE 6.5 % at 0.02, 8.9 % at "
                               "0.05; integer-disparity terraces: 6.7 % vs 8.7 %)", ge=0, le=1)
    surface_tol_cm: float = _p(1.5, "", "cm", "20", "robust surface: depths within this of the plane most "
                               "of a leaf's depths agree on (RANSAC), then of its quadric, are fitted; 0 = the "
                               "quadric from the median depth (max(3 MAD, 4 cm))", ge=0)
    loess_noise_cm: float = _p(0.1, "", "cm", "20", "depth noise a LOESS neighbourhood averages down to: a fit "
                               "whose residuals scatter by sigma grows its span by (sigma / this)² (0 = off)", ge=0)
    tof_tilt: bool = _p(True, "", "", "20", "a leaf's tilt from the ToF samples inside it where the ToF agrees "
                        "with the stereo (measure/tof_tilt.py): the plane through ToF - surface is added to the surface "
                        "(stereo flattens tilted leaves to 0.80-0.92 of their slope)")
    tof_gate_cm: float = _p(4.0, "", "cm", "20", "a ToF sample inside a leaf's mask farther than this from the "
                            "leaf's median ToF - surface offset is not the leaf (the ToF sees past its edge)", gt=0)
    tof_agree_cm: float = _p(2.0, "", "cm", "20", "the ToF tilts leaves only in images where ToF - surface "
                             "scatters by at most this (1.4826 MAD over every leaf's samples; a second ToF on the "
                             "channel: 2.5-6 cm, a clean ToF 0.2-1.9 cm)", gt=0)
    stereo_slope_err: float = _p(0.3, "", "share of slope", "20", "how far the stereo surface's slope may be "
                                 "off (prior of the ToF correction): the ToF's tilt is shrunk towards the stereo's "
                                 "by its own uncertainty against this; 0 = the ToF's tilt as measured", ge=0, le=1)
    stereo_slope_floor: float = _p(0.05, "", "dZ/dX", "20", "plus this much slope (a leaf the stereo shows flat "
                                   "may be tilted)", ge=0, le=2)
    pose_from_surface: bool = _p(True, "", "", "", "a leaf's centroid and facing from its fitted surface "
                                 "(robust to wrong depths) instead of its depths near their median")
    # --- fuse: leaves across views, plants (section 7) ---
    link_cm: float = _p(4.0, "", "cm", "", "two detections in trolley coordinates this close (centroids) "
                        "can be one leaf", gt=0)
    link_hidden: float = _p(1.5, "", "", "", "reach added per share of area two views of a leaf differ by, "
                            "times the leaf's size (sqrt area): a partly hidden view's centroid moves", ge=0)
    link_anchor: bool = _p(False, "", "", "", "a detection may also join a track within reach of the track's "
                           "fullest clear whole views (median centroid and area of those at full_share of its largest), "
                           "not only of its last view (off by the pieces or partly hidden views it last held); off: it "
                           "splits fewer leaves and lowers the fused RMSE, but more tracks hold mostly pieces, which "
                           "lowers the plant totals (docs/processing.md, fusion)")
    link_gap_cm: float = _p(8.0, "", "cm", "", "two tracks of one rig, one ending a trigger or more before the "
                            "other starts, median centroids this close, are one leaf hidden for a while", ge=0)
    link_z_weight: float = _p(0.3, "", "", "", "weight of the depth difference in the linking distances "
                              "(stereo depth is the centroid's least sure coordinate)", ge=0, le=1)
    link_area_ratio: float = _p(3.0, "", "", "", "largest area ratio of two detections of one leaf", ge=1)
    facing_min: float = _p(0.5, "", "cos", "", "a view counts as camera-facing when |n_z| of the leaf's "
                           "plane is at least this", ge=0, le=1)
    occluded_max: float = _p(0.1, "", "share", "", "a view whose outline borders a nearer leaf over more than "
                             "this share is partly hidden: fused only when no clearer view exists", ge=0, le=1)
    full_share: float = _p(0.85, "", "share", "", "views showing at least this share of the most pixels on the "
                           "leaf's surface (pixels x depth_share) any clear view of the leaf shows are fused (fewer: "
                           "hidden in part or turned away)",
                           ge=0, le=1)
    fuse_pieces: bool = _p(True, "", "", "", "pieces of one image that together tile a leaf whose track shows "
                           "it whole elsewhere join that track as one composite view (processing.fuse.pieces)")
    piece_share: float = _p(0.5, "", "share", "", "a whole view with under this share of the surface pixels the "
                            "fullest view of its track shows (cut by the frame or not) is a piece or another object: "
                            "never fused (a track with no other whole view is a partial leaf)", ge=0, le=1)
    piece_min_views: int = _p(2, "", "views", "", "clear whole views a track needs before its size (the median "
                              "pixels of their upper half) is the reference pieces are measured against", ge=1)
    piece_most: float = _p(0.7, "", "share", "", "a track's view with under this share of its reference pixels "
                           "is a piece: the image's touching detections may complete it", ge=0, le=1)
    piece_gap_px: float = _p(4.0, "", "px", "", "pieces of one leaf: their boxes touch within this many pixels",
                             ge=0)
    piece_over: float = _p(1.15, "", "share", "", "a composite of pieces may have at most this share of the "
                           "track's reference pixels", ge=1)
    piece_max: int = _p(5, "", "pieces", "", "most detections of one image fused into one view of a leaf", ge=2)
    fuse_weighted: bool = _p(True, "", "", "", "fused area: the median of the preferred views weighted by the "
                             "share of each view's pixels whose depth its surface kept (depth_share)")
    pot_spacing_cm: float = _p(40.0, "", "cm", "", "nominal pot spacing along the row: places a plant "
                               "back-filled from the scan's start when fewer than three labels were read", gt=0)
    label_size_cm: float = _p(8.0, "", "cm", "", "side of the pot labels' QR card (quiet zone included): a "
                              "label is first read whole when its far edge enters the view", ge=0)
    base_lower_cm: float = _p(10.0, "", "cm", "", "plants: a leaf's distance to a plant is that of its higher "
                              "end (its base, where it hangs from the petiole), or of its lower end plus this when "
                              "that is nearer (a leaf pointing up)", ge=0)
    label_z_cm: float = _p(77.0, "", "cm", "", "depth of the pot labels (plant positions from the "
                           "trigger a label was first read at)", gt=0)

    def energy_key(self) -> tuple:
        return (self.T_d, self.T_e, self.T_k, self.alpha_v, self.n_v)


def field_info(name: str) -> dict:
    f = Params.model_fields[name]
    return dict(name=name, default=f.default, what=f.description, **(f.json_schema_extra or {}))


def describe() -> list[dict]:
    """One row per parameter: name, symbol, default, unit, equation, meaning."""
    return [field_info(n) for n in Params.model_fields]


def _first_error(exc: ValidationError, where: str) -> ProcessingError:
    e = exc.errors()[0]
    key = ".".join(str(x) for x in e["loc"]) or "(file)"
    if e["type"] == "extra_forbidden":
        return ProcessingError(f"{where}: unknown parameter {key!r} (known: {', '.join(Params.model_fields)})")
    return ProcessingError(f"{where}: parameter {key}={e.get('input')!r}: {e['msg']}")


def make_params(values: dict | Params | None = None, where: str = "params", **overrides) -> Params:
    """A validated Params from a mapping (or a Params) plus keyword overrides."""
    if isinstance(values, Params):
        values = values.model_dump()
    data = dict(values or {})
    data.update({k: v for k, v in overrides.items()})
    try:
        return Params(**data)
    except ValidationError as exc:
        raise _first_error(exc, where) from None


def load_params(path: str | Path) -> Params:
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ProcessingError(f"--params {p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProcessingError(f"--params {p}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise ProcessingError(f"--params {p}: not JSON (line {exc.lineno} column {exc.colno}: {exc.msg})") from None
    if not isinstance(data, dict):
        raise ProcessingError(f"--params {p}: expected a JSON object of parameter: value")
    data.pop("_comment", None)
    return make_params(data, where=f"--params {p}")


def save_params(params: Params, path: str | Path, comment: str | None = None) -> Path:
    p = Path(path)
    doc = ({"_comment": comment} if comment else {}) | params.model_dump()
    p.write_text(json.dumps(doc, indent=2) + "\n")
    return p
