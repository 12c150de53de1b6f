"""Leaves across views: one physical leaf from the detections of many triggers (and rigs).

A row-level step over the merged detection table (:func:`processing.runner.process_image`
rows with ``rig`` and ``trigger``), so it runs the same after one process or after parts
computed elsewhere are merged:

1. :func:`place` — trolley coordinates: the leaf's camera-local centroid plus the trigger's
   encoder travel (``/triggers`` position_mm) along the row; rigs keep their own vertical
   frame (the calibration does not hold the rigs' heights), so leaves are linked within a rig.
2. :func:`link` — detections of one rig are taken trigger by trigger; each joins the track
   whose last centroid (or, ``link_anchor``, :func:`track_anchor`) is nearest within ``link_cm``
   (plus ``link_hidden`` x the share by which
   the two areas differ x the leaf's size: a partly hidden view's centroid is off the whole
   leaf's) with an area within ``link_area_ratio``
   (at most one detection per track per image), else starts a new track.
   Then (``fuse_pieces``, :mod:`processing.fuse.pieces`) the pieces of one image that together
   tile a track's leaf join that track, and two tracks of one leaf the linking dealt its views
   out to are joined.
3. :func:`fuse` — one area per track, its detections of one image as one view (a composite of
   pieces): the median over its *preferred* views
   (views under ``piece_share`` of the track's fullest are left out: pieces, or another object;
   :func:`preferred_views`: whole — not cut by the frame —, not hidden behind a nearer leaf,
   showing the leaf at its fullest, camera-facing), else the largest partial view (flagged
   ``whole = False``); with the number of views and their spread (relative std of those used),
   and the leaf's long-axis ends along the row (:mod:`processing.fuse.ends`, medians over the
   same views), from which :mod:`processing.plants` tells the plant it grows from.
"""

from __future__ import annotations

import numpy as np

from processing.fuse.pieces import absorb_pieces, composite, join_continued
from processing.fuse.tracks import centre, is_clear, link_weights, members_of, renumber
from processing.params import Params


def place(detections: list[dict], position_cm: np.ndarray) -> list[dict]:
    """Add ``x_cm`` (along the row, trolley frame), ``y_cm``, ``z_cm`` to every detection, and
    ``top_row_cm`` / ``bottom_row_cm``: its long axis' ends along the row (NaN when a table has none)."""
    out = []
    for d in detections:
        at = float(position_cm[d["trigger"]])
        out.append(dict(d, x_cm=at + d["cx_cm"], y_cm=d["cy_cm"], z_cm=d["cz_cm"],
                        top_row_cm=at + d.get("top_x_cm", np.nan), bottom_row_cm=at + d.get("bottom_x_cm", np.nan)))
    return out


def fused_ends(views: list[dict]) -> tuple[float, float]:
    """(top, bottom) end along the row of one leaf: the medians over ``views`` that have them
    (partial views' ends are the visible part's; the caller passes the preferred views first)."""
    ends = np.array([[v.get("top_row_cm", np.nan), v.get("bottom_row_cm", np.nan)] for v in views], float)
    ok = np.isfinite(ends).all(1)
    return (float(np.median(ends[ok, 0])), float(np.median(ends[ok, 1]))) if ok.any() else (float("nan"),) * 2


def link_distance(c: np.ndarray, area: float, whole: bool, ref_c: np.ndarray, ref_area: float,
                  p: Params) -> float | None:
    """Weighted distance of a detection (centroid ``c``, ``area``, not cut by the frame: ``whole``)
    to a track's reference view, or None when it is out of reach or of another size."""
    dist = float(np.linalg.norm((c - ref_c) * link_weights(p)))
    ai = max(area, 1e-6)
    ratio = max(ai, ref_area) / max(min(ai, ref_area), 1e-6)
    # A partial view (cut by the frame) may be much smaller than the whole leaf.
    ok_area = ratio <= p.link_area_ratio or not whole
    # Part of a leaf hidden (or coming back into view) moves its visible centroid,
    # by up to about the hidden share times the leaf's size.
    reach = p.link_cm + p.link_hidden * (1 - 1 / ratio) * np.sqrt(max(ai, ref_area))
    return dist if dist <= reach and ok_area else None


def track_anchor(views: list[tuple], p: Params) -> tuple[np.ndarray, float]:
    """(median centroid, median area) of a track's clear whole views ``(x, y, z, area)`` showing at
    least ``full_share`` of the largest area: where the whole leaf is (a leaf does not move on the
    trolley's frame; its pieces and partly hidden views do)."""
    v = np.asarray(views, float)
    top = v[v[:, 3] >= p.full_share * v[:, 3].max()]
    return np.median(top[:, :3], 0), float(np.median(top[:, 3]))


