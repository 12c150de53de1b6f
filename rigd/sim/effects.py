"""Light and sensor effects of the ``greenhouse`` preset (``clean`` never calls this module).

Colour: flash as in ``clean`` + direct sun (shadow map from the sun, sun flecks that
drift and clouds that change strength between triggers) + skylight; leaves lit from
behind transmit a little; Blinn-Phong highlights of the flash and the sun on waxy
leaves, fruits and pipes (view dependent); lighter veins on the leaves; cos^4
vignetting; thin-lens defocus; horizontal motion blur; a Bayer mosaic with shot and
read noise, demosaiced by OpenCV. ToF: flying pixels at depth edges, diffuse
multipath, sunlight raising the noise, interference between rigs sharing a
modulation frequency and time slot.

The truth (masks, depth) is untouched: it is the pinhole geometry at pixel centres.
"""

from __future__ import annotations

import numpy as np

from rigd.sim import noise as nz
from rigd.sim.labels import print_labels
from rigd.sim.mesh import Kind
from rigd.sim.raster import Pinhole, rasterise

SPECULAR_BY_KIND = {Kind.LEAF: 1.0, Kind.FRUIT: 1.6, Kind.PIPE: 0.6, Kind.FLOOR: 0.25, Kind.POST: 0.35}
TRANSMITTANCE = 0.15  # share of the sun a leaf lit from behind passes to its camera-side face
SHADOW_TEXEL_CM = 0.6
SHADOW_TEXELS_MAX = 6e6
SHADOW_BIAS_CM = 1.5
FLECK_TEXEL_CM = 0.5
FLASH_SHADOW_RANGE_CM = 160.0  # only triangles nearer than this cast flash shadows (beyond, the flash is weak)
FLASH_MAP_SCALE = 4  # the flash's shadow map has 1/4 of the colour camera's resolution
FLASH_NEAR_CM = 40.0  # nearest surface the flash's shadow map must still cover
SPECULAR_PIXEL_LEVELS = 20.0  # a colour pixel counts as specular when highlights add this many grey levels
VEIN_SPACING_CM, MIDRIB_HALF_CM, VEIN_HALF_CM = 1.8, 0.12, 0.07
MULTIPATH_SIGMA_PX = 6.0
INTERFERENCE_HEIGHT_CM = 75.0  # foreign light falls off as 1 / (1 + (height difference / this)^2)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


