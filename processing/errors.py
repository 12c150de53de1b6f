"""The one error type of the processing package.

``processing`` does not import the rigd CLI or daemon (docs/ARCHITECTURE.md), so this is a
``ValueError`` with the same ``exit_code``/``message``/``hint`` shape as
``rigd.errors.UserError``; ``rigd process`` turns it into one line on stderr and exit 2.
"""

from __future__ import annotations


class ProcessingError(ValueError):
    """Bad input to the processing stage; the message names the value."""

    exit_code = 2

    def __init__(self, message: str, *, hint: str | None = None):
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return f"{self.message}\n  hint: {self.hint}" if self.hint else self.message
