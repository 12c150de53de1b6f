"""The one error type of the calibration package.

``calibration`` never imports ``rigd`` (see docs/ARCHITECTURE.md), so this is
not a ``rigd.errors.UserError`` itself; it carries the same ``exit_code``/
``message`` shape and the rigd CLI turns it into one (``rigd.cli.calibrate_cmd``).
"""

from __future__ import annotations


class CalibrationError(ValueError):
    """Bad or insufficient calibration input; the message names the capture/file/field."""

    exit_code = 2

    def __init__(self, message: str, *, hint: str | None = None):
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return f"{self.message} (hint: {self.hint})" if self.hint else self.message