def link(placed: list[dict], params: Params | None = None) -> list[int]:
    """Track id (0..) of every detection, in input order."""
    p = params or Params()
    track = [-1] * len(placed)
    n_tracks = 0
    by_rig: dict[str, list[int]] = {}
    for i, d in enumerate(placed):
        by_rig.setdefault(d["rig"], []).append(i)
    for rig, idx in by_rig.items():
        last: dict[int, tuple] = {}  # track -> (centroid, reference area, trigger, has a whole view)
        full: dict[int, list] = {}  # ``link_anchor``: track -> (x, y, z, area) of its clear whole views
        for t in sorted({placed[i]["trigger"] for i in idx}):
            here = [i for i in idx if placed[i]["trigger"] == t and np.isfinite(placed[i]["x_cm"])]
            # From the track's last view, or (``link_anchor``) from its fullest clear views: after a
            # few pieces or partly hidden views the last one is off the leaf. Fixed for the trigger.
            anchors = {k: track_anchor(views, p) for k, views in full.items()}
            pairs = []
            for i in here:
                d = placed[i]
                c = centre(d)
                for k, (ck, ak, tk, _) in last.items():
                    if tk == t:
                        continue
                    refs = [(ck, ak)] + ([anchors[k]] if k in anchors else [])
                    dists = [link_distance(c, d["area_cm2"], d["whole"], cr, ar, p) for cr, ar in refs]
                    dists = [x for x in dists if x is not None]
                    if dists:
                        pairs.append((min(dists), i, k))
            used_i, used_k = set(), set()
            for dist, i, k in sorted(pairs):
                if i in used_i or k in used_k:
                    continue
                used_i.add(i)
                used_k.add(k)
                track[i] = k
            for i in here:
                if track[i] < 0:
                    track[i] = n_tracks
                    n_tracks += 1
                d = placed[i]
                # The track's reference area comes from whole views (a partial one is any size);
                # until it has one, the largest part seen (a leaf entering the frame grows).
                prev = last.get(track[i])
                if d["whole"] or prev is None:
                    area, seen_whole = d["area_cm2"], d["whole"]
                else:
                    area, seen_whole = (prev[1], True) if prev[3] else (max(prev[1], d["area_cm2"]), False)
                last[track[i]] = (centre(d), area, t, seen_whole)
                if p.link_anchor and is_clear(d, p):
                    full.setdefault(track[i], []).append((d["x_cm"], d["y_cm"], d["z_cm"], d["area_cm2"]))
            for i in idx:
                if placed[i]["trigger"] == t and track[i] < 0:  # no position: a track of its own
                    track[i] = n_tracks
                    n_tracks += 1
    return _join_gaps(placed, track, p)


def _join_gaps(placed: list[dict], track: list[int], p: Params) -> list[int]:
    """One leaf hidden for a few triggers (behind another, under the size limit) comes back as a
    new track, its centroid moved by what hid it: tracks of one rig, one ending at least a trigger
    before the other starts (or just before, when one of them has no clear view or never reaches
    ``full_share`` of the other's largest area), whose median
    centroids are within ``link_gap_cm``, are one leaf (nearest first).
    Renumbered 0.. in order of first appearance."""
    members = members_of(track)

    def summary(k):
        idx = members[k]
        c = np.median([centre(placed[i]) for i in idx], 0)
        clear = any(is_clear(placed[i], p) for i in idx)
        top = max(placed[i]["area_cm2"] for i in idx)
        return placed[idx[0]]["rig"], {placed[i]["trigger"] for i in idx}, c, clear, top

    info = {k: summary(k) for k in members}
    zw = link_weights(p)
    while True:
        best = None
        keys = sorted(info)
        for a_i, a in enumerate(keys):
            ra, ta, ca, clear_a, top_a = info[a]
            for b in keys[a_i + 1:]:
                rb, tb, cb, clear_b, top_b = info[b]
                # One after the other with at least one trigger between (adjacent triggers were
                # refused by the link step), or right after when one track never shows the leaf
                # clearly or whole (hidden in part, cut by the frame: its centroid is off).
                gap = max(min(tb) - max(ta), min(ta) - max(tb))
                part = not (clear_a and clear_b) or min(top_a, top_b) < p.full_share * max(top_a, top_b)
                joinable = gap > 1 or (gap == 1 and part)
                if ra != rb or not joinable or not (np.isfinite(ca).all() and np.isfinite(cb).all()):
                    continue
                dist = float(np.linalg.norm((ca - cb) * zw))
                if dist <= p.link_gap_cm and (best is None or dist < best[0]):
                    best = (dist, a, b)
        if best is None:
            break
        _, a, b = best
        members[a] += members.pop(b)
        info.pop(b)
        info[a] = summary(a)
    joined = [-1] * len(track)
    for k, idx in members.items():
        for i in idx:
            joined[i] = k
    return renumber(joined)


