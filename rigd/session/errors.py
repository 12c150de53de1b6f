"""The one error type the session store raises for a person to read."""

from __future__ import annotations

from rigd.errors import UserError


class SessionError(UserError):
    """A session file or directory problem: bad file, lock held, disk too full.

    ``exit_code`` is 2 (bad input) unless a caller says otherwise.
    """


class SessionDamaged(SessionError):
    """A rigd session whose file is damaged: truncated, left open by a crashed writer, unreadable parts.

    Bad input to every command that uses the file (exit 2: run ``rigd session recover`` or use another
    copy); ``rigd session check`` turns it into its verdict "damaged" (exit 1, as ``cmp``/``diff`` say
    "differ").
    """
