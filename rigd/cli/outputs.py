"""Output files named on the command line: refuse the ones that cannot be written *before* the work.

One rule for every ``-o``/``--output`` of the CLI, so an unwritable output is named as
such (exit 2) instead of surfacing as a traceback, or being blamed on the input, after
minutes of work.
"""

from __future__ import annotations

import os
from pathlib import Path

from rigd.errors import UserError


def check_output_file(path: Path, option: str, *, make_parents: bool = False) -> Path:
    """``path`` can become a regular file: not a directory, in a writable directory.

    ``make_parents``: the command creates missing parent directories, so the nearest
    existing ancestor must be writable instead.
    """
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{option} {path}: is a directory; give a file name inside it")
    parent = path.parent
    if make_parents:
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"{option} {path}: directory {parent} does not exist; create it first")
    # access() reports a read-only file system (EROFS) even to root
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UserError(f"{option} {path}: cannot write there (read-only or permission denied)")
    return path


def write_failed(path: Path, option: str, exc: OSError) -> UserError:
    """The one message for an output write that failed anyway (disk full, permissions changed)."""
    return UserError(f"{option} {path}: cannot write: {exc.strerror or exc}")
