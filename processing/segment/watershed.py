"""Default leaf detection (``segment_method = "watershed"``): colour interiors, split at necks,
merged by their 3-D surfaces.

Why not eq. 19's depth edges: on the greenhouse preset half of a leaf's pixels have no
disparity and the rest are noisy, so M(d) marks edges all over every leaf and no interior
survives (0 of 6 complete leaves found). Colour edges alone outline the leaves well (flash-lit
leaves against a darker background, shading between overlapping leaves); depth is used where a
region's many pixels can outvote the noise:

1. Plant mask: excess green and brightness (``leaves.plant_mask``), minus the pixels whose
   ``near_win`` window votes farther than the plants (``leaves.near_share`` < 0.5): the green
   wall and the next row, also where their own disparity is missing. A pixel whose own small
   window (``near_local_win``) is mostly near stays (a small leaf before a far background whose
   disparity is valid would be outvoted).
2. Interiors: plant pixels with colour edge ``M(I) < t_int``, opened with a disk of ``open_r``
   (cuts stems and petioles off).
3. Split at necks: the interiors' distance transform, smoothed; each regional maximum deeper
   than ``open_r`` is a marker, and a watershed of the distance from the markers splits two
   leaves that touch through a narrow bridge (overlapping leaves at similar depth). Two markers
   joined by a neck at least ``neck_ratio`` as deep as the lower peak are one region again when
   their colours agree (a big leaf's ragged interior has several peaks).
4. Narrow leaves: the interior opened by the smaller ``narrow_r``, away from every marker,
   components of ``min_px`` that taper (a blade is widest in its middle, a stem is an even strip).
5. Grow back over the plant pixels within ``grow_px`` (``leaves.grow_into``); with ``grow_ridge``
   each segment only up to the ridge of the colour edge between it and what lies beyond
   ``grow_px`` (``grow_to_ridge``): on the greenhouse's green background the fixed ring takes
   background with every leaf (masks of well-found leaves ~10 % too large). Off by default: the
   area stage reads low by about as much with right-sized masks (docs/processing.md).
6. Merge: two segments touching (or 3 px apart, across a vein or a stem crossing the leaf)
   merge when the mean colour edge on their boundary is below ``merge_edge``, their colours
   agree — mean chromaticities (r, g) within ``merge_chroma`` (L1; shading and the flash's
   fall-off leave them, unlike CIELAB's a, b), or the brighter one is a specular highlight of the
   other (less saturated, ``merge_gloss`` brighter, the same body colour C - min(R, G, B) within
   ``merge_hue``; with ``merge_body_any`` the body colour alone: diffuse light adds white, the
   flash scales the body colour, either part may be the brighter or the more saturated) — and one
   robust quadric (``measure.quadric``, seeds 001/002) through both segments' disparities holds
   at least half of each one's own quadric inliers within ``merge_tol`` of it. A segment with
   too few disparities never merges. Merges run weakest boundary first and each keeps the union
   about as convex as its parts (``merge_concave``): two leaves crossing, or a leaf and a patch
   of background, leave notches in the joint hull (a refused pair is asked again once the others
   have joined).
7. Drop the blotchy segments: mean ``|grad log grey|`` 2 px inside the interior above
   ``max_texture`` (the out-of-focus rows behind, whose stereo disparity is often the leaves'
   beside them).
8. Drop the segments whose disparities mostly say farther than the plants (``d_far``).

Why (docs/processing.md, issue 11): on simulated rows (2 plants, rigs 1-2, every other trigger,
the real depth pipeline) the first watershed missed greenhouse leaves split by specular
highlights (the (r, g) test kept the highlight apart) or merged with a crossing neighbour, and
clean leaves narrower than the opening's disk or dropped by a texture figure their own outline
inflated.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage
from skimage.segmentation import watershed

from processing.measure.quadric import eval_quadric, fit_quadric
from processing.params import Params
from processing.segment.leaves import _sobel_mag, colour_edges, green_lit, grow_into, lab_image, near_share, opened

_FIT_PX = 400  # pixels per segment the quadric is fitted on (a random subset: the fit is for a test)
_MIN_VALID = 30  # a segment needs this many pixels with a disparity to have a surface
_LOCAL_NEAR = 0.8  # share of near disparities in the small window that keeps a pixel (most, not half)


def plant_pixels(rgb: np.ndarray, disp: np.ndarray, p: Params, d_far: float | None) -> np.ndarray:
    plant = green_lit(rgb, p.exg_t, p.min_grey)
    if d_far is not None:
        # The wide window outvotes missing or wrong disparities; it also outvotes a small leaf
        # whose own disparities are near but whose window is mostly (validly) far background,
        # so a small window of near disparities keeps a pixel too.
        plant &= (near_share(disp, d_far, p.near_win) >= 0.5) | (near_share(disp, d_far, p.near_local_win) >= _LOCAL_NEAR)
    return plant


def split_at_necks(interior: np.ndarray, open_r: int, neck_ratio: float = 1.0):
    """Label the interiors, one label per distance-transform peak deeper than ``open_r``, and the
    pairs of touching labels joined by a neck at least ``neck_ratio`` as deep as the lower peak
    (a big leaf's ragged interior has several peaks; two leaves touching through a bridge have a
    narrow neck; two overlapping leaves of different colours may have a wide one)."""
    dist = cv2.distanceTransform(interior, cv2.DIST_L2, 5)
    ds = cv2.GaussianBlur(dist, (0, 0), 2.0)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (4 * open_r + 1, 4 * open_r + 1))
    peaks = (ds >= cv2.dilate(ds, k) - 1e-3) & (dist > open_r)
    _, markers = cv2.connectedComponents(peaks.astype(np.uint8), connectivity=8)
    labels = watershed(-ds, markers, mask=interior.astype(bool)).astype(np.int32)
    if neck_ratio >= 1.0 or labels.max() < 2:
        return labels, []
    n = int(labels.max()) + 1
    peak = np.zeros(n, np.float32)
    peak[1:] = ndimage.maximum(ds, labels, np.arange(1, n))
    pairs = []
    for dy, dx in ((0, 1), (1, 0)):
        h, w = labels.shape[0] - dy, labels.shape[1] - dx
        a, b = labels[:h, :w], labels[dy:, dx:]
        m = (a > 0) & (b > 0) & (a != b)
        if not m.any():
            continue
        aa, bb = a[m].astype(np.int64), b[m].astype(np.int64)
        key = np.minimum(aa, bb) * n + np.maximum(aa, bb)
        neck = np.minimum(ds[:h, :w][m], ds[dy:, dx:][m])
        o = np.argsort(key, kind="stable")
        key, neck = key[o], neck[o]
        first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        u, top = key[first], np.maximum.reduceat(neck, first)
        pairs += [(int(q // n), int(q % n)) for q, t in zip(u, top)
                  if t >= neck_ratio * min(peak[q // n], peak[q % n])]
    return labels, pairs


def union_roots(n: int, pairs, accept=None) -> np.ndarray:
    """Root of each of the labels 0..n-1 once each pair (a, b) is joined in order (union-find; the
    first label of a set wins), when ``accept(root_a, root_b)`` (if given) agrees."""
    parent = np.arange(n)

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in pairs:
        ra, rb = find(a), find(b)
        if ra != rb and (accept is None or accept(ra, rb)):
            parent[rb] = ra
    return np.array([find(i) for i in range(n)], np.int32)


def union_labels(labels: np.ndarray, pairs) -> np.ndarray:
    """``labels`` with each pair (a, b) of labels joined."""
    return union_roots(int(labels.max()) + 1, pairs)[labels]


def _boundaries(labels: np.ndarray, edges: np.ndarray) -> dict[tuple[int, int], float]:
    """Mean colour edge over the pixel pairs 1 or 3 px apart that join two segments (a, b), a < b."""
    n = int(labels.max()) + 1
    keys = []
    vals = []
    for dy, dx in ((0, 1), (1, 0), (0, 3), (3, 0)):
        h, w = labels.shape[0] - dy, labels.shape[1] - dx
        a, b = labels[:h, :w], labels[dy:, dx:]
        m = (a > 0) & (b > 0) & (a != b)
        if m.any():
            aa, bb = a[m].astype(np.int64), b[m].astype(np.int64)
            keys.append(np.minimum(aa, bb) * n + np.maximum(aa, bb))
            vals.append(np.maximum(edges[:h, :w][m], edges[dy:, dx:][m]))
    if not keys:
        return {}
    u, inv = np.unique(np.concatenate(keys), return_inverse=True)
    sums = np.bincount(inv, np.concatenate(vals))
    cnts = np.bincount(inv)
    return {(int(k // n), int(k % n)): s / c for k, s, c in zip(u, sums, cnts) if c >= 20}


def _pixels_by_label(labels: np.ndarray, disp: np.ndarray):
    """(xs, ys, label starts) of the labelled pixels with a disparity, grouped by label."""
    ys, xs = np.nonzero((labels > 0) & np.isfinite(disp))
    lab = labels[ys, xs]
    o = np.argsort(lab, kind="stable")
    return xs[o], ys[o], np.searchsorted(lab[o], np.arange(int(labels.max()) + 2))


def _surface(i: int, groups, disp: np.ndarray, rng: np.random.Generator):
    """Segment ``i``'s robust quadric of disparity over (x, y): (model, median, x, y, d of its
    inliers), or None with fewer than ``_MIN_VALID`` disparities."""
    xs, ys, starts = groups
    s, e = starts[i], starts[i + 1]
    if e - s < _MIN_VALID:
        return None
    pick = np.arange(s, e) if e - s <= _FIT_PX else rng.choice(np.arange(s, e), _FIT_PX, replace=False)
    x, y, d = xs[pick].astype(float), ys[pick].astype(float), disp[ys[pick], xs[pick]].astype(float)
    model, inl = fit_quadric(x, y, d, floor_cm=1.0)  # (disparity px here: a 1 px floor)
    return model, float(np.median(d[inl])) if inl.any() else float(np.median(d)), x[inl], y[inl], d[inl]


def _one_surface(sa, sb, tol: float) -> bool:
    """One quadric through both segments' disparities: most of each one's own inliers stay within
    ``tol`` of the shared surface (a stem or a vein between two halves of one leaf leaves them on
    one smooth surface; a leaf in front of another does not)."""
    x = np.concatenate([sa[2], sb[2]])
    y = np.concatenate([sa[3], sb[3]])
    d = np.concatenate([sa[4], sb[4]])
    model, _ = fit_quadric(x, y, d, floor_cm=1.0)
    res = np.abs(eval_quadric(model, x, y) - d) <= np.maximum(tol * d, 1.0)
    na = sa[2].size
    return bool(res[:na].mean() >= 0.5 and res[na:].mean() >= 0.5)


def colour_test(labels: np.ndarray, rgb: np.ndarray, p: Params):
    """``same(a, b)``: segments ``a`` and ``b`` of ``labels`` have one leaf's colour."""
    n = int(labels.max()) + 1
    on = labels > 0  # only the labelled pixels: a third of the image or less
    flat = labels[on]
    rgb = rgb[on]
    # Chromaticities r = R / (R + G + B), g = G / (R + G + B) of each segment's summed colour:
    # shading and the flash's fall-off scale R, G and B alike and leave them, unlike CIELAB's a, b.
    sums = [np.bincount(flat, rgb[:, k], n) for k in range(3)]
    tot = np.maximum(sums[0] + sums[1] + sums[2], 1e-6)
    ma, mb = sums[0] / tot, sums[1] / tot
    # A specular highlight adds white: it moves (r, g) towards grey but leaves the chromaticity of
    # C - min(R, G, B) (the dichromatic model's body colour); a brighter, less saturated segment
    # with the same body colour is a highlight on the same leaf, not another leaf. Diffuse light
    # adds white too and the flash scales the body colour, so a leaf lit by both in different
    # parts has pieces with one body colour in any brightness order (``merge_body_any``).
    q = rgb - rgb.min(axis=1, keepdims=True)
    qs = [np.bincount(flat, q[:, k], n) for k in range(3)]
    qt = np.maximum(qs[0] + qs[1] + qs[2], 1e-6)
    ha, hb = qs[0] / qt, qs[2] / qt
    grey = tot / np.maximum(np.bincount(flat, minlength=n), 1)
    sat = qt / tot

    def same_colour(a: int, b: int) -> bool:
        if abs(ma[a] - ma[b]) + abs(mb[a] - mb[b]) <= p.merge_chroma:
            return True
        if abs(ha[a] - ha[b]) + abs(hb[a] - hb[b]) > p.merge_hue:
            return False
        hi, lo = (a, b) if grey[a] >= grey[b] else (b, a)
        return bool(p.merge_body_any or (grey[hi] >= p.merge_gloss * grey[lo] and sat[hi] < sat[lo]))

    return same_colour


