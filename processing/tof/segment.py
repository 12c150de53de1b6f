"""One O3D201 frame -> leaves: Felzenszwalb, the seeds' merging of surface patches, removal, targets.

Seed 001 section V / seed 002: (1) graph segmentation of the infrared (amplitude) image,
here on [log amplitude, depth] so a depth jump also cuts; (2) a quadratic surface per
segment; (3) neighbours = segments whose adjacent boundary points are close in 3-D;
(4) dissimilarity e_d = min(E_i/j, E_j/i), the error of one segment's surface on the
other's points; (5) Kruskal-like: merge along increasing e_d while e_d < d_merge and the
merged surface still fits (its mean square error < d_merge), updating the neighbours'
edges after each merge. Then segments too small, too steep or off the plant are removed
and each leaf gets its centroid, normal, area and a probing target (section VI): the point
farthest from the leaf's border, approached along the surface normal.

Pure: arrays in, :class:`TofSegmentation` out (no I/O), so it runs as one task per frame.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from processing.tof import surface as S
from processing.tof.params import TofParams


@dataclass
class TofLeaf:
    label: int  # value in TofSegmentation.labels
    pixels: int
    centroid_cm: tuple[float, float, float]  # X, Y, Z in the rig's camera frame at this trigger
    normal: tuple[float, float, float]  # unit, at the centroid, towards the camera
    tilt_deg: float  # angle between the normal and the view axis
    area_cm2: float
    rms_cm: float  # of the fitted surface
    coef: tuple[float, ...]  # f(x, y), processing.tof.surface (origin TofSegmentation.origin_cm)
    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (ToF px, exclusive end)
    target_px: tuple[int, int] | None = None  # (x', y') of the probing target, None = no safe target
    target_cm: tuple[float, float, float] | None = None
    approach: tuple[float, float, float] | None = None  # unit direction the probe moves in (= -normal)
    clearance_px: float = 0.0  # distance of the target from the leaf's border
    # "none" (no safe spot in this frame), "candidate" (this frame alone), then after
    # processing.tof.confirm: "ok" (the neighbouring triggers agree: the one to probe),
    # "refused" (one disagrees), "unconfirmed" (no neighbouring trigger sees it)
    target: str = "none"
    confirm_deg: float = float("nan")  # largest normal difference to the neighbours' surfaces
    confirm_dz_cm: float = float("nan")  # largest depth difference to them
    confirm_views: int = 0  # neighbouring triggers that see the target

    def row(self) -> dict:
        t = self.target_cm or (np.nan,) * 3
        a = self.approach or (np.nan,) * 3
        tp = self.target_px or (-1, -1)
        return dict(leaf=self.label, pixels=self.pixels, area_cm2=self.area_cm2, rms_cm=self.rms_cm,
                    cx_cm=self.centroid_cm[0], cy_cm=self.centroid_cm[1], cz_cm=self.centroid_cm[2],
                    nx=self.normal[0], ny=self.normal[1], nz=self.normal[2], tilt_deg=self.tilt_deg,
                    has_target=self.target == "ok", target=self.target, tx_px=tp[0], ty_px=tp[1],
                    tx_cm=t[0], ty_cm=t[1], tz_cm=t[2], ax=a[0], ay=a[1], az=a[2],
                    clearance_px=self.clearance_px, confirm_deg=self.confirm_deg,
                    confirm_dz_cm=self.confirm_dz_cm, confirm_views=self.confirm_views,
                    q0=self.coef[0], q1=self.coef[1], q2=self.coef[2], q3=self.coef[3], q4=self.coef[4],
                    q5=self.coef[5], x0=self.bbox[0], y0=self.bbox[1], x1=self.bbox[2], y1=self.bbox[3])


@dataclass
class TofSegmentation:
    labels: np.ndarray  # (valid_rows, 64) int32, 0 = no leaf
    leaves: list[TofLeaf]
    origin_cm: tuple[float, float]  # X, Y origin of the surface coordinates
    seconds: float
    n_initial: int = 0  # Felzenszwalb segments before merging
    note: str | None = None  # why there is nothing (all pixels invalid, ...)
    removed: dict = field(default_factory=dict)  # reason -> count


def _felzenszwalb(feat: np.ndarray, p: TofParams) -> np.ndarray:
    from skimage.segmentation import felzenszwalb

    return felzenszwalb(feat, scale=p.fz_scale, sigma=p.fz_sigma, min_size=p.fz_min_size, channel_axis=-1)


def _edges(lab: np.ndarray, P: np.ndarray, d3d: float) -> set[tuple[int, int]]:
    """Label pairs with a 4-adjacent pixel pair closer than ``d3d`` in 3-D."""
    out = set()
    for a, b, pa, pb in ((lab[:, :-1], lab[:, 1:], P[:, :-1], P[:, 1:]), (lab[:-1], lab[1:], P[:-1], P[1:])):
        m = (a != b) & (a > 0) & (b > 0)
        m &= np.linalg.norm(pa - pb, axis=-1) < d3d
        la, lb = a[m], b[m]
        out.update(zip(np.minimum(la, lb).tolist(), np.maximum(la, lb).tolist()))
    return out


class _Graph:
    """Segments as moment sums with union-find; edges in a heap keyed by dissimilarity."""

    def __init__(self, mom: S.Moments, amp_sum: np.ndarray, p: TofParams):
        self.m, self.amp, self.p = mom, amp_sum.astype(float), p
        k = len(mom.n)
        self.parent = np.arange(k)
        self.coef = S.fit_many(mom.AtA, mom.Atz, mom.n, p.ridge)  # (K, 6)
        self.nbrs: dict[int, set[int]] = {i: set() for i in range(k)}
        self.version = np.zeros(k, int)
        self.heap: list = []

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def _merged(self, i: int, j: int):
        """(coefficients, mean square error) of the surface fitted to i and j together."""
        m = self.m
        AtA, Atz, ztz, n = m.AtA[i] + m.AtA[j], m.Atz[i] + m.Atz[j], m.ztz[i] + m.ztz[j], m.n[i] + m.n[j]
        coef = S.fit(AtA, Atz, n, self.p.ridge)
        return coef, S.mse(coef, AtA, Atz, ztz, n)

    def _push(self, i: int, j: int) -> None:
        """One new edge after a merge, as :meth:`push_all` (scalar code is quicker for a merge's few
        edges); between segments with surfaces of their own the merged fit waits until the edge is
        popped (most are stale by then)."""
        m, p = self.m, self.p
        if abs(self.amp[i] / m.n[i] - self.amp[j] / m.n[j]) > p.amp_merge:
            return
        coef = None
        if min(m.n[i], m.n[j]) >= p.min_fit_px:
            e_d = min(S.mse(self.coef[j], m.AtA[i], m.Atz[i], m.ztz[i], m.n[i]),
                      S.mse(self.coef[i], m.AtA[j], m.Atz[j], m.ztz[j], m.n[j]))
        else:
            coef, e_d = self._merged(i, j)
        if e_d < p.d_merge_cm2:
            heapq.heappush(self.heap, (e_d, i, j, self.version[i], self.version[j], coef))

    def push_all(self, I: np.ndarray, J: np.ndarray) -> None:
        """Edges (I[q], J[q]) into the heap, costed at once: seed 001's e_d = min(E_i/j, E_j/i)
        and the merged surface's own error must stay below d_merge (and the amplitudes close)."""
        m, p = self.m, self.p
        if len(I) == 0:
            return
        n = m.n
        keep = np.abs(self.amp[I] / n[I] - self.amp[J] / n[J]) <= p.amp_merge
        I, J = I[keep], J[keep]
        C = self.coef
        e_ij = S.mse_many(C[J], m.AtA[I], m.Atz[I], m.ztz[I], n[I])
        e_ji = S.mse_many(C[I], m.AtA[J], m.Atz[J], m.ztz[J], n[J])
        # a piece too small for its own surface (a plane or less) is judged by the merged fit alone
        own = np.minimum(n[I], n[J]) >= p.min_fit_px
        keep = ~own | (np.minimum(e_ij, e_ji) < p.d_merge_cm2)  # else e_d is already too large
        I, J, e_d, own = I[keep], J[keep], np.minimum(e_ij, e_ji)[keep], own[keep]
        AtA, Atz, ztz, nn = m.AtA[I] + m.AtA[J], m.Atz[I] + m.Atz[J], m.ztz[I] + m.ztz[J], n[I] + n[J]
        coef = S.fit_many(AtA, Atz, nn, p.ridge)
        e_m = S.mse_many(coef, AtA, Atz, ztz, nn)
        e_d = np.where(own, e_d, e_m)
        ok = (e_d < p.d_merge_cm2) & (e_m < p.d_merge_cm2)
        v = self.version
        for q in np.nonzero(ok)[0]:
            i, j = int(I[q]), int(J[q])
            heapq.heappush(self.heap, (float(e_d[q]), i, j, v[i], v[j], coef[q]))

    def merge_all(self) -> None:
        m = self.m
        while self.heap:
            _, i, j, vi, vj, coef = heapq.heappop(self.heap)  # (the sums are unchanged since: versions)
            if self.version[i] != vi or self.version[j] != vj or self.find(i) != i or self.find(j) != j:
                continue
            if coef is None:  # the merged surface must fit too
                coef, e_m = self._merged(i, j)
                if e_m >= self.p.d_merge_cm2:
                    continue
            self.parent[j] = i
            m.AtA[i] += m.AtA[j]
            m.Atz[i] += m.Atz[j]
            m.ztz[i] += m.ztz[j]
            m.n[i] += m.n[j]
            self.amp[i] += self.amp[j]
            self.coef[i] = coef
            self.version[i] += 1
            nb = {self.find(k) for k in (self.nbrs[i] | self.nbrs.pop(j))} - {i}
            self.nbrs[i] = nb
            for k in nb:
                self.nbrs[k].discard(j)
                self.nbrs[k].add(i)
                self._push(min(i, k), max(i, k))


