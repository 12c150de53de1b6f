"""The calibration file: per-rig camera parameters with provenance, as versioned JSON.

The session writer copies this JSON into each session's ``/calibration``; the
processing stage gets the camera models back with
``load_calibration(p).rig("rig0").colour_model()`` / ``.tof_model()``.
"""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from calibration.board import BoardGeometry
from calibration.errors import CalibrationError
from calibration.models import ColourModel, ToFModel

FORMAT = "rigd-calibration"
FORMAT_VERSION = 1


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PositionResidual(_M):
    capture: str
    z_cm: float
    n_colour: int = Field(description="square pairs (both layers) used for f")
    rms_px: float | None = Field(description="RMS of d - s f / Z, colour px")
    n_tof: int
    rms_tof_px: float | None = Field(description="RMS of d' - s f' / Z, ToF px")
    n_xy: int = 0
    rms_xy_cm: float | None = Field(None, description="RMS of the X0/Y0 residuals, cm")
    depth_residual_cm: float | None = Field(None, description="front layer: Z - (gain z' + offset)")


class FitPoints(_M):
    """The observations behind the fit, for the report plot: [Z_cm, d_px, used(0/1)]."""

    colour: list[tuple[float, float, int]] = []
    tof: list[tuple[float, float, int]] = []
    depth: list[tuple[float, float, int]] = Field([], description="[z'_cm measured, Z_cm, used]")


class RigCalibration(_M):
    name: str
    f: float = Field(gt=0, description="colour focal length, px")
    f_tof: float = Field(gt=0, description="ToF focal length f', px")
    x0_cm: float
    y0_cm: float
    tof_gain: float = Field(gt=0, description="Z_cm = tof_gain * 100 z'_m + tof_offset_cm")
    tof_offset_cm: float
    rms_px: float = Field(description="RMS colour disparity residual over all positions, px")
    rms_tof_px: float
    rms_xy_cm: float
    rms_depth_cm: float
    n_positions: int
    residuals: list[PositionResidual] = []
    points: FitPoints = FitPoints()

    def colour_model(self) -> ColourModel:
        return ColourModel(f=self.f)

    def tof_model(self) -> ToFModel:
        return ToFModel(f=self.f_tof, x0_cm=self.x0_cm, y0_cm=self.y0_cm, gain=self.tof_gain,
                        offset_cm=self.tof_offset_cm)

    def summary(self) -> dict:
        return {"f": self.f, "f_tof": self.f_tof, "x0_cm": self.x0_cm, "y0_cm": self.y0_cm,
                "tof_gain": self.tof_gain, "tof_offset_cm": self.tof_offset_cm, "rms_px": self.rms_px}


class Provenance(_M):
    captures: list[str]
    created_utc: str = Field(default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds"))
    software: str = "rigd"
    labels: str = Field("builtin", description="where the LDA training labels came from")
    baseline_cm: float
    board: BoardGeometry


class Calibration(_M):
    format: Literal["rigd-calibration"] = FORMAT
    format_version: int = FORMAT_VERSION
    provenance: Provenance
    rigs: dict[str, RigCalibration]

    def rig(self, name: str) -> RigCalibration:
        try:
            return self.rigs[name]
        except KeyError:
            raise CalibrationError(f"calibration has no rig {name!r} (it has {', '.join(self.rigs) or 'none'})") \
                from None

    def to_json(self) -> str:
        return self.model_dump_json(indent=1)

    @property
    def id(self) -> str:
        """A stable id of this calibration: the first 16 hex digits of the SHA-256 of its JSON."""
        import hashlib

        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    @property
    def date(self) -> str:
        """When it was solved (UTC, ISO 8601)."""
        return self.provenance.created_utc

    def save(self, path: str | Path) -> Path:
        """Write atomically (temporary file + rename); a failed write leaves nothing behind."""
        p = Path(path)
        if p.is_dir():
            raise CalibrationError(f"output {p} is a directory", hint="give a file name, e.g. calib.json")
        tmp = p.with_name(p.name + ".tmp")
        try:
            tmp.write_text(self.to_json())
            tmp.replace(p)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise CalibrationError(f"output {p}: cannot write: {exc.strerror or exc}") from None
        return p

    def summary(self) -> dict:
        return {"rigs": {n: r.summary() for n, r in self.rigs.items()}}


def parse_calibration(text: str, source: str = "calibration") -> Calibration:
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{source}: not valid JSON ({exc})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CalibrationError(f"{source}: not a {FORMAT} file")
    if raw.get("format_version") != FORMAT_VERSION:
        raise CalibrationError(f"{source}: format_version {raw.get('format_version')!r} not supported "
                               f"(this software reads {FORMAT_VERSION})")
    try:
        return Calibration.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise CalibrationError(f"{source}: field {'.'.join(map(str, err['loc']))}: {err['msg']}") from None


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration JSON file; clear :class:`CalibrationError` on any problem."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise CalibrationError(f"calibration file {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"calibration file {p}: cannot read ({exc})") from None
    return parse_calibration(text, str(p))
