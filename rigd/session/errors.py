"""The one error type the session store raises for a person to read."""

from __future__ import annotations

from rigd.errors import UserError


class SessionError(UserError):
    """A session file or directory problem: bad file, lock held, disk too full.

    ``exit_code`` is 2 (bad input) unless a caller says otherwise.
    """