def merge_segments(labels: np.ndarray, disp: np.ndarray, rgb: np.ndarray, edges: np.ndarray, p: Params) -> np.ndarray:
    """Union of touching segments that are one surface (see the module docstring, step 6): the
    root label of each label 0..max."""
    n = int(labels.max()) + 1
    if n <= 2:
        return np.arange(n, dtype=np.int32)
    same_colour = colour_test(labels, rgb, p)
    groups = _pixels_by_label(labels, disp)
    rng = np.random.default_rng(0)
    surf: dict[int, object] = {}

    def surface(i: int):
        if i not in surf:  # fitted only for segments a colour-compatible neighbour asks about
            surf[i] = _surface(i, groups, disp, rng)
        return surf[i]

    cand = []
    for (a, b), be in sorted(_boundaries(labels, edges).items()):
        if be > p.merge_edge or not same_colour(a, b):
            continue
        sa, sb = surface(a), surface(b)
        if sa is None or sb is None:
            continue
        if _one_surface(sa, sb, p.merge_tol):
            cand.append((be, a, b))
    return merge_convex(labels, [(a, b) for _, a, b in sorted(cand)], p.merge_concave)  # weakest boundary first


def _hull(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """(hull vertices, hull area in pixels) of (x, y) pixel centres (+ half the perimeter: the
    pixels' own extent beyond their centres)."""
    h = cv2.convexHull(pts.astype(np.int32))
    return h.reshape(-1, 2), cv2.contourArea(h) + 0.5 * cv2.arcLength(h, True) + 1.0


def merge_convex(labels: np.ndarray, pairs, slack: float) -> np.ndarray:
    """Join the pairs in order, each only while the union stays about as convex as its parts:
    solidity (pixels / convex hull) no more than ``slack`` below the less solid part's. Pieces of
    one leaf (split by a highlight, a vein, a stem across it) fill their joint hull; two leaves
    overlapping at an angle, or a leaf and a patch of background, leave notches in it. Returns the
    root label of each label."""
    n = int(labels.max()) + 1
    boxes = ndimage.find_objects(labels)
    area = np.bincount(labels.ravel(), minlength=n).astype(np.float64)
    hull: dict[int, tuple[np.ndarray, float]] = {}

    def hull_of(i: int):
        if i not in hull:
            sl = boxes[i - 1]
            ys, xs = np.nonzero(labels[sl] == i)
            hull[i] = _hull(np.stack([xs + sl[1].start, ys + sl[0].start], 1))
        return hull[i]

    def convex(ra: int, rb: int) -> bool:
        (ha, aa), (hb, ab) = hull_of(ra), hull_of(rb)
        hu, au = _hull(np.concatenate([ha, hb]))
        if (area[ra] + area[rb]) / au < min(area[ra] / aa, area[rb] / ab) - slack:
            return False
        area[ra] += area[rb]  # ra is the joined set's root from here on
        hull[ra] = (hu, au)
        return True

    # Pieces of one leaf can make a notched union until the rest of the leaf joins (two quadrants
    # of a square): a refused pair is asked again after the others, until nothing more joins.
    root = np.arange(n, dtype=np.int32)
    pending = list(pairs)
    while pending:
        refused = []

        def accept(ra: int, rb: int) -> bool:
            ok = convex(ra, rb)
            if not ok:
                refused.append((ra, rb))
            return ok

        step = union_roots(n, [(root[a], root[b]) for a, b in pending], accept)
        root = step[root]
        if not (step != np.arange(n)).any():
            break
        pending = refused
    return root


def segment_watershed(rgb: np.ndarray, disp: np.ndarray, p: Params, d_far: float | None) -> np.ndarray:
    """Label image (int32, 0 = no leaf; regions under ``min_px`` are dropped by the caller)."""
    plant = plant_pixels(rgb, disp, p, d_far)
    lab = lab_image(rgb)
    edges = colour_edges(rgb, p.edge_i, lab)
    interior = (plant & (edges < p.t_int)).astype(np.uint8)
    seeds, necks = split_at_necks(opened(interior, p.open_r), p.open_r, p.neck_ratio)
    if necks:
        same = colour_test(seeds, rgb, p)
        seeds = union_labels(seeds, [(a, b) for a, b in necks if same(a, b)])
    if 0 < p.narrow_r < p.open_r:
        seeds = add_narrow(seeds, interior, p)
    core = seeds > 0  # the interiors the texture test looks at
    counts = np.bincount(seeds.ravel())
    small = counts < p.min_px // 3  # a part of a leaf may be small; the merged leaf is checked later
    small[0] = True
    seeds[small[seeds]] = 0
    grown = grow_to_ridge(seeds, plant, edges, p.grow_px) if p.grow_ridge else grow_into(seeds, plant, p.grow_px)
    labels = merge_segments(grown, disp, rgb, edges, p)[grown]
    labels = drop_textured(labels, core, rgb, p.max_texture)
    return drop_far(labels, disp, d_far) if d_far is not None else labels


def grow_to_ridge(seeds: np.ndarray, plant: np.ndarray, edges: np.ndarray, grow_px: int) -> np.ndarray:
    """Seeds grown over the plant pixels within ``grow_px`` of them, each up to the ridge of the
    colour edge between it and what lies beyond: a watershed of M(I) flooded from the seeds and
    from the pixels just beyond ``grow_px``. On a dark background the plant mask stops the growth
    at the leaf's outline anyway; on a green one (the next row, the wall) growing ``grow_px``
    everywhere takes a ring of background with every leaf."""
    if not (seeds > 0).any():
        return seeds.copy()
    inside = seeds > 0
    dist = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 5)
    band = dist <= grow_px + 1.5
    # Flood only the ring: the seeds' own outer pixels stand for them (a far smaller queue).
    rim = inside & ~(cv2.erode(inside.astype(np.uint8), None) > 0)
    outside = int(seeds.max()) + 1
    markers = np.where(rim, seeds, 0).astype(np.int32)
    markers[band & (dist > grow_px)] = outside
    grown = watershed(edges, markers, mask=band & ~(inside & ~rim))
    grown = np.where(inside, seeds, grown)
    return np.where((grown == outside) | ~band | ~(plant | inside), 0, grown).astype(np.int32)


