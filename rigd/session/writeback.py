"""Start the kernel's write-back of a session file while it grows (Linux ``sync_file_range``).

Left alone, Linux keeps a written file's pages dirty in memory until about a tenth of RAM is
dirty (or 30 s have passed), then writes them out in a burst; a writer that keeps going is then
throttled, and the fsync at close waits for everything still dirty. Asking for write-out after
each commit (without waiting for it) keeps the disk busy while the writer thread and the
encoder threads work on the next triggers: the close's fsync finds little left to do, less data
sits in memory only, and nothing is dropped from the page cache (live SWMR readers still read
from memory). Durability is unchanged: a commit still promises only what it did before
(docs/session-format.md: ``fsync_every``).
"""

from __future__ import annotations

import ctypes
import sys

_SYNC_FILE_RANGE_WRITE = 2  # <fcntl.h>: start write-out of dirty pages not already under write-out; no wait


def _load():
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).sync_file_range
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int64, ctypes.c_int64, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_sync_file_range = _load()


def start_writeback(fd: int) -> bool:
    """Start write-out of all of ``fd``'s dirty pages (the call releases the GIL and does not wait
    for the disk); False where the system has no such call (then the close's fsync does it all)."""
    if _sync_file_range is None:
        return False
    return _sync_file_range(fd, 0, 0, _SYNC_FILE_RANGE_WRITE) == 0
