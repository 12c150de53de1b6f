"""What each device sees at trigger i: colour (flash lit), ToF distance/amplitude, RGB-D depth camera.

    r = render_trigger(scene, i)
    r.rigs["rig0"].colour          # (480, 1280, 3) uint8 RGB
    r.rigs["rig0"].tof_distance    # (50, 64) float32 m; -1.0 = invalid (amplitude too low), rows 48-49 = -1
    r.rigs["rig0"].tof_amplitude   # (50, 64) float32; rows 48-49 = 0
    r.depth_rgb, r.depth_levels    # (960, 1280, 3) uint8, (235, 237) uint8 (0 = out of range)
    r.truth.rigs["rig0"].colour_depth / colour_leaf_id / colour_kind / tof_depth / tof_leaf_id
    r.truth.rigs["rig0"].labels (QR sightings), .leaves (visible vs projected pixels per leaf)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.models import COLOUR_HEIGHT, COLOUR_WIDTH, TOF_ROWS, TOF_VALID_ROWS, TOF_WIDTH
from rigd.sim import noise as nz
from rigd.sim.labels import print_labels
from rigd.sim.mesh import Kind
from rigd.sim.raster import Pinhole, Raster, rasterise
from rigd.sim.scene import Scene
from rigd.sim.truth import DepthCamTruth, LabelSighting, LeafSighting, RigTruth, TriggerTruth, label_sightings, leaf_sightings

TOF_INVALID_M = -1.0  # distance of a pixel whose amplitude is below CameraParams.tof_min_amplitude
DEPTH_RGB_SHAPE = (960, 1280)
DEPTH_SHAPE = (235, 237)  # rows, cols


# -- cameras -----------------------------------------------------------------------------------
def colour_camera(scene: Scene, rig: int, trigger: int) -> Pinhole:
    f = scene.trolley.rigs[rig].camera.f
    return Pinhole(f, (COLOUR_WIDTH - 1) / 2, (COLOUR_HEIGHT - 1) / 2, COLOUR_WIDTH, COLOUR_HEIGHT,
                   scene.colour_centre(rig, trigger))


def tof_camera(scene: Scene, rig: int, trigger: int) -> Pinhole:
    """The 64 x 48 optical part of the ToF image (rows 48, 49 are appended unlit)."""
    f = scene.trolley.rigs[rig].camera.tof_f
    return Pinhole(f, (TOF_WIDTH - 1) / 2, (TOF_VALID_ROWS - 1) / 2, TOF_WIDTH, TOF_VALID_ROWS,
                   scene.tof_centre(rig, trigger))


def depth_rgb_camera(scene: Scene, trigger: int) -> Pinhole:
    d = scene.trolley.depthcam
    h, w = DEPTH_RGB_SHAPE
    return Pinhole(d.rgb_f, (w - 1) / 2, (h - 1) / 2, w, h, scene.depthcam_centre(trigger))


def depth_camera(scene: Scene, trigger: int) -> Pinhole:
    d = scene.trolley.depthcam
    h, w = DEPTH_SHAPE
    return Pinhole(d.depth_f, (w - 1) / 2, (h - 1) / 2, w, h, scene.depthcam_centre(trigger))


# -- surfaces ----------------------------------------------------------------------------------
@dataclass
class Surface:
    """Per-pixel geometry of one rasterised view."""

    t: np.ndarray  # (H, W) soup index, T = background
    Z: np.ndarray  # depth, cm
    X: np.ndarray
    Y: np.ndarray
    cos: np.ndarray  # |cos| between the surface normal and the ray to the camera
    dist: np.ndarray  # distance camera -> surface, cm
    kind: np.ndarray  # (H, W) uint8
    obj: np.ndarray  # (H, W) int32
    specular: np.ndarray | None = None  # greenhouse colour views: bool, highlights add >= 20 grey levels
    normal: tuple | None = field(default=None, repr=False)  # (n0, n1, n2) per pixel, as wound in the mesh
    away: np.ndarray | None = field(default=None, repr=False)  # greenhouse: bool, that normal faces away


def surface(scene: Scene, cam: Pinhole) -> Surface:
    s = scene.soup
    col = s.columns
    ras: Raster = rasterise(s.tris, s.normal, cam, scene.params.background_z_cm)
    T = len(s.tris)
    t = ras.tri.astype(np.intp)  # intp once: every np.take below would convert int32 again
    t[t < 0] = T
    Z = 1.0 / ras.inv_z
    dx, dy = cam.rays()
    dxg, dyg = dx[None, :], dy[:, None]
    X = dxg * Z
    X += np.float32(cam.centre[0])
    Y = dyg * Z
    Y += np.float32(cam.centre[1])
    inv_len = 1.0 / np.sqrt(dxg * dxg + dyg * dyg + 1.0)
    n = tuple(np.take(col[f"n{i}"], t) for i in range(3))
    cos = n[0] * dxg
    cos += n[1] * dyg
    cos += n[2]
    away = (cos > 0) if scene.look is not None else None  # the normal points away from the camera
    np.abs(cos, out=cos)
    cos *= inv_len
    return Surface(t, Z, X, Y, cos, Z / inv_len, np.take(s.kind, t), np.take(s.object_id, t),
                   normal=n, away=away)


def _irradiance(scene: Scene, sf: Surface) -> np.ndarray:
    """Flash at the camera (cosine, 1/d^2) plus an optional sunlight gradient brighter up high."""
    p, tr = scene.params, scene.trolley
    e = np.zeros(sf.Z.shape, np.float32)
    if tr.flash:
        e += sf.cos * (np.float32(p.flash_ref_cm) / sf.dist) ** 2
    if tr.sunlight > 0:
        height = np.clip(-sf.Y / np.float32(300.0), 0.0, 1.0)
        e += np.float32(tr.sunlight) * (np.float32(0.1) + np.float32(0.6) * height)
    return e


def _colour_image(scene: Scene, cam: Pinhole, noise_sigma: float, rng, trigger: int = 0) -> tuple[np.ndarray, Surface]:
    """Grey-level = 255 x albedo x texture x irradiance (+ noise): albedo per channel, the rest shared."""
    s = scene.soup
    col = s.columns
    sf = surface(scene, cam)
    if scene.look is not None:
        from rigd.sim.effects import colour_image

        img, sf.specular = colour_image(scene, cam, sf, rng, trigger)
        return img, sf
    g = _irradiance(scene, sf)
    g *= np.float32(255.0)
    tex = g.copy()
    m = np.take(s.textured, sf.t)  # only textured surfaces pay for the lookup (the background is plain)
    if m.any():
        tm = sf.t[m]
        tex[m] *= nz.sample_tile(scene.texture, sf.X[m], sf.Y[m], np.take(col["tex_x"], tm), np.take(col["tex_y"], tm))
    val = np.empty(sf.Z.shape + (3,), np.float32)
    for c in range(3):
        np.multiply(np.take(col[f"a{c}"], sf.t), tex, out=val[..., c])
    print_labels(scene, sf, g, val)
    if rng is not None and noise_sigma > 0:
        noise = nz.bank_noise(scene.noise_bank, rng, val.shape)
        val += np.float32(noise_sigma) * noise
    val += np.float32(0.5)  # round to nearest on the cast below
    np.clip(val, 0, 255, out=val)
    return val.astype(np.uint8), sf


def leaf_ids(sf: Surface) -> np.ndarray:
    return np.where(sf.kind == Kind.LEAF, sf.obj, 0).astype(np.int32)


# -- per device --------------------------------------------------------------------------------
def render_colour(scene: Scene, rig: int, trigger: int, noise: bool = True) -> tuple[np.ndarray, Surface]:
    cam_p = scene.trolley.rigs[rig].camera
    rng = nz.rng_for(scene.seed, trigger, rig, nz.STREAM_COLOUR) if noise else None
    return _colour_image(scene, colour_camera(scene, rig, trigger), cam_p.colour_noise, rng, trigger)


def _supersampled(cam: Pinhole, k: int) -> Pinhole:
    """k x k samples per pixel (k odd): sample (u, v) of pixel (x, y) at u = k x + (k - 1) / 2 + j."""
    c = (k - 1) / 2
    return Pinhole(cam.f * k, cam.cx * k + c, cam.cy * k + c, cam.width * k, cam.height * k, cam.centre)


def _centre_samples(sf: Surface, k: int) -> Surface:
    c = (k - 1) // 2
    return Surface(*(a[c::k, c::k] for a in (sf.t, sf.Z, sf.X, sf.Y, sf.cos, sf.dist, sf.kind, sf.obj)),
                   normal=tuple(a[c::k, c::k] for a in sf.normal),
                   away=None if sf.away is None else sf.away[c::k, c::k])


def _pixel_mean(a: np.ndarray, k: int) -> np.ndarray:
    h, w = a.shape[0] // k, a.shape[1] // k
    return a.reshape(h, k, w, k).mean(axis=(1, 3))


def render_tof(scene: Scene, rig: int, trigger: int, noise: bool = True):
    """(distance m, amplitude, Surface of the 48 optical rows at the pixel centres).

    Each pixel integrates k x k samples (``SceneParams.tof_supersample``): the
    amplitude is their mean and the distance their amplitude-weighted mean, so
    pixels straddling a leaf edge get the in-between ("flying") distances a real
    ToF camera reports. The truth (leaf ids, depth) is the pixel-centre sample.
    """
    cp = scene.trolley.rigs[rig].camera
    k = scene.params.tof_supersample
    cam = tof_camera(scene, rig, trigger)
    sfs = surface(scene, _supersampled(cam, k) if k > 1 else cam)
    amp_s = scene.params.tof_amp_at_1m * scene.soup.ir_albedo[sfs.t] * sfs.cos * (100.0 / sfs.dist) ** 2
    z_s = cp.tof_model().tof_from_z(sfs.Z)
    if k > 1:
        amp = _pixel_mean(amp_s, k)
        z_m = _pixel_mean(amp_s * z_s, k) / np.maximum(amp, 1e-12)
        sf = _centre_samples(sfs, k)
    else:
        amp, z_m, sf = amp_s, z_s, sfs
    if scene.look is not None:
        from rigd.sim.effects import tof_artefacts

        amp, z_m, gain = tof_artefacts(scene, rig, trigger, z_s, k, amp, z_m, sf, noise)
    if noise:
        rng = nz.rng_for(scene.seed, trigger, rig, nz.STREAM_TOF)
        n1, n2 = rng.standard_normal((2,) + amp.shape)
        sigma = cp.tof_noise_m * z_m**2 * np.sqrt(cp.tof_amp_ref / np.maximum(amp, 1.0)) * (1.0 + scene.trolley.sunlight)
        if scene.look is not None:
            sigma = sigma * gain
        z_m = z_m + sigma * n1
        amp = amp * (1.0 + 0.02 * n2)
    dist = np.where(amp < cp.tof_min_amplitude, TOF_INVALID_M, z_m)
    pad = TOF_ROWS - TOF_VALID_ROWS
    dist = np.vstack([dist, np.full((pad, TOF_WIDTH), TOF_INVALID_M)]).astype(np.float32)
    amp = np.vstack([amp, np.zeros((pad, TOF_WIDTH))]).astype(np.float32)
    return dist, amp, sf


def render_depthcam(scene: Scene, trigger: int, noise: bool = True):
    """(rgb (960,1280,3) uint8, levels (235,237) uint8, rgb Surface, depth Surface)."""
    d = scene.trolley.depthcam
    sigma = scene.trolley.rigs[0].camera.colour_noise
    rng = nz.rng_for(scene.seed, trigger, 255, nz.STREAM_DEPTH_RGB) if noise else None
    rgb, sf_rgb = _colour_image(scene, depth_rgb_camera(scene, trigger), sigma, rng, trigger)
    sf_d = surface(scene, depth_camera(scene, trigger))
    lv = (10.0 * sf_d.Z - d.depth_offset_mm) / d.depth_mm_per_level
    if noise and scene.params.depth_noise_levels > 0:
        lv = lv + scene.params.depth_noise_levels * nz.rng_for(scene.seed, trigger, 255, nz.STREAM_DEPTH).standard_normal(lv.shape)
    lv = np.rint(lv)
    levels = np.where((lv >= 1) & (lv <= 255), lv, 0).astype(np.uint8)
    return rgb, levels, sf_rgb, sf_d


# -- one trigger -------------------------------------------------------------------------------
@dataclass
class RigImages:
    colour: np.ndarray
    tof_distance: np.ndarray
    tof_amplitude: np.ndarray


@dataclass
class TriggerRender:
    index: int
    shift_cm: float
    rigs: dict[str, RigImages]
    depth_rgb: np.ndarray | None
    depth_levels: np.ndarray | None
    truth: TriggerTruth = field(repr=False)


def render_rig(scene: Scene, rig: int, trigger: int, noise: bool = True) -> tuple[RigImages, RigTruth]:
    colour, sf_c = render_colour(scene, rig, trigger, noise)
    dist, amp, sf_t = render_tof(scene, rig, trigger, noise)
    pad = TOF_ROWS - TOF_VALID_ROWS
    tof_depth = np.vstack([sf_t.Z, np.zeros((pad, TOF_WIDTH), np.float32)])
    tof_leaf = np.vstack([leaf_ids(sf_t), np.zeros((pad, TOF_WIDTH), np.int32)])
    cam = colour_camera(scene, rig, trigger)
    colour_leaf = leaf_ids(sf_c)
    truth = RigTruth(
        colour_depth=sf_c.Z,
        colour_leaf_id=colour_leaf,
        colour_kind=sf_c.kind,
        tof_depth=tof_depth,
        tof_leaf_id=tof_leaf,
        labels=label_sightings(scene, cam, sf_c.kind, sf_c.obj),
        leaves=leaf_sightings(scene, cam, colour_leaf),
        colour_specular=sf_c.specular,
    )
    return RigImages(colour, dist, amp), truth


def render_trigger(scene: Scene, trigger: int, depthcam: bool = True, noise: bool = True,
                   rigs: list[int] | None = None) -> TriggerRender:
    """Render every rig (or ``rigs``) and, if asked, the depth camera at trigger ``trigger``."""
    out, truths = {}, {}
    for r in (range(len(scene.trolley.rigs)) if rigs is None else rigs):
        name = scene.trolley.rigs[r].name
        out[name], truths[name] = render_rig(scene, r, trigger, noise)
    rgb = levels = None
    dtruth = None
    if depthcam:
        rgb, levels, sf_rgb, sf_d = render_depthcam(scene, trigger, noise)
        dtruth = DepthCamTruth(depth=sf_d.Z, leaf_id=leaf_ids(sf_d),
                               labels=label_sightings(scene, depth_rgb_camera(scene, trigger), sf_rgb.kind, sf_rgb.obj))
    truth = TriggerTruth(trigger, scene.shift_cm(trigger), truths, dtruth)
    return TriggerRender(trigger, scene.shift_cm(trigger), out, rgb, levels, truth)


__all__ = [
    "render_trigger", "render_rig", "render_colour", "render_tof", "render_depthcam", "colour_camera", "tof_camera",
    "depth_camera", "depth_rgb_camera", "TriggerRender", "RigImages", "LabelSighting", "LeafSighting", "TOF_INVALID_M",
]