def segment_frame(distance_m: np.ndarray, amplitude: np.ndarray, tof_model, params: TofParams | None = None,
                  height_cm: float | None = None) -> TofSegmentation:
    """Segment one O3D201 frame (64 x 50 as stored; only ``tof_model.valid_rows`` rows are optical).

    ``distance_m`` <= 0 or NaN = invalid pixel. Coordinates come from the calibration's ToF
    model (``calibration.models.ToFModel``) in the rig's camera frame at this trigger;
    ``height_cm``: the rig's height above the floor (the session records it), so segments
    below ``params.min_height_cm`` (pots, their labels) count as off the plant."""
    t0 = time.perf_counter()
    p = params or TofParams()
    rows = tof_model.valid_rows
    d = np.asarray(distance_m, float)[:rows]
    amp = np.asarray(amplitude, float)[:rows]
    h, w = d.shape
    valid = np.isfinite(d) & (d > 0)
    empty = np.zeros((h, w), np.int32)
    if valid.sum() < p.min_px:
        return TofSegmentation(empty, [], (0.0, 0.0), time.perf_counter() - t0,
                               note=f"only {int(valid.sum())} of {h * w} ToF pixels valid: no leaves")
    Z = np.where(valid, tof_model.z_from_tof(np.where(valid, d, 1.0)), np.nan)
    valid &= _agreeing_neighbours(Z, p.jump_cm) >= p.jump_min_nbrs
    Z[~valid] = np.nan
    if valid.sum() < p.min_px:
        return TofSegmentation(empty, [], (0.0, 0.0), time.perf_counter() - t0,
                               note=f"only {int(valid.sum())} of {h * w} ToF pixels valid after the "
                                    "jump-edge filter: no leaves")
    yp, xp = np.mgrid[0:h, 0:w].astype(float)
    X, Y = tof_model.backproject(xp, yp, np.where(valid, Z, 1.0))
    la = np.log(np.maximum(amp, 1.0))
    zfeat = np.where(valid, Z, p.plant_z_max_cm + 100.0) / p.depth_unit_cm
    seg = _felzenszwalb(np.dstack([la, zfeat]), p) + 1
    seg[~valid] = 0
    lab = _components(seg)
    k = int(lab.max()) + 1
    P = np.dstack([X, Y, np.where(valid, Z, 1e6)])
    ox, oy = float(np.nanmedian(X[valid])), float(np.nanmedian(Y[valid]))
    fx, fy = (X - ox) / S.UNIT_CM, (Y - oy) / S.UNIT_CM
    v = lab.ravel() > 0
    flat = lab.ravel()[v]
    mom = S.Moments.of_labels(flat, fx.ravel()[v], fy.ravel()[v], Z.ravel()[v], k)
    g = _Graph(mom, np.bincount(flat, la.ravel()[v], minlength=k), p)
    mean_z = mom.Atz[:, 5] / np.maximum(mom.n, 1)
    on_plant = (mean_z >= p.plant_z_min_cm) & (mean_z <= p.plant_z_max_cm)
    edges = [(i, j) for i, j in _edges(lab, P, p.d3d_cm) if on_plant[i] and on_plant[j]]
    for i, j in edges:
        g.nbrs[i].add(j)
        g.nbrs[j].add(i)
    I, J = (np.array(x, int) for x in zip(*edges)) if edges else (np.zeros(0, int), np.zeros(0, int))
    g.push_all(I, J)
    g.merge_all()
    roots = np.array([g.find(i) for i in range(k)])
    merged = roots[lab]
    merged[lab == 0] = 0
    out, leaves, removed = np.zeros((h, w), np.int32), [], dict(small=0, steep=0, off_plant=0)
    cand = [r for r in np.unique(merged) if r > 0]
    for r in cand:
        n = mom.n[r]
        zc = mom.Atz[r, 5] / n
        yc = mom.AtA[r, 4, 5] / n * S.UNIT_CM + oy  # mean Y from the sums of y
        low = height_cm is not None and height_cm - yc < p.min_height_cm
        if low or not (p.plant_z_min_cm <= zc <= p.plant_z_max_cm):
            removed["off_plant"] += 1
            continue
        if n < p.min_px:
            removed["small"] += 1
            continue
        mask = merged == r
        leaf = _leaf(mask, X, Y, Z, g.coef[r], (ox, oy), mom, r, tof_model, p)
        if leaf.tilt_deg > p.max_tilt_deg:
            removed["steep"] += 1
            continue
        leaves.append(leaf)
    # label 1 = nearest leaf (as processing.segment's convention)
    leaves.sort(key=lambda lf: lf.centroid_cm[2])
    for new, lf in enumerate(leaves, 1):
        out[merged == lf.label] = new
        lf.label = new
    return TofSegmentation(out, leaves, (ox, oy), time.perf_counter() - t0, n_initial=k - 1, removed=removed)


