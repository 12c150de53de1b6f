"""Compressing frames ahead of the session writer thread.

The writer thread writes triggers strictly in order (the commit protocol depends on it). What
takes it longest with a codec is the compression, which needs no file at all: this pool makes
the compressed chunks of the trigger being written and of the next ones the writer has taken
from its queue (up to ``AHEAD_TRIGGERS``), while the writer thread hands finished chunks to
HDF5. The codecs' encoders release the GIL (rigd/session/codecs.py), so the pool runs on other
cores beside the writer's file I/O, the trigger loop and the camera threads.

Only frames big enough to pay for the hand-off go to the pool; small ones (the ToF images,
13 kB) are encoded inline at write time, where they cost less than a future.
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

AHEAD_TRIGGERS = 2  # triggers taken from the queue before their turn, so that they compress meanwhile
INLINE_BYTES = 64 * 1024  # frames smaller than this are encoded by the writer thread itself


def default_threads() -> int:
    """Encoder threads: two where there are two cores (the chunks of a trigger compress side by side)."""
    return min(2, os.cpu_count() or 1)


class ChunkEncoder:
    def __init__(self, threads: int):
        self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="session-encode")

    def submit(self, col, arr) -> Future | None:
        """Start encoding ``arr`` for ``col`` (a ChunkRows); None when it is left to write time:
        no encoder, small, or not the dataset's shape and type (the writer then records it as corrupt)."""
        if col.encode is None or arr is None:
            return None
        a = np.asarray(arr)
        if a.nbytes < INLINE_BYTES or a.shape != col.shape or a.dtype != col.dtype:
            return None
        return self._pool.submit(col.encode, a)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
