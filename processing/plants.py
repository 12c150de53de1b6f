"""Physical leaves -> plants, by position along the row, from the session's ``/plants`` table.

The daemon gives every trigger to the plant whose QR label was read last, so a plant's
``first_trigger`` is where its label was first read. Labels are read once wholly in view:
at that trigger the label sits near the leading edge of the view, so its position along
the row is ``x(first_trigger) + travel_sign * (half the view width at label_z_cm -
half a step - half the card)``. Each plant owns the stretch of row nearer its label than any other label
(boundaries half-way between neighbouring labels), measured from the leaf's base: the
higher end of its long axis (:func:`plant_distances`). A plant whose row starts the session
(``first_trigger`` = the first trigger: triggers back-filled before the first label) is
placed one median plant spacing before the next label (the nominal ``pot_spacing_cm``
when fewer than three labels were read), then moved to the middle of its leaves
(:func:`place_backfilled`).

``unknown-N`` plants (labels seen but unreadable) keep their id and are marked
``known = False``; a leaf with no plant row at all belongs to plant ``""`` (none), never a
guessed id.
"""

from __future__ import annotations

import numpy as np

from processing.params import Params

BASE_LOWER_CM = Params().base_lower_cm  # default lower_cm of place_backfilled and assign_plants (one place: params)
UNKNOWN_PREFIX = "unknown-"  # the daemon's name rule for unreadable labels (rigd.plants)


def median_spacing(xs, default_cm: float) -> float:
    """Median gap between neighbouring label positions ``xs``; fewer than two labels: the row's
    nominal pot spacing ``default_cm``."""
    gaps = np.diff(sorted(xs))
    return float(np.median(np.abs(gaps))) if len(gaps) else default_cm


def label_positions(plants: list[dict], position_cm: np.ndarray, half_view_cm: float,
                    step_cm: float, start: int = 0, spacing_cm: float = 40.0, card_cm: float = 0.0) -> list[float]:
    """Estimated label position along the row (cm, trolley frame) of every plant row
    (``start``: the first trigger of the scan; a plant starting there was back-filled;
    ``card_cm``: the label card's side — wholly in view means its far edge just entered)."""
    sign = 1.0 if len(position_cm) < 2 or position_cm[-1] >= position_cm[0] else -1.0
    lead = sign * (half_view_cm - step_cm / 2 - card_cm / 2)
    xs = [float(position_cm[min(max(pl["first_trigger"], 0), len(position_cm) - 1)]) + lead for pl in plants]
    order = np.argsort([pl["first_trigger"] for pl in plants], kind="stable")
    if len(plants) >= 2:
        first = order[0]
        if plants[first]["first_trigger"] <= start:
            rest = sorted(xs[i] for i in order[1:])
            spacing = median_spacing(rest, spacing_cm)
            xs[first] = rest[0] - sign * spacing if sign > 0 else rest[-1] - sign * spacing
    return xs


def place_backfilled(leaves: list[dict], plants: list[dict], label_x: list[float], start: int,
                     spacing_cm: float, lower_cm: float = BASE_LOWER_CM) -> list[float]:
    """A plant back-filled from the scan's start has no label reading of its own: its position
    ("one spacing before the next label", :func:`label_positions`) is a guess. With at least three
    of its leaves (by that guess, :func:`plant_distances`) it moves to the area-weighted median
    of their bases (:func:`base_x`) — the leaves spread around the stem —, kept within half a
    spacing of the guess (the other labels' median spacing; the nominal ``spacing_cm`` with fewer
    than two of them, as :func:`label_positions`)."""
    if len(plants) < 2:
        return list(label_x)
    first = int(np.argmin([pl["first_trigger"] for pl in plants]))
    if plants[first]["first_trigger"] > start:
        return list(label_x)
    spacing = median_spacing([x for i, x in enumerate(label_x) if i != first], spacing_cm)
    guess = np.asarray(label_x, float)
    xs = guess.copy()
    lx = np.array([base_x(lf) for lf in leaves], float)
    w = np.array([max(lf["area_cm2"], 0.0) for lf in leaves], float)
    ok = np.isfinite(lx)
    for _ in range(5):  # its leaves, their middle, its leaves again (the boundary moves with it)
        mine = ok.copy()
        mine[ok] = [int(np.argmin(plant_distances(lf, xs, lower_cm))) == first for lf, o in zip(leaves, ok) if o]
        if mine.sum() < 3 or w[mine].sum() <= 0:
            break
        order = np.argsort(lx[mine])
        cw = np.cumsum(w[mine][order])
        med = float(lx[mine][order][np.searchsorted(cw, cw[-1] / 2)])
        new = float(np.clip(med, guess[first] - spacing / 2, guess[first] + spacing / 2))
        if abs(new - xs[first]) < 0.1:
            break
        xs[first] = new
    return [float(x) for x in xs]


