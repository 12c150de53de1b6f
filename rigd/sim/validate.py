"""Simulator parameters from the command line, validated once for `sim scene` and `sim board`.

The rules themselves are field constraints on the models in :mod:`rigd.sim.params`
(positive focal lengths, finite numbers, …); this module only builds the models from
CLI values and turns a pydantic error into one :class:`UserError` naming the option
the user typed. Nothing is written before these checks pass.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from rigd.errors import UserError

# model field -> CLI option, so a message names what the user typed
OPTIONS = {"f": "--f", "tof_f": "--tof-f", "x0": "--x0", "y0": "--y0", "tof_gain": "--tof-gain",
           "tof_offset_cm": "--tof-offset", "baseline_cm": "--baseline", "sunlight": "--sunlight",
           "n_plants": "--plants"}

# The board's front tiles must cover at least this many ToF pixels to be found (calibration.board).
MIN_TILE_TOF_PX = 4.0


def _fail(exc: ValidationError) -> UserError:
    err = exc.errors(include_url=False)[0]
    loc = [str(x) for x in err["loc"] if not isinstance(x, int)]
    field = loc[-1] if loc else "?"
    return UserError(f"{OPTIONS.get(field, field)}: {err['input']!r}: {err['msg'][0].lower() + err['msg'][1:]}")


def camera(**overrides: Any):
    """CameraParams with the given (non-None) values on top of the defaults."""
    from rigd.sim.params import CameraParams

    try:
        return CameraParams(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as exc:
        raise _fail(exc) from None


def trolley(cam=None, **fields: Any):
    """TrolleyParams with ``cam`` on every rig and the given (non-None) trolley fields."""
    from rigd.sim.params import RigParams, TrolleyParams

    set_ = {k: v for k, v in fields.items() if v is not None}
    try:
        t = TrolleyParams(**set_)
        if cam is not None:
            t = TrolleyParams(**set_, rigs=[RigParams(name=r.name, height_cm=r.height_cm, camera=cam)
                                            for r in t.rigs])
    except ValidationError as exc:
        raise _fail(exc) from None
    return t


def scene(plants: int | None):
    from rigd.sim.params import SceneParams

    try:
        return SceneParams() if plants is None else SceneParams(n_plants=plants)
    except ValidationError as exc:
        raise _fail(exc) from None


def board_distances(zs: list[float], cam, board) -> list[float]:
    """Front-layer distances the board can be found at: > 0 and near enough for the ToF tiles."""
    if not zs or min(zs) <= 0:
        raise UserError("--z: board distances must be positive cm")
    z_max = board.front_square_cm * cam.tof_f / MIN_TILE_TOF_PX
    if max(zs) > z_max:
        raise UserError(f"--z: {max(zs):g} cm is too far: beyond {z_max:.0f} cm a {board.front_square_cm:g} cm "
                        f"tile covers fewer than {MIN_TILE_TOF_PX:g} ToF pixels (f' = {cam.tof_f:g} px)")
    return zs