def depth_share(view: dict) -> float:
    """The share of a view's pixels whose depth its fitted surface kept; 1 when a table has none
    (older results) or it is NaN."""
    share = view.get("depth_share", 1.0)
    return float(share) if share is not None and np.isfinite(share) else 1.0


def surface_pixels(view: dict) -> float:
    """How much of the leaf a view shows on the leaf's own surface: its pixels times
    :func:`depth_share`. A mask that bled into the background or a neighbour has more pixels but
    not more on the leaf's surface (the bled pixels' depths are the background's, or none): it no
    longer sets the bar."""
    return float(view.get("pixels", 0)) * min(max(depth_share(view), 0.0), 1.0)


def preferred_views(whole: list[dict], p: Params) -> list[dict]:
    """The views of one leaf its fused area comes from: of the views not cut by the frame, those
    not partly hidden behind a nearer leaf (``occluded`` <= ``occluded_max``), then those showing
    the leaf at its fullest (:func:`surface_pixels` >= ``full_share`` of the most any such view
    shows: a stem, a pot or a small leaf in front, or the leaf turned away, only ever lose pixels),
    then the camera-facing ones (``facing_min``); each step is skipped when it would leave none."""
    if not whole:
        return []
    clear = [v for v in whole if v.get("occluded", 0.0) <= p.occluded_max] or whole
    top = max(surface_pixels(v) for v in clear)
    full = [v for v in clear if surface_pixels(v) >= p.full_share * top] or clear
    # A composite of pieces (processing.fuse.pieces) sets the bar like any view, but the area
    # comes from views detected whole when there are any: each piece's outline is cut.
    full = [v for v in full if v.get("pieces", 1) == 1] or full
    return [v for v in full if v["facing"] >= p.facing_min] or full