def base_x(leaf: dict) -> float:
    """Where a physical leaf grows from along the row: its higher end (:func:`plant_distances`),
    its centroid when the table has no ends."""
    top = leaf.get("top_x_cm", np.nan)
    return float(top) if np.isfinite(top) else float(leaf["x_cm"])


def plant_distances(leaf: dict, label_x, lower_cm: float) -> np.ndarray:
    """How far (cm along the row) a physical leaf is from each plant's label position ``label_x``.

    A leaf grows from its base, and its centroid sits about half a leaf length away from it in
    the leaf's own direction (on a dense row often nearer the neighbour's label). The base is
    one end of the leaf's long axis, usually the higher one (a blade hangs from its petiole): the
    distance is that of the higher end (``top_x_cm``), or of the lower end (``bottom_x_cm``) plus
    ``lower_cm`` when that is still nearer (a leaf pointing up, or its ends mistaken). A leaf
    without ends (older tables) is measured from its centroid ``x_cm``."""
    x = np.asarray(label_x, float)
    top, bottom = leaf.get("top_x_cm", np.nan), leaf.get("bottom_x_cm", np.nan)
    if not (np.isfinite(top) and np.isfinite(bottom)):
        return np.abs(leaf["x_cm"] - x)
    return np.minimum(np.abs(top - x), np.abs(bottom - x) + lower_cm)


def assign_plants(leaves: list[dict], plants: list[dict], label_x: list[float],
                  lower_cm: float = BASE_LOWER_CM) -> tuple[list[dict], list[dict]]:
    """(leaves with ``plant_id``, plant rows): each leaf goes to the nearest plant by
    :func:`plant_distances`. Plant row: plant_id, known, x_cm, n_leaves, total_area_cm2,
    mean_area_cm2, mean_height_cm (-mean y of its leaves, in the rig frame), areas."""
    out = []
    for lf in leaves:
        pid = ""
        if plants:
            i = int(np.argmin(plant_distances(lf, label_x, lower_cm)))
            pid = plants[i]["plant_id"]
        out.append(dict(lf, plant_id=pid))
    rows = []
    entries = [(pl["plant_id"], x) for pl, x in zip(plants, label_x)]
    if any(lf["plant_id"] == "" for lf in out):
        entries.append(("", float("nan")))
    for pid, x in entries:
        mine = [lf for lf in out if lf["plant_id"] == pid]
        areas = [lf["area_cm2"] for lf in mine]
        rows.append(dict(plant_id=pid, known=bool(pid) and not pid.startswith(UNKNOWN_PREFIX), x_cm=x,
                         n_leaves=len(mine), total_area_cm2=float(sum(areas)),
                         mean_area_cm2=float(np.mean(areas)) if areas else 0.0,
                         mean_height_cm=float(-np.mean([lf["y_cm"] for lf in mine])) if mine else float("nan"),
                         areas=[round(a, 2) for a in areas]))
    return out, rows
