"""Pieces: one leaf the detector returned as several segments in some images.

On a greenhouse row a leaf is found whole in some triggers and split into 2-3 pieces in
others (a highlight, a vein, a stem across it). Linking allows one detection per track per
image, so without this step the leaf's track holds one piece in those images and the other
pieces start tracks of their own: the leaf is counted several times and its track is mostly
pieces.

:func:`absorb_pieces` works on linked tracks. A track with at least ``piece_min_views`` clear
whole views has a *reference* size (the median pixels of their upper half). In each image of
its span where its view is under ``piece_most`` of that (a piece), or where it has no view,
the image's other detections whose boxes touch the group (within ``piece_gap_px``) are added,
the one that brings the group's centroid nearest the track's first, while the group stays
within ``piece_over`` of the reference; when it shows at least ``full_share`` of it and its
centroid is within ``link_cm`` of the track's, the pieces join the track. A detection of a
track that is seen, at its own full size, in an image where this track's leaf is whole is
never taken: a neighbour is seen beside the whole leaf, a piece never is (the whole view
holds it), so two neighbouring leaves stay two.

:func:`join_continued` then joins two tracks of one rig that are one leaf the linking dealt
out (it took a piece for the leaf and the leaf went on in a new track): never in one image,
same place (``link_cm``), same reference size (``full_share``).

:func:`composite` is the one view a track's detections of one image make (areas and
pixels summed, centroid area-weighted, the highest top and lowest bottom end kept);
:func:`processing.fuse.fuse` uses it and prefers views detected whole over composites.
"""

from __future__ import annotations

import numpy as np

from processing.fuse.tracks import centre, is_clear, link_weights, members_of
from processing.params import Params

SUMMED = ("area_cm2", "area_raw_cm2", "pixels")


def box_gap(a: dict, b: dict) -> float:
    """Pixels between two detections' boxes (x0, y0, x1, y1; 0 when they touch or overlap; infinite
    when a row has no box)."""
    if not all(k in a and k in b for k in ("x0", "y0", "x1", "y1")):
        return float("inf")
    gx = max(a["x0"] - b["x1"], b["x0"] - a["x1"], 0)
    gy = max(a["y0"] - b["y1"], b["y0"] - a["y1"], 0)
    return float(max(gx, gy))


def composite(views: list[dict]) -> dict:
    """One view from a track's detections of one image: areas and pixels summed; centroid,
    facing and occlusion area-weighted; depth_share pixel-weighted; whole only if every piece
    is; the box their union; the long axis from the highest top to the lowest bottom end;
    ``pieces`` = how many. A single view is returned as it is (``pieces`` = 1)."""
    if len(views) == 1:
        return dict(views[0], pieces=1)
    main = max(views, key=lambda v: v["pixels"])
    w = np.array([max(v["area_cm2"], 1e-6) for v in views])
    px = np.array([max(v["pixels"], 1) for v in views], float)

    def mean(key, weights, default=0.0):
        vals = np.array([v.get(key, default) for v in views], float)
        ok = np.isfinite(vals)
        return float(np.average(vals[ok], weights=weights[ok])) if ok.any() else float("nan")

    out = dict(main, pieces=len(views), whole=all(v["whole"] for v in views))
    for key in SUMMED:
        out[key] = type(main[key])(sum(v[key] for v in views))
    for key in ("x_cm", "y_cm", "z_cm", "cx_cm", "cy_cm", "cz_cm", "facing", "occluded"):
        if key in main:
            out[key] = mean(key, w)
    if "depth_share" in main:
        out["depth_share"] = mean("depth_share", px, 1.0)
    if all(k in v for v in views for k in ("x0", "y0", "x1", "y1")):
        out.update(x0=min(v["x0"] for v in views), y0=min(v["y0"] for v in views),
                   x1=max(v["x1"] for v in views), y1=max(v["y1"] for v in views))
    ends = [v for v in views if np.isfinite(v.get("top_y_cm", np.nan)) and np.isfinite(v.get("bottom_y_cm", np.nan))]
    if ends:  # image y grows downwards: the higher end has the smaller y
        top = min(ends, key=lambda v: v["top_y_cm"])
        bottom = max(ends, key=lambda v: v["bottom_y_cm"])
        for side, v in (("top", top), ("bottom", bottom)):
            for key in (f"{side}_x_cm", f"{side}_y_cm", f"{side}_row_cm"):
                if key in v:
                    out[key] = v[key]
    return out


def _clear(v: dict, p: Params) -> bool:
    return is_clear(v, p) and bool(np.isfinite(v["x_cm"]))


def _tally(views: list[dict]) -> tuple[float, np.ndarray, float]:
    """(pixels, area-weighted sum of centroids, area) of a group of pieces (the composite's
    centroid is the second over the third, as :func:`composite` weighs it)."""
    a = np.array([max(v["area_cm2"], 1e-6) for v in views])
    return (float(sum(v["pixels"] for v in views)), (a[:, None] * np.array([centre(v) for v in views])).sum(0),
            float(a.sum()))


