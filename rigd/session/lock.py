"""One writer per session: an ``fcntl.flock`` on ``<session_id>.lock`` holding the pid."""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from rigd.session.errors import SessionError


def _holder(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        pid = ""
    return f"pid {pid}" if pid else "another process"


class SessionLock:
    """Exclusive, non-blocking lock; released (and the file removed) by :meth:`release`."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd: int | None = None

    def acquire(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise SessionError(
                    f"{self.path}: session is already being written by {_holder(self.path)}",
                    hint="stop that writer first; two writers on one session would corrupt it",
                ) from None
            raise SessionError(f"{self.path}: cannot lock: {exc.strerror}") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the previous holder unlinked it between our open and flock
            os.close(fd)
            raise SessionError(f"{self.path}: lock file was replaced while locking; try again")
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # while still held: nobody can be mid-acquire on it
        finally:
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None


def is_locked(path: Path) -> str | None:
    """``None`` if nobody holds the lock at ``path``, else a description of the holder."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return _holder(path)
    finally:
        os.close(fd)
    return None
