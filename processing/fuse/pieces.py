"""Pieces: one leaf the detector returned as several segments in some images.

On a greenhouse row a leaf is found whole in some triggers and split into 2-3 pieces in
others (a highlight, a vein, a stem across it). Linking allows one detection per track per
image, so without this step the leaf's track holds one piece in those images and the other
pieces start tracks of their own: the leaf is counted several times and its track is mostly
pieces.

:func:`absorb_pieces` works on linked tracks. A track whose clear whole views agree on a
size (its *reference*: at least ``piece_min_views`` such views, their median pixel count)
holds, in some image, a view well under that size (a piece). The image's other detections
whose boxes touch it (within ``piece_gap_px``) are added, nearest first, while the
composite's pixels stay within ``piece_over`` of the reference and its centroid comes
nearer the track's; when the composite then shows at least ``full_share`` of the reference
the pieces join the track. A detection that is itself a whole view of a leaf of its own
(its track's reference, at full size) is never taken: two neighbouring leaves stay two.

:func:`composite` is the one view a track's detections of one image make (areas and
pixels summed, centroid area-weighted, the highest top and lowest bottom end kept);
:func:`processing.fuse.fuse` uses it and prefers views detected whole over composites.
"""

from __future__ import annotations

import numpy as np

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
    return bool(v["whole"]) and v.get("occluded", 0.0) <= p.occluded_max and np.isfinite(v["x_cm"])


def _centre(v: dict) -> np.ndarray:
    return np.array([v["x_cm"], v["y_cm"], v["z_cm"]], float)


def references(placed: list[dict], tracks: list[int], p: Params) -> dict[int, tuple[float, np.ndarray]]:
    """Track -> (reference pixels, median centroid) for tracks with at least ``piece_min_views``
    clear whole views within ``full_share`` of their fullest: the leaf's size when whole."""
    members: dict[int, list[int]] = {}
    for i, k in enumerate(tracks):
        members.setdefault(k, []).append(i)
    out = {}
    for k, idx in members.items():
        clear = [placed[i] for i in idx if _clear(placed[i], p)]
        if not clear:
            continue
        top = max(v["pixels"] for v in clear)
        full = [v for v in clear if v["pixels"] >= p.full_share * top]
        if len(full) >= p.piece_min_views:
            out[k] = (float(np.median([v["pixels"] for v in full])),
                      np.median([_centre(placed[i]) for i in idx if np.isfinite(placed[i]["x_cm"])], 0))
    return out


def absorb_pieces(placed: list[dict], tracks: list[int], params: Params | None = None) -> list[int]:
    """Track id of every detection after the pieces of each image that together tile a
    track's leaf have joined that track (see the module's docstring). Ids are not renumbered."""
    p = params or Params()
    out = list(tracks)
    refs = references(placed, tracks, p)
    if not refs:
        return out
    zw = np.array([1.0, 1.0, p.link_z_weight])
    by_image: dict[tuple, list[int]] = {}
    for i, d in enumerate(placed):
        by_image.setdefault((d["rig"], d["trigger"]), []).append(i)

    members: dict[int, list[int]] = {}
    for i, k in enumerate(tracks):
        members.setdefault(k, []).append(i)
    # A track's usual size: its reference, else the median of its views.
    size = {k: refs[k][0] if k in refs else float(np.median([placed[i]["pixels"] for i in idx]))
            for k, idx in members.items()}
    taken: set[int] = set()
    # Tracks with the surest reference first (most clear views), so a leaf's pieces go to it.
    order = sorted(refs, key=lambda k: -sum(1 for t in tracks if t == k))
    for k in order:
        ref_px, ref_c = refs[k]
        mine = [i for i, t in enumerate(tracks) if t == k]
        # A track seen beside this leaf's whole view is another leaf; a piece of it never is
        # (the whole view holds it).
        full_images = {(placed[i]["rig"], placed[i]["trigger"]) for i in mine if placed[i]["pixels"] >= p.full_share * ref_px}
        beside = {tracks[j] for key in full_images for j in by_image[key]
                  if placed[j]["pixels"] >= p.full_share * size[tracks[j]]} - {k}
        for i in mine:
            d = placed[i]
            if i in taken or d["pixels"] >= p.full_share * ref_px or not np.isfinite(d["x_cm"]):
                continue
            group = [i]
            free = [j for j in by_image[(d["rig"], d["trigger"])]
                    if j != i and j not in taken and tracks[j] != k and np.isfinite(placed[j]["x_cm"])
                    and tracks[j] not in beside]
            while len(group) < p.piece_max:
                now = composite([placed[g] for g in group])
                if now["pixels"] >= p.full_share * ref_px:
                    break  # the leaf is tiled
                best = None
                for j in free:
                    if j in group or min(box_gap(placed[g], placed[j]) for g in group) > p.piece_gap_px:
                        continue
                    c = composite([placed[g] for g in group] + [placed[j]])
                    if c["pixels"] > p.piece_over * ref_px:
                        continue
                    dist = float(np.linalg.norm((_centre(c) - ref_c) * zw))
                    if best is None or dist < best[0]:
                        best = (dist, j)
                if best is None:
                    break
                group.append(best[1])
            whole = composite([placed[g] for g in group])
            if (len(group) > 1 and whole["pixels"] >= p.full_share * ref_px
                    and np.linalg.norm((_centre(whole) - ref_c) * zw) <= p.link_cm):
                for j in group:
                    out[j] = k
                    taken.add(j)
    return out