def reference(views: list[dict], p: Params) -> tuple[float, np.ndarray] | None:
    """(reference pixels, median centroid) of one track's views when it has at least
    ``piece_min_views`` clear whole views: the median pixels of their upper half (pieces pull a
    plain median down; one view that bled into a neighbour would set a maximum). Else None."""
    clear = np.sort([v["pixels"] for v in views if _clear(v, p)])
    if len(clear) < p.piece_min_views:
        return None
    c = np.median([centre(v) for v in views if np.isfinite(v["x_cm"])], 0)
    return float(np.median(clear[len(clear) // 2:])), c


def references(placed: list[dict], tracks: list[int], p: Params) -> dict[int, tuple[float, np.ndarray]]:
    """Track -> :func:`reference`, for the tracks that have one: the leaf's size when whole."""
    refs = {k: reference([placed[i] for i in idx], p) for k, idx in members_of(tracks).items()}
    return {k: r for k, r in refs.items() if r is not None}


def absorb_pieces(placed: list[dict], tracks: list[int], params: Params | None = None) -> list[int]:
    """Track id of every detection after the pieces of each image that together tile a
    track's leaf have joined that track (see the module's docstring). Ids are not renumbered."""
    p = params or Params()
    out = list(tracks)
    refs = references(placed, tracks, p)
    if not refs:
        return out
    zw = link_weights(p)
    by_image: dict[tuple, list[int]] = {}
    for i, d in enumerate(placed):
        by_image.setdefault((d["rig"], d["trigger"]), []).append(i)

    members = members_of(tracks)
    # A track's usual size: its reference, else the median of its views.
    size = {k: refs[k][0] if k in refs else float(np.median([placed[i]["pixels"] for i in idx]))
            for k, idx in members.items()}
    taken: set[int] = set()
    # Tracks with the surest reference first (most clear views), so a leaf's pieces go to it.
    order = sorted(refs, key=lambda k: -len(members[k]))
    for k in order:
        ref_px, ref_c = refs[k]
        mine = members[k]
        # A track seen beside this leaf's whole view is another leaf; a piece of it never is
        # (the whole view holds it).
        full_images = {(placed[i]["rig"], placed[i]["trigger"]) for i in mine if placed[i]["pixels"] >= p.full_share * ref_px}
        beside = {tracks[j] for key in full_images for j in by_image[key]
                  if placed[j]["pixels"] >= p.full_share * size[tracks[j]]} - {k}
        rig = placed[mine[0]]["rig"]
        at = {placed[i]["trigger"]: i for i in mine}
        span = range(min(at) - 1, max(at) + 2)
        for t in span:
            here = [j for j in by_image.get((rig, t), []) if j not in taken and np.isfinite(placed[j]["x_cm"])]
            free = [j for j in here if tracks[j] != k and tracks[j] not in beside]
            if t in at:  # the track's own view here, when it is a piece
                i = at[t]
                if i in taken or placed[i]["pixels"] >= p.piece_most * ref_px or i not in here:
                    continue
            else:  # the track has no view here: its pieces all went to other tracks
                near = [j for j in free if placed[j]["pixels"] < p.piece_most * ref_px]
                if not near:
                    continue
                i = min(near, key=lambda j: float(np.linalg.norm((centre(placed[j]) - ref_c) * zw)))
            group = [i]
            px, moment, area = _tally([placed[i]])
            while len(group) < p.piece_max and px < p.full_share * ref_px:  # until the leaf is tiled
                best = None
                for j in free:
                    v = placed[j]
                    if j in group or px + v["pixels"] > p.piece_over * ref_px:
                        continue
                    if min(box_gap(placed[g], v) for g in group) > p.piece_gap_px:
                        continue
                    a = max(v["area_cm2"], 1e-6)
                    dist = float(np.linalg.norm(((moment + a * centre(v)) / (area + a) - ref_c) * zw))
                    if best is None or dist < best[0]:
                        best = (dist, j)
                if best is None:
                    break
                group.append(best[1])
                px, moment, area = _tally([placed[g] for g in group])
            if (len(group) > 1 and px >= p.full_share * ref_px
                    and np.linalg.norm((moment / area - ref_c) * zw) <= p.link_cm):
                for j in group:
                    out[j] = k
                    taken.add(j)
    return out


def join_continued(placed: list[dict], tracks: list[int], params: Params | None = None) -> list[int]:
    """Tracks of one rig that are one leaf whose views the linking dealt out between two tracks
    (it took a piece for the leaf and the leaf went on in another track): never in the same
    image (once the pieces have joined their leaf), median centroids within ``link_cm``,
    reference sizes (:func:`reference`) within ``full_share`` of each other. Joined nearest
    first; ids not renumbered."""
    p = params or Params()
    out = list(tracks)
    zw = link_weights(p)
    members = members_of(out)
    refs = references(placed, out, p)
    images = {k: {placed[i]["trigger"] for i in members[k]} for k in refs}
    rig = {k: placed[members[k][0]]["rig"] for k in refs}
    while True:
        best = None
        keys = sorted(refs)
        for n, a in enumerate(keys):
            for b in keys[n + 1:]:
                (pa, ca), (pb, cb) = refs[a], refs[b]
                if rig[a] != rig[b] or min(pa, pb) < p.full_share * max(pa, pb) or images[a] & images[b]:
                    continue
                dist = float(np.linalg.norm((ca - cb) * zw))
                if dist <= p.link_cm and (best is None or dist < best[0]):
                    best = (dist, a, b)
        if best is None:
            return out
        _, a, b = best
        for i in members.pop(b):
            out[i] = a
            members[a].append(i)
        images[a] |= images.pop(b)
        refs.pop(b)
        refs[a] = reference([placed[i] for i in members[a]], p)