def _agreeing_neighbours(Z: np.ndarray, tol: float) -> np.ndarray:
    """How many of each pixel's 8 neighbours lie within ``tol`` of its depth (NaN never agrees)."""
    P = np.pad(Z, 1, constant_values=np.nan)
    h, w = Z.shape
    n = np.zeros(Z.shape, np.int32)
    with np.errstate(invalid="ignore"):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy or dx:
                    n += np.abs(P[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] - Z) < tol
    return n


def _components(seg: np.ndarray) -> np.ndarray:
    """Split every segment into its 4-connected pieces (invalid pixels cut a segment)."""
    from skimage.measure import label

    return label(seg, background=0, connectivity=1).astype(np.int32)


def _leaf(mask, X, Y, Z, coef, origin, mom, r, tm, p: TofParams) -> TofLeaf:
    ox, oy = origin
    ys, xs = np.nonzero(mask)
    Xs, Ys, Zs = X[ys, xs], Y[ys, xs], Z[ys, xs]
    cx, cy, cz = float(Xs.mean()), float(Ys.mean()), float(Zs.mean())
    nrm = S.normal(coef, (cx - ox) / S.UNIT_CM, (cy - oy) / S.UNIT_CM)
    tilt = float(np.degrees(np.arccos(min(1.0, abs(nrm[2])))))
    # area: each pixel's footprint (Z/f)² on the plane Z = const, over the surface's |n_z|
    npx = S.normal(coef, (Xs - ox) / S.UNIT_CM, (Ys - oy) / S.UNIT_CM)
    stretch = 1.0 / np.maximum(np.abs(npx[:, 2]), 0.25)
    area = float(np.sum((Zs / tm.f) ** 2 * stretch))
    rms = float(np.sqrt(S.mse(coef, mom.AtA[r], mom.Atz[r], mom.ztz[r], mom.n[r])))
    leaf = TofLeaf(label=int(r), pixels=int(mask.sum()), centroid_cm=(cx, cy, cz), normal=tuple(map(float, nrm)),
                   tilt_deg=tilt, area_cm2=area, rms_cm=rms, coef=tuple(map(float, coef)),
                   bbox=(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1))
    _target(leaf, mask, ys, xs, tm, coef, origin, p)
    return leaf


