"""The whole trolley's configuration as pydantic v2 models, loaded from TOML.

Where the file comes from, in order: an explicit ``--config`` path, the
``RIGD_CONFIG`` environment variable, then ``/etc/rigd/rigd.toml``.

Every validation problem becomes one line naming the dotted path and the value,
e.g. ``rigs[2].tof.host: 'abc' is not an IP address``; see :func:`format_errors`.
"""

from __future__ import annotations

import ipaddress
import json
import os
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from rigd.errors import ConfigError
from rigd.session.codecs import DEFAULT as DEFAULT_CODEC
from rigd.session.codecs import NAMES as CODEC_NAMES

DEFAULT_CONFIG_PATH = Path("/etc/rigd/rigd.toml")
ENV_CONFIG = "RIGD_CONFIG"


class _Model(BaseModel):
    # Unknown keys are typos until proven otherwise.
    model_config = ConfigDict(extra="forbid", validate_default=True)


def _tcp_url(v: str) -> str:
    """A device URL of the fake trolley's form (``tcp://HOST:PORT``; drivers.wire says what is valid)."""
    from drivers.wire import parse_url

    parse_url(v)
    return v


class ColourCameraConfig(_Model):
    """A V4L2 colour camera read through OpenCV."""

    device: str = Field("/dev/video0", description="V4L2 device path or index, or tcp://HOST:PORT for a "
                                                    "frame server such as `rigd fake trolley`")
    width: int = Field(1280, gt=0)
    height: int = Field(480, gt=0)
    pixel_format: str = Field("YUYV", min_length=4, max_length=4, description="FourCC")
    exposure_us: int = Field(2000, gt=0, le=1_000_000)
    gain: float = Field(1.0, ge=0)

    @field_validator("device")
    @classmethod
    def _stream_url_ok(cls, v: str) -> str:
        return _tcp_url(v) if v.startswith("tcp:") else v


class ToFConfig(_Model):
    """An ifm O3D201 on Ethernet."""

    host: str = "192.168.0.69"
    xmlrpc_port: int = Field(8080, ge=1, le=65535)
    data_port: int = Field(50002, ge=1, le=65535)
    modulation_frequency: int = Field(0, ge=0, le=3, description="0=23 MHz 1=20.4 2=20.6 3=double")
    integration_time_us: int = Field(500, ge=1, le=5000)
    integration_time2_us: int = Field(2000, ge=1, le=5000)
    exposure_slot: int = Field(0, ge=0, le=3, description="stagger slot when frequencies collide")
    median_filter: bool = False
    mean_filter: bool = False
    timeout_s: float = Field(2.0, gt=0, le=60)

    @field_validator("host")
    @classmethod
    def _host_is_ip(cls, v: str) -> str:
        try:
            ipaddress.ip_address(v)
        except ValueError:
            raise ValueError("is not an IP address") from None
        return v


class FlashConfig(_Model):
    channel: int = Field(0, ge=0, le=3)
    pulse_us: int = Field(500, ge=10, le=20_000)


class RigConfig(_Model):
    name: str = Field("", description="defaults to rig<N>")
    height_cm: float = Field(..., ge=0, le=400)
    colour: ColourCameraConfig = ColourCameraConfig()
    tof: ToFConfig = ToFConfig()
    flash: FlashConfig = FlashConfig()


class DepthCamConfig(_Model):
    """The optional USB RGB-D camera (seed 003: Percipio FM810-HD-like)."""

    vid: int = Field(0x04B4, ge=0, le=0xFFFF)
    pid: int = Field(0x1003, ge=0, le=0xFFFF)
    serial: str | None = None
    url: str | None = Field(None, description="tcp://HOST:PORT: the camera's USB forwarded from another "
                                              "process (`rigd fake trolley`); unset = the local USB bus")
    # Grey level -> mm mapping: depth_mm = offset_mm + level * mm_per_level (a calibrated value).
    depth_offset_mm: float = 600.0
    depth_mm_per_level: float = Field(0.78125, gt=0)
    timeout_s: float = Field(2.0, gt=0, le=60)

    @field_validator("vid", "pid", mode="before")
    @classmethod
    def _hex_ok(cls, v: Any) -> Any:
        if isinstance(v, str):
            try:
                return int(v, 16) if v.lower().startswith("0x") else int(v)
            except ValueError:
                raise ValueError("is not a USB id (write 0x04b4 or 1204)") from None
        return v

    @field_validator("url")
    @classmethod
    def _url_ok(cls, v: str | None) -> str | None:
        return _tcp_url(v) if v is not None else v