def add_narrow(seeds: np.ndarray, interior: np.ndarray, p: Params) -> np.ndarray:
    """Seeds plus the narrow leaves the opening by ``open_r`` removed: interior opened by
    ``narrow_r`` farther than ``grow_px`` from every seed, components of at least ``min_px`` that
    taper (a blade is widest in its middle: under a quarter of its pixels are within 70 % of its
    largest half-width, against about 0.3 for a stem's even strip)."""
    k = 2 * max(p.grow_px, 1) + 1
    near_seed = cv2.dilate((seeds > 0).astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    rest = (opened(interior, p.narrow_r).astype(bool) & ~near_seed).astype(np.uint8)
    n, lab = cv2.connectedComponents(rest, connectivity=4)
    if n <= 1:
        return seeds
    dist = cv2.distanceTransform(rest, cv2.DIST_L2, 5)
    flat = lab.ravel()
    counts = np.bincount(flat, minlength=n)
    top = np.zeros(n, np.float32)
    np.maximum.at(top, flat, dist.ravel())
    core = np.bincount(flat, (dist >= 0.7 * top[lab]).ravel().astype(np.float64), n) / np.maximum(counts, 1)
    keep = (counts >= p.min_px) & (core < 0.25)
    keep[0] = False
    if not keep.any():
        return seeds
    lut = np.zeros(n, np.int32)
    lut[keep] = int(seeds.max()) + 1 + np.arange(int(keep.sum()), dtype=np.int32)
    return np.where(seeds > 0, seeds, lut[lab]).astype(np.int32)


def log_gradient(rgb: np.ndarray) -> np.ndarray:
    """|grad log(grey + 3)| per px: contrast relative to the local brightness, the same for a
    flash-lit leaf and a dim one."""
    g = cv2.GaussianBlur(np.log(rgb.astype(np.float32).mean(axis=2) + 3), (0, 0), 1.0)
    return _sobel_mag(g)


def drop_textured(labels: np.ndarray, interior: np.ndarray, rgb: np.ndarray, max_texture: float) -> np.ndarray:
    """Segments whose interior is blotchy (mean relative gradient above ``max_texture``) are the
    out-of-focus rows behind, not a (smooth, waxy) leaf. The interior is eroded by 2 px first:
    the blurred gradient of the outline reaches ~2 px in, which on a narrow leaf is most of it."""
    n = int(labels.max()) + 1
    lg = log_gradient(rgb)
    inner = cv2.erode(interior.astype(np.uint8), None, iterations=2) > 0

    def mean_texture(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        li = labels[mask]
        cnt = np.bincount(li, minlength=n)
        return np.bincount(li, lg[mask], n) / np.maximum(cnt, 1), cnt

    tex, cnt = mean_texture(inner)
    tex_all, _ = mean_texture(interior)
    tex = np.where(cnt > 0, tex, tex_all)  # a segment too thin to erode: its whole interior
    bad = tex > max_texture
    bad[0] = False
    return np.where(bad[labels], 0, labels).astype(np.int32)


def drop_far(labels: np.ndarray, disp: np.ndarray, d_far: float) -> np.ndarray:
    """Segments whose pixels with a disparity mostly lie farther than the plants are background
    (a patch of the next row whose window vote was fooled by a leaf beside it)."""
    n = int(labels.max()) + 1
    flat = labels.ravel()
    valid = np.isfinite(disp)
    nv = np.bincount(flat, valid.ravel().astype(np.float64), n)
    with np.errstate(invalid="ignore"):
        nn = np.bincount(flat, (disp >= d_far).ravel().astype(np.float64), n)
    far = nn < 0.5 * nv
    far[0] = False
    return np.where(far[labels], 0, labels).astype(np.int32)
