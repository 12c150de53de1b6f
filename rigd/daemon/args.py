"""The arguments of every control command, as pydantic models shared by client and server.

The client validates before it connects (a typo is bad input, exit 2, no device is
touched); the server validates every request again (other clients exist) and answers
``bad_args`` naming the field. The row-id rule is the session writer's
(:data:`rigd.session.layout.ROW_ID_PATTERN`), so a row the writer would refuse is
refused before any device is brought up.
"""

from __future__ import annotations

import re
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from rigd.session import layout as L

TEXT_MAX = 1000  # operator, note: stored in the session's attributes
MAX_TRIGGERS_MAX = 10**9


class ArgsError(ValueError):
    """A command's arguments are wrong; ``field`` names the first bad one."""

    def __init__(self, cmd: str, field: str, message: str):
        super().__init__(f"{cmd}: {field}: {message}")
        self.cmd, self.field, self.message = cmd, field, message


class _Args(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class NoArgs(_Args):
    """Commands without arguments (status, hz, jitter, stop, pause, resume, ping)."""


class ScanStart(_Args):
    row: str
    operator: str = Field("", max_length=TEXT_MAX)
    note: str = Field("", max_length=TEXT_MAX)
    max_triggers: int | None = Field(None, ge=1, le=MAX_TRIGGERS_MAX)

    @field_validator("row")
    @classmethod
    def _row(cls, v: str) -> str:
        if not re.match(L.ROW_ID_PATTERN, v):
            raise ValueError(f"{v[:40]!r} is not a row id: use {L.ROW_ID_RULE}")
        return v


class Subscribe(_Args):
    interval_s: float | None = Field(None, ge=0.05, le=60)


MODELS: dict[str, type[_Args]] = {"scan.start": ScanStart, "subscribe": Subscribe}


def validate(cmd: str, args: dict[str, Any]) -> _Args:
    """The validated arguments of ``cmd``; raises :class:`ArgsError`."""
    model = MODELS.get(cmd, NoArgs)
    try:
        return model.model_validate(args)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        field = ".".join(str(x) for x in err["loc"]) or "args"
        if err["type"] == "extra_forbidden":
            known = ", ".join(model.model_fields) or "no arguments"
            raise ArgsError(cmd, field, f"unknown argument ({cmd} takes {known})") from None
        if err["type"] == "missing":
            raise ArgsError(cmd, field, "missing (required)") from None
        msg = err["msg"].removeprefix("Value error, ")
        raise ArgsError(cmd, field, msg[0].lower() + msg[1:]) from None