class ControllerConfig(_Model):
    """The trigger/flash micro-controller on USB-serial."""

    port: str = "/dev/rigd-trigger"
    baud: int = Field(115200, gt=0)
    timeout_s: float = Field(1.0, gt=0, le=60)


class TimeTrigger(_Model):
    mode: Literal["time"] = "time"
    interval_s: float = Field(0.5, gt=0, le=3600)
    clock: Literal["host", "controller"] = Field(
        "host", description="host: the daemon fires on its monotonic grid; controller: the controller's own timer "
        "(µs-exact spacing, interval_s must be 0.001..60)")

    @model_validator(mode="after")
    def _controller_timer_range(self) -> "TimeTrigger":
        if self.clock == "controller" and not 0.001 <= self.interval_s <= 60:
            raise ValueError("interval_s must be 0.001..60 with clock = 'controller' (the controller timer's range)")
        return self


class DistanceTrigger(_Model):
    mode: Literal["distance"] = "distance"
    interval_mm: float = Field(50.0, gt=0, le=10_000)
    ticks_per_mm: float = Field(4.0, gt=0)

    @property
    def interval_ticks(self) -> int:
        return max(1, round(self.interval_mm * self.ticks_per_mm))


TriggerConfig = Annotated[TimeTrigger | DistanceTrigger, Field(discriminator="mode")]


class StorageConfig(_Model):
    directory: Path = Path("/var/lib/rigd/sessions")
    flush: Literal["per-trigger", "every-n"] = "per-trigger"
    flush_every: int = Field(1, ge=1, le=1000, description="triggers per flush when flush='every-n'")
    fsync_every: int = Field(
        0, ge=0, le=1_000_000, description="fsync after this many triggers (0 = only at close); power-loss durability"
    )
    min_free_mb: int = Field(2048, ge=0, description="refuse to start / stop cleanly below this")
    queue_size: int = Field(64, ge=1, le=100_000, description="triggers buffered for the writer")
    compression: Literal[CODEC_NAMES] = Field(  # type: ignore[valid-type]
        DEFAULT_CODEC, description="lossless filter of the image datasets (docs/session-format.md: sizes, speeds, "
                                 "reading with plain h5py / h5dump)")


class ControlConfig(_Model):
    socket: Path = Path("/run/rigd/rigd.sock")
    group: str | None = Field("rigd", description="group allowed to use the socket (None = owner only)")
    mode: int = Field(0o660, ge=0, le=0o777)


class CaptureConfig(_Model):
    frame_deadline_s: float = Field(1.0, gt=0, le=60, description="gather frames of one trigger within this")
    reconnect_max_s: float = Field(10.0, gt=0, description="backoff cap when a device drops out")