def _target(leaf: TofLeaf, mask, ys, xs, tm, coef, origin, p: TofParams) -> None:
    """The pixel farthest from the leaf's border (the frame edge and invalid pixels are border too:
    the zero padding and the mask see to that)."""
    if leaf.rms_cm > p.probe_max_rms_cm or leaf.pixels < p.probe_min_leaf_px:
        return
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    sub = np.pad(mask[y0:y1, x0:x1], 1)
    edt = ndimage.distance_transform_edt(sub)[1:-1, 1:-1]
    best = float(edt.max())
    if best < p.probe_min_px:
        return
    # among the pixels of (nearly) the best clearance, the one nearest the leaf's centre
    cand = np.argwhere(edt >= best - 0.5)
    cy_px, cx_px = ys.mean() - y0, xs.mean() - x0
    ty, tx = cand[np.argmin((cand[:, 0] - cy_px) ** 2 + (cand[:, 1] - cx_px) ** 2)]
    ty, tx = int(ty + y0), int(tx + x0)
    ox, oy = origin
    z = leaf.centroid_cm[2]
    for _ in range(3):  # the surface point on the ray of the target pixel
        X, Y = tm.backproject(tx, ty, z)
        z = float(S.evaluate(coef, (X - ox) / S.UNIT_CM, (Y - oy) / S.UNIT_CM))
    X, Y = tm.backproject(tx, ty, z)
    n = S.normal(coef, (float(X) - ox) / S.UNIT_CM, (float(Y) - oy) / S.UNIT_CM)
    leaf.target_px = (tx, ty)
    leaf.target_cm = (float(X), float(Y), z)
    leaf.approach = tuple(float(-c) for c in n)
    leaf.clearance_px = float(edt[ty - y0, tx - x0])
    leaf.target = "candidate"
