"""Least-squares calibration of one rig from board observations (seed 000, eqs. 5-8).

- f from eq. 6, ``argmin_f ||d - s f / Z||^2``, in closed form
  ``f = sum(d/Z) / (s * sum(1/Z^2))``, refitted after dropping outliers
  beyond 4 robust sigmas (MAD) of the residuals; f' the same way from ToF d'.
- X0, Y0: each ToF tile's world position from the colour camera (its colour
  centre back-projected at the known Z with f) against eqs. 7-8 with f';
  least squares in ToF pixels, with the same outlier rejection.
- the z'->Z line: least squares of the known Z (front and back layer) on the
  measured ToF depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from calibration.board import BoardGeometry
from calibration.calib import FitPoints, PositionResidual, RigCalibration
from calibration.detect import Blob, SquareClassifier, detect_colour, detect_tof, match_shots
from calibration.errors import CalibrationError
from calibration.models import ColourModel, ToFModel

MIN_POSITIONS = 3
Z_TOLERANCE = 0.05  # a position whose disparities imply a Z this far off is refused


@dataclass
class PositionObs:
    """What one board position (two shots s apart) shows of one rig."""

    capture: str
    rig: str
    z_cm: float
    colour: list[tuple[Blob, Blob]] = field(default_factory=list)  # matched shot0/shot1 squares
    tof: list[tuple[Blob, Blob]] = field(default_factory=list)
    colour_blobs: tuple[list[Blob], list[Blob]] = ((), ())
    tof_blobs: tuple[list[Blob], list[Blob]] = ((), ())
    tof_front_m: float | None = None
    tof_back_m: float | None = None

    @property
    def label(self) -> str:
        return f"capture {self.capture}: rig {self.rig} Z={self.z_cm:g} cm"


def observe(capture: str, rig: str, z_cm: float, shots, board: BoardGeometry, baseline_cm: float,
            clf: SquareClassifier) -> PositionObs:
    """Detect and match the squares of one position; ``shots`` = [(colour, tof_dist, tof_amp)] * 2."""
    obs = PositionObs(capture, rig, z_cm)
    cb, tb, fronts, backs = [], [], [], []
    for i, (colour, dist, amp) in enumerate(shots):
        blobs = detect_colour(colour, clf)
        if not blobs:
            raise CalibrationError(f"{obs.label} shot {i}: no squares found in the colour image",
                                   hint="is the board in view and lit? for a real board, train with --labels DIR")
        cb.append(blobs)
        tiles, zf, zb = detect_tof(dist, amp, z_cm, board.gap_cm)
        tb.append(tiles)
        fronts.append(zf)
        backs.append(zb)
    sides = {"front": board.front_square_cm, "back": board.back_square_cm}
    obs.colour = match_shots(cb[0], cb[1], baseline_cm, sides, board.front_pitch_cm)
    if not obs.colour:
        raise CalibrationError(f"{obs.label}: no square was found in both shots",
                               hint=f"the two shots must be {baseline_cm:g} cm apart with the board still")
    obs.tof = match_shots(tb[0], tb[1], baseline_cm, sides, board.front_pitch_cm, max_area_change=0.5)
    obs.colour_blobs, obs.tof_blobs = (cb[0], cb[1]), (tb[0], tb[1])
    fr = [z for z in fronts if z is not None]
    bk = [z for z in backs if z is not None]
    obs.tof_front_m = float(np.mean(fr)) if len(fr) == len(fronts) and obs.tof else None
    obs.tof_back_m = float(np.mean(bk)) if len(bk) == len(backs) else None
    return obs


def robust_mask(r: np.ndarray, floor: float, k: float = 4.0) -> np.ndarray:
    med = np.median(r)
    mad = 1.4826 * np.median(np.abs(r - med))
    return np.abs(r - med) <= max(k * mad, floor)


def fit_focal(d: np.ndarray, z: np.ndarray, baseline_cm: float, floor_px: float) -> tuple[float, np.ndarray]:
    """Eq. 6 in closed form with iterative MAD outlier rejection; returns (f, inlier mask)."""
    use = np.ones(len(d), bool)
    f = 0.0
    for _ in range(10):
        f = float(np.sum(d[use] / z[use]) / (baseline_cm * np.sum(1.0 / z[use] ** 2)))
        new = robust_mask(d - baseline_cm * f / z, floor_px)
        if new.sum() < 2 or (new == use).all():
            break
        use = new
    return f, use


def _rms(x) -> float | None:
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else None


def _pair_tof_colour(obs: list[PositionObs], cm: ColourModel, f_tof: float, baseline_cm: float,
                     max_offset_cm: float):
    """For each ToF tile, the colour tile of the same square: rows (pos index, Z, X, Y, x', y', shift)."""
    tm = ToFModel(f=f_tof, x0_cm=0.0, y0_cm=0.0)
    rows = []
    for k, o in enumerate(obs):
        for shot in (0, 1):
            shift = baseline_cm * shot
            fronts = [b for b in o.colour_blobs[shot] if b.layer == "front"]
            if not fronts:
                continue
            X, Y = cm.backproject([b.x for b in fronts], [b.y for b in fronts], o.z_cm, shift)
            for t in o.tof_blobs[shot]:
                Xt, Yt = tm.backproject(t.x, t.y, o.z_cm, shift)  # = X - X0, Y - Y0
                for Xc, Yc in zip(X, Y):
                    if abs(Xc - Xt) < max_offset_cm and abs(Yc - Yt) < max_offset_cm:
                        rows.append((k, o.z_cm, Xc, Yc, t.x, t.y, shift))
    return np.array(rows, float).reshape(-1, 7)


def fit_offsets(rows: np.ndarray, f_tof: float, tm0: ToFModel) -> tuple[float, float, np.ndarray]:
    """Least squares of eqs. 7-8 for X0, Y0 (f' fixed), in ToF pixels, with outlier rejection."""
    _, Z, X, Y, xp, yp, shift = rows.T
    # per observation: X0 = X - shift - (x' - x'm) Z / f'; ToF-pixel residual weight (f'/Z)^2
    ax = X - shift - (xp - tm0.xm) * Z / f_tof
    ay = Y - (yp - tm0.ym) * Z / f_tof
    wgt = (f_tof / Z) ** 2
    use = np.ones(len(Z), bool)
    for _ in range(10):
        x0 = float(np.sum(wgt[use] * ax[use]) / np.sum(wgt[use]))
        y0 = float(np.sum(wgt[use] * ay[use]) / np.sum(wgt[use]))
        rpx = np.hypot(ax - x0, ay - y0) * f_tof / Z
        new = robust_mask(rpx, 0.1) & (rpx < np.median(rpx) + 1.0)
        if new.sum() < 2 or (new == use).all():
            break
        use = new
    return x0, y0, use


def fit_depth_line(zp_cm: np.ndarray, Z: np.ndarray) -> tuple[float, float, np.ndarray]:
    use = np.ones(len(Z), bool)
    gain, off = 1.0, 0.0
    for _ in range(10):
        gain, off = np.polyfit(zp_cm[use], Z[use], 1)
        new = robust_mask(Z - (gain * zp_cm + off), 0.2)
        if new.sum() < 2 or (new == use).all():
            break
        use = new
    return float(gain), float(off), use


def fit_rig(rig: str, obs: list[PositionObs], board: BoardGeometry, baseline_cm: float) -> RigCalibration:
    """All parameters of one rig from its board positions (any number of captures)."""
    if not obs:
        raise CalibrationError(f"rig {rig}: no board positions")
    zs = sorted({round(o.z_cm, 3) for o in obs})
    if len(zs) < MIN_POSITIONS:
        raise CalibrationError(f"rig {rig}: only {len(zs)} distinct board distance(s) "
                               f"({', '.join(f'{z:g}' for z in zs)} cm); need at least {MIN_POSITIONS}",
                               hint="capture the board over 40:120:5 cm")
    s = baseline_cm
    # --- colour f (eq. 6), both layers, each at its own known Z
    pos_c, zc, dc = [], [], []
    for k, o in enumerate(obs):
        for a, b in o.colour:
            pos_c.append(k)
            zc.append(board.layer_z(o.z_cm, a.layer))
            dc.append(a.x - b.x)
    pos_c, zc, dc = np.array(pos_c), np.array(zc), np.array(dc)
    f, use_c = fit_focal(dc, zc, s, floor_px=0.1)
    for k, o in enumerate(obs):  # a whole position off the line means its Z is wrong
        sel = pos_c == k
        z_impl = s * f / np.median(dc[sel] * zc[sel] / o.z_cm)
        if abs(z_impl - o.z_cm) > Z_TOLERANCE * o.z_cm:
            raise CalibrationError(f"{o.label}: inconsistent Z -- the disparities put the board at "
                                   f"{z_impl:.0f} cm", hint="check the Z recorded for this position")
    # --- ToF f'
    pos_t, zt, dt = [], [], []
    for k, o in enumerate(obs):
        for a, b in o.tof:
            pos_t.append(k)
            zt.append(o.z_cm)
            dt.append(a.x - b.x)
    pos_t, zt, dt = np.array(pos_t, int), np.array(zt, float), np.array(dt, float)
    if len({round(z, 3) for z in zt}) < MIN_POSITIONS:
        raise CalibrationError(f"rig {rig}: the ToF camera saw front tiles in both shots at only "
                               f"{len(set(zt.tolist()))} board distance(s); need {MIN_POSITIONS}",
                               hint="are the ToF images of the board? is the layer gap right in the manifest?")
    f_tof, use_t = fit_focal(dt, zt, s, floor_px=0.05)
    # --- X0, Y0
    tm0 = ToFModel(f=f_tof, x0_cm=0.0, y0_cm=0.0)
    rows = _pair_tof_colour(obs, ColourModel(f=f), f_tof, s, board.front_pitch_cm / 2.0)
    if len(rows) < 2:
        raise CalibrationError(f"rig {rig}: no front tile seen by both the colour and the ToF camera")
    x0, y0, use_xy = fit_offsets(rows, f_tof, tm0)
    rxy = np.hypot(rows[:, 2] - rows[:, 6] - (rows[:, 4] - tm0.xm) * rows[:, 1] / f_tof - x0,
                   rows[:, 3] - (rows[:, 5] - tm0.ym) * rows[:, 1] / f_tof - y0)
    # --- z' -> Z line from the front tiles and the back plane
    depth_rows = []  # (position index or -1 for the back plane, measured z' cm, known Z cm)
    for k, o in enumerate(obs):
        if o.tof_front_m is not None:
            depth_rows.append((k, 100 * o.tof_front_m, o.z_cm))
        if o.tof_back_m is not None:
            depth_rows.append((-1, 100 * o.tof_back_m, board.layer_z(o.z_cm, "back")))
    dz_pos, dzp, dZ = np.array(depth_rows, float).reshape(-1, 3).T
    if len(dZ) < 2 or np.ptp(dZ) <= 0:
        raise CalibrationError(f"rig {rig}: too few valid ToF depths of the board for the z'->Z line")
    gain, off, use_z = fit_depth_line(dzp, dZ)
    rz = dZ - (gain * dzp + off)
    # --- residuals per position
    rc = dc - s * f / zc
    rt = dt - s * f_tof / zt
    res = []
    for k, o in enumerate(obs):
        sc, st, sx, sz = (pos_c == k) & use_c, (pos_t == k) & use_t, (rows[:, 0] == k) & use_xy, dz_pos == k
        res.append(PositionResidual(capture=o.capture, z_cm=o.z_cm, n_colour=int(sc.sum()), rms_px=_rms(rc[sc]),
                                    n_tof=int(st.sum()), rms_tof_px=_rms(rt[st]), n_xy=int(sx.sum()),
                                    rms_xy_cm=_rms(rxy[sx]),
                                    depth_residual_cm=float(rz[sz][0]) if sz.any() else None))
    pts = FitPoints(colour=[(float(a), float(b), int(u)) for a, b, u in zip(zc, dc, use_c)],
                    tof=[(float(a), float(b), int(u)) for a, b, u in zip(zt, dt, use_t)],
                    depth=[(float(a), float(b), int(u)) for a, b, u in zip(dzp, dZ, use_z)])
    return RigCalibration(name=rig, f=f, f_tof=f_tof, x0_cm=x0, y0_cm=y0, tof_gain=gain, tof_offset_cm=off,
                          rms_px=_rms(rc[use_c]) or 0.0, rms_tof_px=_rms(rt[use_t]) or 0.0,
                          rms_xy_cm=_rms(rxy[use_xy]) or 0.0, rms_depth_cm=_rms(rz[use_z]) or 0.0,
                          n_positions=len(obs), residuals=res, points=pts)


def observe_captures(capsets: Iterable, clf: SquareClassifier,
                     progress: Callable[[str], None] | None = None) -> dict[str, list[PositionObs]]:
    """Detect squares in every position of every capture set, grouped by rig."""
    by_rig: dict[str, list[PositionObs]] = {}
    for cs in capsets:
        man = cs.manifest
        for rig in cs.rigs():
            for pos in cs.positions(rig):
                shots = [cs.load_shot(rig, pos, i) for i in range(2)]
                by_rig.setdefault(rig, []).append(
                    observe(cs.name, rig, pos.z_cm, shots, man.board, man.baseline_cm, clf))
                if progress:
                    progress(f"{rig} Z={pos.z_cm:g}")
    return by_rig