def _weight(view: dict) -> float:
    """A view's weight in the fused median: its :func:`depth_share` (kept above 0)."""
    return max(depth_share(view), 1e-3)


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The value where the cumulative weight (in value order) reaches half; the mean of the two
    middle values when it falls exactly between them (plain median for equal weights)."""
    order = np.argsort(values)
    v, c = np.asarray(values, float)[order], np.cumsum(np.asarray(weights, float)[order])
    half = c[-1] / 2
    i = int(np.searchsorted(c, half))
    if np.isclose(c[i], half) and i + 1 < len(v):
        return float((v[i] + v[i + 1]) / 2)
    return float(v[i])


def fuse(placed: list[dict], tracks: list[int], params: Params | None = None) -> list[dict]:
    """One row per physical leaf: ``leaf_id``, rig, area_cm2, area_raw_cm2, n_views, n_used,
    spread, whole, x_cm, y_cm, z_cm, first_trigger, last_trigger, best_trigger, best_leaf, top_x_cm,
    bottom_x_cm (its long axis' higher and lower end along the row, :func:`fused_ends`)."""
    p = params or Params()
    groups: dict[int, list[dict]] = {}
    for d, k in zip(placed, tracks):
        groups.setdefault(k, []).append(d)
    out = []
    for k in sorted(groups):
        views = image_views(groups[k])
        # A view with under ``piece_share`` of the surface pixels the track's fullest view shows
        # (cut by the frame or not) is a piece of the leaf or another object the track held for
        # a trigger, hidden or not: it is not the leaf's measure.
        most = max(surface_pixels(v) for v in views)
        whole = [v for v in views if v["whole"] and surface_pixels(v) >= p.piece_share * most]
        pref = preferred_views(whole, p)
        if pref:
            areas = np.array([v["area_cm2"] for v in pref])
            # Each view weighs by the share of its pixels whose depth its surface kept (a view
            # whose stereo missed most of the leaf measures it least surely).
            w = np.array([_weight(v) if p.fuse_weighted else 1.0 for v in pref])
            area = weighted_median(areas, w)
            raw = weighted_median(np.array([v["area_raw_cm2"] for v in pref]), w)
            spread = float(areas.std() / area) if area > 0 and len(areas) > 1 else 0.0
            best = min(pref, key=lambda v: abs(v["area_cm2"] - area))
        else:
            best = max(views, key=lambda v: v["area_cm2"])
            area, raw, spread, pref = float(best["area_cm2"]), float(best["area_raw_cm2"]), 0.0, [best]
        top, bottom = fused_ends(pref)
        if not np.isfinite(top):
            top, bottom = fused_ends(views)
        out.append(dict(leaf_id=k, rig=views[0]["rig"], area_cm2=area, area_raw_cm2=raw, n_views=len(views),
                        n_used=len(pref), spread=spread, whole=bool(whole),
                        x_cm=float(np.median([v["x_cm"] for v in views])),
                        y_cm=float(np.median([v["y_cm"] for v in views])),
                        z_cm=float(np.median([v["z_cm"] for v in views])),
                        first_trigger=int(min(v["trigger"] for v in views)),
                        last_trigger=int(max(v["trigger"] for v in views)),
                        best_trigger=int(best["trigger"]), best_leaf=int(best["leaf"]),
                        top_x_cm=top, bottom_x_cm=bottom))
    return out


def image_views(views: list[dict]) -> list[dict]:
    """One view per image of a track: its detections of one (rig, trigger) as one
    :func:`processing.fuse.pieces.composite` (a single detection as it is), in trigger order."""
    by_image: dict[tuple, list[dict]] = {}
    for v in views:
        by_image.setdefault((v["rig"], v["trigger"]), []).append(v)
    return [composite(by_image[key]) for key in sorted(by_image, key=lambda key: (key[1], key[0]))]


def physical_leaves(detections: list[dict], position_cm: np.ndarray,
                    params: Params | None = None) -> tuple[list[dict], list[int]]:
    """place + link (+ pieces) + fuse: (physical-leaf rows, track id of every detection)."""
    p = params or Params()
    placed = place(detections, position_cm)
    tracks = link(placed, p)
    if p.fuse_pieces:
        tracks = renumber(join_continued(placed, absorb_pieces(placed, tracks, p), p))
    return fuse(placed, tracks, p), tracks


def row_results(detections: list[dict], position_cm: np.ndarray, plants: list[dict], half_view_cm: float,
                params: Params | None = None, start: int = 0) -> tuple[list[dict], list[dict], list[dict]]:
    """The row-level step after all images: (detections with ``x_cm`` and ``physical``,
    physical leaves with ``plant_id``, plants). ``plants``: the session's ``/plants`` rows
    (``plant_id``, ``first_trigger``); ``half_view_cm``: half the colour view's width at the
    labels' depth."""
    from processing.plants import assign_plants, label_positions, place_backfilled

    p = params or Params()
    # Along the row from the session's first trigger (the simulator's world X, trigger 0 at 0).
    position_cm = np.asarray(position_cm, float) - float(position_cm[0]) if len(position_cm) else position_cm
    phys, tracks = physical_leaves(detections, position_cm, p)
    step = float(np.median(np.abs(np.diff(position_cm)))) if len(position_cm) > 1 else 0.0
    label_x = label_positions(plants, position_cm, half_view_cm, step, start, p.pot_spacing_cm, p.label_size_cm)
    label_x = place_backfilled(phys, plants, label_x, start, p.pot_spacing_cm, p.base_lower_cm)
    phys, plant_rows = assign_plants(phys, plants, label_x, p.base_lower_cm)
    placed = place(detections, position_cm)
    dets = [dict(d, physical=k) for d, k in zip(placed, tracks)]
    return dets, phys, plant_rows


def fuse_session(session: str, tables: dict, params: Params, rigs: list[str], calibration=None) -> dict:
    """The row-level step on one session's merged tables (the run calls it after merging the
    per-image parts): ``/leaves`` gains ``x_cm`` and ``physical``; ``/physical_leaves`` and
    ``/plants`` are added. Reads the session's positions and ``/plants`` (read-only)."""
    from pathlib import Path

    from processing.results import rows_to_array
    from processing.runner import open_reader, session_calibration

    leaves = tables["leaves"]
    rows = [{k: (v.decode() if isinstance(v, bytes) else v.item() if hasattr(v, "item") else v)
             for k, v in zip(leaves.dtype.names, rec)} for rec in leaves.tolist()] if len(leaves) else []
    with open_reader(Path(session)) as reader:
        cal = session_calibration(reader, calibration)
        position_cm = np.asarray(reader.triggers["position_mm"], float) / 10.0
        plant_list = reader.plant_list()
    label_rig = plant_list[0]["rig"] if plant_list and plant_list[0]["rig"] in cal.rigs else rigs[0]
    cml = cal.rig(label_rig).colour_model()
    det, physical, plants = row_results(rows, position_cm, plant_list, cml.xm * params.label_z_cm / cml.f, params)
    out = dict(tables)
    out["leaves"] = rows_to_array("leaves", det)
    out["physical_leaves"] = rows_to_array("physical_leaves", physical)
    out["plants"] = rows_to_array("plants", [{k: v for k, v in r.items() if k != "areas"} for r in plants])
    return out