class TrolleyConfig(_Model):
    trolley: str = "spy-see"
    calibration: Path | None = Field(
        None, description="calibration JSON in force (from `rigd calibrate solve`); copied into each session")
    rigs: list[RigConfig] = Field(..., min_length=1, max_length=4)
    depthcam: DepthCamConfig | None = None
    controller: ControllerConfig = ControllerConfig()
    trigger: TriggerConfig = DistanceTrigger()
    storage: StorageConfig = StorageConfig()
    control: ControlConfig = ControlConfig()
    capture: CaptureConfig = CaptureConfig()

    @model_validator(mode="after")
    def _names_and_crosstalk(self) -> "TrolleyConfig":
        for i, rig in enumerate(self.rigs):
            if not rig.name:
                rig.name = f"rig{i}"
        names = [r.name for r in self.rigs]
        if len(set(names)) != len(names):
            raise ValueError(f"rig names must be unique, got {names}")
        channels = [r.flash.channel for r in self.rigs]
        if len(set(channels)) != len(channels):
            raise ValueError(f"flash channels must be unique, got {channels}")
        # Two O3D201s on the same modulation frequency blind each other unless their
        # exposures are staggered into different slots.
        seen: dict[tuple[int, int], str] = {}
        for rig in self.rigs:
            key = (rig.tof.modulation_frequency, rig.tof.exposure_slot)
            if key in seen:
                raise ValueError(
                    f"{rig.name} and {seen[key]} share ToF modulation frequency "
                    f"{key[0]} and exposure slot {key[1]}: give them distinct "
                    "modulation_frequency values or distinct exposure_slot values"
                )
            seen[key] = rig.name
        return self

    def snapshot_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), sort_keys=True)


def _dotted(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("time", "distance") and out.endswith("trigger"):
            continue  # the discriminated-union tag adds nothing for people
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def format_errors(err: ValidationError) -> list[str]:
    """One line per problem: ``dotted.path: 'value' message``."""
    lines = []
    for e in err.errors(include_url=False):
        path = _dotted(e["loc"])
        msg = e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if e["type"] == "missing":
            lines.append(f"{path}: missing (required)")
        elif e["type"] == "extra_forbidden":
            lines.append(f"{path}: unknown setting (check the spelling)")
        elif msg.startswith("is ") or msg.startswith("is not"):
            lines.append(f"{path}: {e['input']!r} {msg}")
        elif e["loc"] == ():
            lines.append(f"{path}: {msg}")
        elif isinstance(e.get("input"), dict):
            lines.append(f"{path}: {msg}")
        else:
            lines.append(f"{path}: {e['input']!r}: {msg[0].lower() + msg[1:]}")
    return lines


def parse_config(data: dict[str, Any], source: str = "config") -> TrolleyConfig:
    try:
        return TrolleyConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_errors(err), source=source) from None


def load_calibration_for(path: str | os.PathLike[str], rig_names: list[str]):
    """The calibration file at ``path`` parsed with the calibration package's model; it must cover
    every rig. Raises ValueError (a CalibrationError) naming the problem."""
    from calibration.calib import load_calibration
    from calibration.errors import CalibrationError

    cal = load_calibration(path)
    missing = [n for n in rig_names if n not in cal.rigs]
    if missing:
        raise CalibrationError(f"calibration {path} has no parameters for {', '.join(missing)}")
    return cal


def calibration_problem(exc: ValueError) -> str:
    return getattr(exc, "message", None) or str(exc)


def check_files(cfg: TrolleyConfig, source: str = "config") -> None:
    """What the model cannot see: files the config names must exist and be what they claim."""
    if cfg.calibration is None:
        return
    try:
        load_calibration_for(cfg.calibration, [r.name for r in cfg.rigs])
    except ValueError as exc:
        raise ConfigError([f"calibration: {calibration_problem(exc)}"], source=source) from None


def resolve_config_path(path: str | os.PathLike[str] | None = None) -> Path:
    if path:
        return Path(path)
    env = os.environ.get(ENV_CONFIG)
    if env:
        return Path(env)
    return DEFAULT_CONFIG_PATH


def load_config(path: str | os.PathLike[str] | None = None) -> TrolleyConfig:
    """Load and validate the trolley configuration; raises :class:`ConfigError`."""
    p = resolve_config_path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(
            [f"file not found (give --config FILE or set {ENV_CONFIG}; see systemd/rigd.example.toml)"],
            source=str(p),
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([f"cannot read: {exc}"], source=str(p)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"not valid TOML: {exc}"], source=str(p)) from None
    return parse_config(data, source=str(p))
