"""Board-capture directories: what `rigd calibrate capture` and `rigd sim board` write, and solve reads.

Layout (documented in docs/calibration.md)::

    DIR/captures.json                      manifest (CaptureManifest below)
    DIR/<rig>/z<Z>/shot<i>_colour.png      RGB 1280x480, 8-bit
    DIR/<rig>/z<Z>/shot<i>_tof_distance.npy  float32 (50, 64), metres, <= 0 invalid
    DIR/<rig>/z<Z>/shot<i>_tof_amplitude.npy float32 (50, 64)

Shot 1 is taken after the trolley moved ``baseline_cm`` from shot 0.
Loading checks everything up front and raises :class:`CalibrationError` naming the file.
"""

from __future__ import annotations

import json
import os
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from calibration.board import BoardGeometry
from calibration.errors import CalibrationError
from calibration.models import COLOUR_HEIGHT, COLOUR_WIDTH, TOF_ROWS, TOF_WIDTH

MANIFEST = "captures.json"
FORMAT = "rigd-board-captures"
FORMAT_VERSION = 1
SHOTS = 2


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Shot(_M):
    colour: str
    tof_distance: str
    tof_amplitude: str


class Position(_M):
    z_cm: float = Field(gt=0, description="front layer distance from the camera, cm")
    shots: list[Shot] = Field(min_length=SHOTS, max_length=SHOTS)


class CaptureManifest(_M):
    format: str = FORMAT
    format_version: int = FORMAT_VERSION
    created_utc: str
    source: str = Field(description="'sim' or 'live'")
    baseline_cm: float = Field(gt=0)
    board: BoardGeometry
    planned_z_cm: list[float] = Field(default_factory=list)
    rigs: dict[str, list[Position]]


def position_dir(rig: str, z_cm: float) -> str:
    return f"{rig}/z{z_cm:05.1f}"