class LookState:
    """Per-scene state of the effects: sun direction and shadow map, fleck tile, per-triangle coefficients."""

    def __init__(self, scene):
        self.scene = scene
        gh = scene.look
        s = scene.soup
        rng = nz.rng_for(scene.seed, 7)
        el = np.radians(rng.uniform(*gh.sun_elevation_deg))
        az = rng.uniform(0, 2 * np.pi)
        self.sun = np.array([np.cos(el) * np.cos(az), -np.sin(el), np.cos(el) * np.sin(az)])  # towards the sun
        drift = rng.uniform(0, 2 * np.pi)
        self.drift = gh.fleck_drift_cm * np.array([np.cos(drift), np.sin(drift)])
        self.fleck = _fleck_tile(scene.seed, gh.fleck_cover)
        ks = np.zeros(len(s.kind), np.float32)
        for kind, k in SPECULAR_BY_KIND.items():
            ks[s.kind == kind] = k * gh.specular
        self.ks = ks
        self.transmits = (s.kind == Kind.LEAF) | (s.kind == Kind.BACK_ROW)
        self.albedo_flat = np.ascontiguousarray(s.albedo.ravel())  # index 3 t + channel
        self.wall_tile = np.ascontiguousarray(scene.texture.ravel() ** 3)  # more contrast for the far rows
        self.uv_maps, self.has_uv = _leaf_uv_maps(scene)
        self.flash_casters = np.flatnonzero(s.tris[:, :, 2].min(1) < FLASH_SHADOW_RANGE_CM)
        ct = s.tris[self.flash_casters]
        # x_min, x_max, y_min, y_max, z_max per caster: conservative frustum test in flash_lit
        self.caster_box = np.stack([ct[:, :, 0].min(1), ct[:, :, 0].max(1), ct[:, :, 1].min(1), ct[:, :, 1].max(1),
                                    ct[:, :, 2].max(1)], 1)
        self._shadow_map(s.tris, s.normal)
        self._cache: dict = {}  # per camera geometry: vignetting, half-vector norms

    # -- sun ------------------------------------------------------------------------------------
    def _shadow_map(self, tris, normals) -> None:
        d = -self.sun  # direction the light travels
        helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = _unit(np.cross(d, helper))
        e2 = np.cross(d, e1)
        self.rot = np.stack([e1, e2, d])  # world -> sun frame (rows)
        if len(tris) == 0:
            self.shadow = None
            return
        rt = tris @ self.rot.T
        lo, hi = rt.reshape(-1, 3).min(0), rt.reshape(-1, 3).max(0)
        texel = max(SHADOW_TEXEL_CM, float(np.sqrt((hi[0] - lo[0]) * (hi[1] - lo[1]) / SHADOW_TEXELS_MAX)))
        w, h = int((hi[0] - lo[0]) / texel) + 3, int((hi[1] - lo[1]) / texel) + 3
        far = 1e5  # a distant pinhole is orthographic to 0.5 %
        cam = Pinhole(far / texel, (w - 1) / 2, (h - 1) / 2, w, h,
                      (float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2, float(lo[2]) - far))
        ras = rasterise(rt, normals @ self.rot.T, cam, background_z=float(hi[2] - lo[2]) + 2 * far)
        self.shadow = (cam, (1.0 / ras.inv_z).astype(np.float32))

    def lit(self, X, Y, Z) -> np.ndarray:
        """1 where world points (1-D arrays) see the sun, else 0 (nearest texel of the shadow map's depth test)."""
        if self.shadow is None:
            return np.ones(np.shape(X), np.float32)
        cam, depth = self.shadow
        r = self.rot.astype(np.float32)
        pz = (r[2, 0] * X + r[2, 1] * Y + r[2, 2] * Z) - np.float32(cam.centre[2])
        s = np.float32(cam.f) / pz
        u = (r[0, 0] * X + r[0, 1] * Y + r[0, 2] * Z - np.float32(cam.centre[0])) * s + np.float32(cam.cx + 0.5)
        v = (r[1, 0] * X + r[1, 1] * Y + r[1, 2] * Z - np.float32(cam.centre[1])) * s + np.float32(cam.cy + 0.5)
        i = np.clip(u, 0, cam.width - 1).astype(np.intp)
        i += np.clip(v, 0, cam.height - 1).astype(np.intp) * cam.width
        return (np.take(depth.ravel(), i) >= pz - np.float32(SHADOW_BIAS_CM)).astype(np.float32)

    def sun_strength(self, sf, trigger: int) -> np.ndarray:
        """Direct-sun irradiance (before the cosine) on a view's surfaces in trigger ``trigger``."""
        gh = self.scene.look
        rng = nz.rng_for(self.scene.seed, trigger, 0, nz.STREAM_SUN)  # one sky per trigger, shared by all rigs
        cloud = 1.0 - gh.cloud_variation * rng.uniform()
        jitter = rng.normal(0.0, gh.fleck_jitter_cm, 2)
        ox = self.drift[0] * trigger + jitter[0]
        oy = self.drift[1] * trigger + jitter[1]
        out = np.zeros(sf.Z.shape, np.float32)
        m = sf.kind != Kind.BACKGROUND  # the far wall stays in the roof's shade
        X, Y = sf.X[m], sf.Y[m]
        # nearest texel: the fleck tile is smooth (blobs of ~10 cm with soft edges) at FLECK_TEXEL_CM
        k = np.float32(1.0 / FLECK_TEXEL_CM)
        ix = ((X + np.float32(ox)) * k).astype(np.int32) & (nz.TILE - 1)
        iy = ((Y + np.float32(oy)) * k).astype(np.int32) & (nz.TILE - 1)
        iy *= nz.TILE
        iy += ix
        fl = np.take(self.fleck.ravel(), iy)
        sunny = fl > 0
        idx = np.flatnonzero(m)[sunny]
        fl = fl[sunny]
        fl *= self.lit(X[sunny], Y[sunny], sf.Z.ravel()[idx])
        out.ravel()[idx] = np.float32(gh.sun * cloud) * fl
        return out

    def flash_lit(self, cam: Pinhole, sf) -> np.ndarray:
        """1 where the flash (beside the camera, ``flash_offset_cm``) reaches a view's surfaces, else 0."""
        ox, oy = self.scene.look.flash_offset_cm
        out = np.ones(sf.Z.shape, np.float32)
        if ox == 0 and oy == 0:
            return out  # a flash on the optical axis lights everything the camera sees
        s = self.scene.soup
        f = cam.f / FLASH_MAP_SCALE
        mx, my = int(abs(ox) * f / FLASH_NEAR_CM) + 4, int(abs(oy) * f / FLASH_NEAR_CM) + 4
        w, h = -(-cam.width // FLASH_MAP_SCALE) + 2 * mx, -(-cam.height // FLASH_MAP_SCALE) + 2 * my
        c = cam.centre
        fc = Pinhole(f, (w - 1) / 2, (h - 1) / 2, w, h, (c[0] + ox, c[1] + oy, c[2]))
        # casters: near triangles inside the flash map's view (x from the min-Z corner bounds the triangle)
        near = self.flash_casters
        half = (w / 2 + 2) / f
        cx_, cy_ = fc.centre[0], fc.centre[1]
        ok = ((self.caster_box[:, 1] >= cx_ - half * self.caster_box[:, 4])
              & (self.caster_box[:, 0] <= cx_ + half * self.caster_box[:, 4])
              & (self.caster_box[:, 3] >= cy_ - (h / 2 + 2) / f * self.caster_box[:, 4])
              & (self.caster_box[:, 2] <= cy_ + (h / 2 + 2) / f * self.caster_box[:, 4]))
        ids = near[ok]
        ras = rasterise(s.tris[ids], s.normal[ids], fc, self.scene.params.background_z_cm)
        m = sf.kind != Kind.BACKGROUND
        Z = sf.Z[m]
        inv = np.float32(f) / Z
        u = (sf.X[m] - np.float32(fc.centre[0])) * inv + np.float32(fc.cx + 0.5)
        v = (sf.Y[m] - np.float32(fc.centre[1])) * inv + np.float32(fc.cy + 0.5)
        i = np.clip(u, 0, w - 1).astype(np.intp)
        i += np.clip(v, 0, h - 1).astype(np.intp) * w
        seen = np.take(ras.inv_z.ravel(), i)  # 1/Z of what the flash hits first along that ray
        out[m] = (Z * seen <= np.float32(1.0) + np.float32(0.01) + np.float32(SHADOW_BIAS_CM) / Z).astype(np.float32)
        return out

    def half_vector_norm(self, cam: Pinhole) -> np.ndarray:
        """Per pixel 1 / |V + L| (V the unit vector to the camera, L to the sun)."""
        key = ("h", cam.f, cam.cx, cam.cy, cam.width, cam.height)
        if key not in self._cache:
            dx, dy = cam.rays()
            dxg, dyg = dx[None, :], dy[:, None]
            vl = -(dxg * self.sun[0] + dyg * self.sun[1] + self.sun[2]) / np.sqrt(dxg * dxg + dyg * dyg + 1.0)
            self._cache[key] = (1.0 / np.sqrt(np.maximum(2.0 + 2.0 * vl, 1e-6))).astype(np.float32)
        return self._cache[key]

    def bayer_channel(self, shape) -> np.ndarray:
        """(H, W) intp colour of each sensor pixel, RGGB: 0 red, 1 green, 2 blue."""
        key = ("b",) + tuple(shape)
        if key not in self._cache:
            c = np.ones(shape, np.intp)
            c[0::2, 0::2] = 0
            c[1::2, 1::2] = 2
            self._cache[key] = c
        return self._cache[key]

    def vignette(self, cam: Pinhole) -> np.ndarray:
        """Per pixel exposure x vignetting (cos^4 fall-off, scaled by ``vignetting``)."""
        key = ("v", cam.f, cam.cx, cam.cy, cam.width, cam.height)
        if key not in self._cache:
            dx, dy = cam.rays()
            r2 = dx[None, :] ** 2 + dy[:, None] ** 2
            cos4 = (1.0 / (1.0 + r2)) ** 2
            gh = self.scene.look
            self._cache[key] = (gh.exposure * (1.0 - gh.vignetting * (1.0 - cos4))).astype(np.float32)
        return self._cache[key]


def _fleck_tile(seed: int, cover: float) -> np.ndarray:
    """Periodic 0..1 pattern of sun flecks and shade (FLECK_TEXEL_CM texels), ``cover`` of it in shade."""
    import cv2

    n = nz.rng_for(seed, 97).standard_normal((nz.TILE, nz.TILE)).astype(np.float32)
    big = cv2.GaussianBlur(np.pad(n, 80, mode="wrap"), (0, 0), 9.0 / FLECK_TEXEL_CM)[80:-80, 80:-80]
    big /= big.std() + 1e-9
    thr = float(np.quantile(big, cover))
    return np.clip((big - thr) / 0.6 + 0.5, 0.0, 1.0).astype(np.float32)


def _leaf_uv_maps(scene) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per soup triangle, the affine map world point -> leaf (along, across) cm: uv = G P + c; and which have one."""
    T = len(scene.soup.tris)
    cols = {k: np.zeros(T + 1, np.float32) for k in ("gu0", "gu1", "gu2", "cu", "gv0", "gv1", "gv2", "cv")}
    has = np.zeros(T + 1, bool)
    start = 0
    for m in scene.meshes:
        keep = m.kept()
        n = int(keep.sum())
        if m.uv is not None and n:
            f = m.faces[keep]
            P, U = m.vertices[f], m.uv[f]  # (n, 3, 3), (n, 3, 2)
            E = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], 2)  # (n, 3, 2)
            pinv = np.linalg.solve(np.einsum("nij,nik->njk", E, E), np.transpose(E, (0, 2, 1)))  # (n, 2, 3)
            D = np.stack([U[:, 1] - U[:, 0], U[:, 2] - U[:, 0]], 2)  # (n, 2, 2)
            G = D @ pinv  # (n, 2, 3)
            c = U[:, 0] - np.einsum("nij,nj->ni", G, P[:, 0])
            sl = slice(start, start + n)
            for i in range(3):
                cols[f"gu{i}"][sl], cols[f"gv{i}"][sl] = G[:, 0, i], G[:, 1, i]
            cols["cu"][sl], cols["cv"][sl] = c[:, 0], c[:, 1]
            has[sl] = True
        start += n
    return cols, has


def _veins(st: LookState, sf, m: np.ndarray) -> np.ndarray:
    """Brightness factor of leaf pixels ``m``: a lighter midrib and lateral veins at 45 degrees."""
    tm = sf.t[m]
    X, Y, Z = sf.X[m], sf.Y[m], sf.Z[m]
    c = st.uv_maps
    u = np.take(c["gu0"], tm) * X + np.take(c["gu1"], tm) * Y + np.take(c["gu2"], tm) * Z + np.take(c["cu"], tm)
    v = np.abs(np.take(c["gv0"], tm) * X + np.take(c["gv1"], tm) * Y + np.take(c["gv2"], tm) * Z + np.take(c["cv"], tm))
    q = (u + v) / np.float32(VEIN_SPACING_CM)
    d = np.abs(q - np.round(q)) * np.float32(VEIN_SPACING_CM)
    vein = np.exp(-((v / np.float32(MIDRIB_HALF_CM)) ** 2)) + np.float32(0.5) * np.exp(-((d / np.float32(VEIN_HALF_CM)) ** 2))
    return np.float32(1.0) + np.float32(st.scene.look.vein_contrast) * vein


class _Half:
    """Every other pixel of a view's surface: the shadow maps and flecks are coarser than that anyway."""

    def __init__(self, sf):
        self.X, self.Y, self.Z, self.kind = (a[::2, ::2] for a in (sf.X, sf.Y, sf.Z, sf.kind))


def _full(half: np.ndarray, shape) -> np.ndarray:
    return np.repeat(np.repeat(half, 2, axis=0), 2, axis=1)[: shape[0], : shape[1]]


def _shade(scene, cam: Pinhole, sf, trigger: int):
    """(irradiance E, specular S) of one view: flash, sun (with transmission), sky; Blinn-Phong highlights."""
    st, gh, tr, p = scene.effects, scene.look, scene.trolley, scene.params
    n0, n1, n2 = sf.normal
    # leaves are two-sided: flip each normal to face the camera (sgn), so n.V = sf.cos
    sgn = np.where(sf.away, np.float32(-1.0), np.float32(1.0))
    L = st.sun.astype(np.float32)
    nl = n0 * L[0]
    nl += n1 * L[1]
    nl += n2 * L[2]
    nl *= sgn
    fall = (np.float32(p.flash_ref_cm) / sf.dist) ** 2
    if tr.flash:
        fall *= _full(st.flash_lit(cam, _Half(sf)), sf.Z.shape)
        E = sf.cos * fall
    else:
        E = np.zeros(sf.Z.shape, np.float32)
    if tr.sunlight > 0:  # the clean preset's ambient gradient, if asked for as well
        E += np.float32(tr.sunlight) * (np.float32(0.1) + np.float32(0.6) * np.clip(-sf.Y / np.float32(300.0), 0, 1))
    sun = _full(st.sun_strength(_Half(sf), trigger), sf.Z.shape)
    back = np.take(st.transmits, sf.t)
    E += sun * np.where(nl > 0, nl, np.where(back, np.float32(-TRANSMITTANCE) * nl, np.float32(0.0)))
    E += np.float32(gh.sky) * (np.float32(0.6) - np.float32(0.4) * sgn * n1)  # Y is down: facing up -> brighter
    E[sf.kind == Kind.BACKGROUND] += np.float32(gh.wall_light)  # its colour: colour_image
    ks = np.take(st.ks, sf.t)
    S = np.zeros(sf.Z.shape, np.float32)
    m = ks > 0
    if m.any():
        shin = np.float32(gh.shininess)
        c = sf.cos[m]
        spec = c**shin * fall[m] if tr.flash else np.zeros(c.shape, np.float32)  # flash at the camera: H = V
        # sun: n.H = (n.V + n.L) / |V + L|, and |V + L| depends on the pixel only
        hv = np.broadcast_to(st.half_vector_norm(cam), sf.Z.shape)[m]
        nlm = nl[m]
        nh = np.clip((c + nlm) * hv, 0, 1)
        spec += sun[m] * (nlm > 0) * nh**shin
        S[m] = ks[m] * spec
    return E, S


def colour_image(scene, cam: Pinhole, sf, rng, trigger: int) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8 image, bool mask of specular pixels) for one greenhouse view.

    Everything after shading works on the Bayer mosaic (one colour per pixel, as the
    sensor sees it): a third of the work of full RGB. Blurs run on its four colour
    planes at half resolution.
    """
    import cv2

    st, gh = scene.effects, scene.look
    s = scene.soup
    col = s.columns
    E, S = _shade(scene, cam, sf, trigger)
    refl = np.ones(sf.Z.shape, np.float32)
    m = np.take(s.textured, sf.t)
    if m.any():
        tm = sf.t[m]
        refl[m] = nz.sample_tile(scene.texture, sf.X[m], sf.Y[m], np.take(col["tex_x"], tm), np.take(col["tex_y"], tm))
    S *= refl * refl  # the wax is not a mirror: highlights break up with the surface texture
    leaf = sf.kind == Kind.LEAF
    if leaf.any():
        r = refl[leaf]
        r -= np.float32(1.0)
        r *= np.float32(gh.leaf_texture)
        r += np.float32(1.0)
        refl[leaf] = r
        veined = leaf & np.take(st.has_uv, sf.t)
        if veined.any():
            refl[veined] *= _veins(st, sf, veined)
    g = E * np.float32(255.0)
    chan = st.bayer_channel(sf.Z.shape)  # 0 R, 1 G, 2 B per pixel (RGGB)
    mosaic = np.take(st.albedo_flat, sf.t * 3 + chan)
    mosaic *= g
    mosaic *= refl
    bg = sf.kind == Kind.BACKGROUND
    if bg.any():  # beyond the next row: more rows, a coarse green texture (5x the leaf texture's scale)
        k = np.float32(nz.TEXELS_PER_CM / 5.0)
        ix = (sf.X[bg] * k).astype(np.int32) & (nz.TILE - 1)
        iy = (sf.Y[bg] * k).astype(np.int32) & (nz.TILE - 1)
        iy *= nz.TILE
        iy += ix
        wall = g[bg] * np.take(st.wall_tile, iy)
        mosaic[bg] = wall * np.take(np.asarray(gh.wall_albedo, np.float32), chan[bg])
    print_labels(scene, sf, g, mosaic)
    spec = S * np.float32(255.0)
    mosaic += spec
    mosaic *= st.vignette(cam)
    planes = _planes(mosaic)
    planes = _defocus(planes, sf.Z[::2, ::2], cam, gh)
    if gh.motion_blur_px > 0:
        a = gh.motion_blur_px / 4.0  # [a, 1, a] over half-resolution planes: length motion_blur_px / 2
        kern = np.array([[a, 1.0, a]], np.float32) / np.float32(1.0 + 2.0 * a)
        planes = cv2.filter2D(planes, -1, kern, borderType=cv2.BORDER_REFLECT)
    return _bayer(_unplanes(planes), gh, rng), spec >= SPECULAR_PIXEL_LEVELS


def _planes(mosaic: np.ndarray) -> np.ndarray:
    """(H, W) RGGB mosaic -> (H/2, W/2, 4) planes R, G1, G2, B."""
    H, W = mosaic.shape
    return np.ascontiguousarray(mosaic.reshape(H // 2, 2, W // 2, 2).transpose(0, 2, 1, 3).reshape(H // 2, W // 2, 4))


def _unplanes(planes: np.ndarray) -> np.ndarray:
    h, w, _ = planes.shape
    return np.ascontiguousarray(planes.reshape(h, w, 2, 2).transpose(0, 2, 1, 3).reshape(2 * h, 2 * w))


def _defocus(planes: np.ndarray, Z: np.ndarray, cam: Pinhole, gh) -> np.ndarray:
    """Thin-lens blur, circle of confusion b = f_px * A * |1/focus - 1/Z| (A = aperture diameter).

    The blur circles here stay below ~3 px, so each pixel blends the sharp image with
    one Gaussian-blurred copy (sigma = the view's largest b / 2.5) in proportion to its b.
    Works on the half-resolution colour planes (``Z`` sampled to match): sigmas halve.
    """
    import cv2

    aperture_cm = gh.lens_focal_mm / 10.0 / gh.f_number
    sigma = np.float32(cam.f * aperture_cm / 2.5 / 2.0) * np.abs(np.float32(1.0 / gh.focus_cm) - 1.0 / Z)
    top = float(sigma.max())
    if top < 0.05:
        return planes
    blurred = cv2.GaussianBlur(planes, (0, 0), top, borderType=cv2.BORDER_REFLECT)
    blurred -= planes
    blurred *= (sigma * np.float32(1.0 / top))[..., None]
    blurred += planes
    return blurred


def _bayer(mosaic: np.ndarray, gh, rng) -> np.ndarray:
    """Shot/read noise on the RGGB mosaic, 8-bit, then OpenCV's demosaicing (its colour fringes included)."""
    import cv2

    if rng is not None:
        sigma = np.sqrt(np.float32(gh.read_noise**2) + np.float32(gh.shot_noise) * np.maximum(mosaic, 0))
        # fresh draws, not windows of the scene's noise bank: two windows of one bank are shifted copies
        # of each other, which a stereo matcher can lock onto where the texture is weak
        sigma *= rng.standard_normal(mosaic.shape, dtype=np.float32)
        mosaic += sigma
    mosaic += np.float32(0.5)
    np.clip(mosaic, 0, 255, out=mosaic)
    return cv2.cvtColor(mosaic.astype(np.uint8), cv2.COLOR_BayerBG2RGB)  # OpenCV's name for this RGGB layout


# -- ToF ---------------------------------------------------------------------------------------
def tof_artefacts(scene, rig: int, trigger: int, z_s: np.ndarray, k: int, amp: np.ndarray, z_m: np.ndarray,
                  sf, noise: bool):
    """(amplitude, distance m, noise-sigma gain) of one ToF image with the greenhouse artefacts.

    ``z_s``: the k x k samples' distances (m), ``amp``/``z_m``: their per-pixel mix, ``sf``: pixel-centre surface.
    """
    import cv2

    from drivers.o3d201.protocol import unambiguous_range_m

    gh, st = scene.look, scene.effects
    rng = nz.rng_for(scene.seed, trigger, rig, nz.STREAM_TOF_FX)
    z_m = z_m.astype(np.float64)
    # flying pixels: an edge pixel's value scatters along the ray, beyond the mixed value
    if noise and k > 1:
        h, w = amp.shape
        zz = z_s.reshape(h, k, w, k)
        spread = zz.max(axis=(1, 3)) - zz.min(axis=(1, 3))
        edge = (spread > 0.05) & (rng.uniform(size=amp.shape) < gh.tof_flying_share)
        z_m = z_m + np.where(edge, spread * gh.tof_flying_spread * rng.standard_normal(amp.shape), 0.0)
    # diffuse multipath: light scattered off large bright surfaces arrives late
    a32 = amp.astype(np.float32)
    blur_a = cv2.GaussianBlur(a32, (0, 0), MULTIPATH_SIGMA_PX, borderType=cv2.BORDER_REFLECT).astype(np.float64)
    blur_az = cv2.GaussianBlur((amp * z_m).astype(np.float32), (0, 0), MULTIPATH_SIGMA_PX,
                               borderType=cv2.BORDER_REFLECT).astype(np.float64)
    a_ind = gh.tof_multipath * blur_a
    z_ind = blur_az / np.maximum(blur_a, 1e-9) + gh.tof_multipath_extra_cm / 100.0
    z_m = (amp * z_m + a_ind * z_ind) / np.maximum(amp + a_ind, 1e-9)
    amp = amp + a_ind
    # interference: another rig on the same frequency and slot adds its light with a beating phase
    rigs = scene.trolley.rigs
    chans = [tuple(gh.tof_channels[i]) if i < len(gh.tof_channels) else (i % 3, 100 + i) for i in range(len(rigs))]
    for j in range(len(rigs)):
        if j == rig or chans[j] != chans[rig]:
            continue
        frac = gh.tof_interference / (1.0 + ((rigs[j].height_cm - rigs[rig].height_cm) / INTERFERENCE_HEIGHT_CM) ** 2)
        beat = nz.rng_for(scene.seed, trigger, min(rig, j), max(rig, j), nz.STREAM_TOF_FX)
        phi0, kx, ky = beat.uniform(0, 2 * np.pi), beat.uniform(-0.08, 0.08), beat.uniform(-0.08, 0.08)
        yy, xx = np.mgrid[0 : amp.shape[0], 0 : amp.shape[1]]
        phase = phi0 + 2 * np.pi * (kx * xx + ky * yy)
        a_f = frac * amp
        freq = chans[rig][0] if chans[rig][0] in (0, 1, 2, 3) else 0
        z_m = z_m + a_f / (amp + a_f) * unambiguous_range_m(freq) / (2 * np.pi) * np.sin(phase)
    # sunlight: background light adds shot noise
    nl = np.abs(sum(sf.normal[i] * np.float32(st.sun[i]) for i in range(3)))
    sun = st.sun_strength(sf, trigger) * nl
    gain = 1.0 + gh.tof_sun_noise * sun.astype(np.float64)
    return amp, z_m, gain