class CaptureSet:
    """A loaded, validated board-capture directory."""

    def __init__(self, path: Path, manifest: CaptureManifest):
        self.path = path
        self.manifest = manifest

    @property
    def name(self) -> str:
        return str(self.path)

    def rigs(self) -> list[str]:
        return list(self.manifest.rigs)

    def positions(self, rig: str) -> list[Position]:
        return self.manifest.rigs[rig]

    def load_shot(self, rig: str, pos: Position, shot: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(colour RGB uint8, tof distance m, tof amplitude), validated."""
        s = pos.shots[shot]
        return (_read_colour(self.path / s.colour), _read_tof(self.path / s.tof_distance),
                _read_tof(self.path / s.tof_amplitude))


def _read_colour(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CalibrationError(f"{path}: not a readable PNG image")
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise CalibrationError(f"{path}: expected 8-bit RGB, got shape {img.shape} {img.dtype}")
    if img.shape[:2] != (COLOUR_HEIGHT, COLOUR_WIDTH):
        raise CalibrationError(f"{path}: wrong resolution {img.shape[1]}x{img.shape[0]}, "
                               f"expected {COLOUR_WIDTH}x{COLOUR_HEIGHT}")
    return img[..., ::-1].copy()


def _read_tof(path: Path) -> np.ndarray:
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise CalibrationError(f"{path}: not a readable .npy array ({exc})") from None
    if a.shape != (TOF_ROWS, TOF_WIDTH):
        raise CalibrationError(f"{path}: wrong resolution {a.shape}, expected ({TOF_ROWS}, {TOF_WIDTH}) rows x cols")
    if not np.issubdtype(a.dtype, np.floating):
        raise CalibrationError(f"{path}: expected float32 values, got {a.dtype}")
    bad = ~np.isfinite(a)
    if bad.any():  # invalid pixels are stored as <= 0; NaN/inf means the frame itself is broken
        r, c = (int(v) for v in np.argwhere(bad)[0])
        raise CalibrationError(f"{path}: {int(bad.sum())} of {a.size} pixels are NaN or infinite "
                               f"(first at row {r}, col {c}); invalid pixels must be <= 0",
                               hint="re-capture this board position")
    return a.astype(np.float32)


def load_captures(path: str | Path) -> CaptureSet:
    """Read and validate a capture directory (or its captures.json)."""
    p = Path(path)
    if p.is_file() and p.name == MANIFEST:
        p = p.parent
    mpath = p / MANIFEST
    if not mpath.is_file():
        raise CalibrationError(f"capture {p}: no {MANIFEST} (not a board-capture directory)")
    try:
        raw = json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"capture {mpath}: corrupt manifest ({exc})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CalibrationError(f"capture {mpath}: not a {FORMAT} manifest")
    if raw.get("format_version") != FORMAT_VERSION:
        raise CalibrationError(f"capture {mpath}: format_version {raw.get('format_version')!r} "
                               f"not supported (this software reads {FORMAT_VERSION})")
    try:
        man = CaptureManifest.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        raise CalibrationError(f"capture {mpath}: field {where}: {err['msg']}") from None
    if not man.rigs:
        raise CalibrationError(f"capture {mpath}: no rigs captured")
    for rig, positions in man.rigs.items():
        if not positions:
            raise CalibrationError(f"capture {mpath}: rig {rig} has no board positions")
        have = [round(q.z_cm, 3) for q in positions]
        missing = [z for z in man.planned_z_cm if round(z, 3) not in have]
        if missing:
            raise CalibrationError(f"capture {p}: rig {rig} is missing board positions "
                                   f"{', '.join(f'{z:g}' for z in missing)} cm of the planned range",
                                   hint="re-run `rigd calibrate capture` for those positions")
        if len(set(have)) != len(have):
            raise CalibrationError(f"capture {mpath}: rig {rig} lists a board position twice")
        for q in positions:
            for s in q.shots:
                for f in (s.colour, s.tof_distance, s.tof_amplitude):
                    if Path(f).is_absolute() or ".." in Path(f).parts:
                        raise CalibrationError(f"capture {mpath}: rig {rig} Z={q.z_cm:g} cm: file {f!r} "
                                               "must be a path inside the capture directory")
                    if not (p / f).is_file():
                        raise CalibrationError(f"capture {p}: rig {rig} Z={q.z_cm:g} cm: missing file {f}")
    return CaptureSet(p, man)


class CaptureWriter:
    """Writes a capture directory; the manifest is rewritten (atomically) after every position."""

    def __init__(self, path: str | Path, board: BoardGeometry, baseline_cm: float, source: str,
                 planned_z_cm: list[float] | None = None):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.manifest = CaptureManifest(created_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                        source=source, baseline_cm=baseline_cm, board=board,
                                        planned_z_cm=list(planned_z_cm or []), rigs={})

    def add_position(self, rig: str, z_cm: float,
                     shots: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        import cv2

        if len(shots) != SHOTS:
            raise ValueError(f"a board position needs {SHOTS} shots")
        rel = position_dir(rig, z_cm)
        (self.path / rel).mkdir(parents=True, exist_ok=True)
        entries = []
        for i, (colour, dist, amp) in enumerate(shots):
            names = Shot(colour=f"{rel}/shot{i}_colour.png", tof_distance=f"{rel}/shot{i}_tof_distance.npy",
                         tof_amplitude=f"{rel}/shot{i}_tof_amplitude.npy")
            if not cv2.imwrite(str(self.path / names.colour), np.ascontiguousarray(colour[..., ::-1]),
                               [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                raise OSError(f"cannot write {self.path / names.colour}")
            np.save(self.path / names.tof_distance, np.asarray(dist, np.float32))
            np.save(self.path / names.tof_amplitude, np.asarray(amp, np.float32))
            entries.append(names)
        plist = [q for q in self.manifest.rigs.get(rig, []) if round(q.z_cm, 3) != round(z_cm, 3)]
        plist.append(Position(z_cm=z_cm, shots=entries))
        plist.sort(key=lambda q: q.z_cm)
        self.manifest.rigs[rig] = plist
        self.write_manifest()

    def write_manifest(self) -> Path:
        tmp = self.path / (MANIFEST + ".tmp")
        tmp.write_text(self.manifest.model_dump_json(indent=1))
        os.replace(tmp, self.path / MANIFEST)
        return self.path / MANIFEST
