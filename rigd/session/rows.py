"""Fast row appends to a growing, unfiltered chunked dataset.

h5py's ``ds[n] = x`` builds selections in Python (~0.1-0.2 ms a call); a
trigger touches ~30 datasets, which cost more than writing the pixels. Here
each dataset keeps its current chunk in memory and hands whole chunks to
``write_direct_chunk`` (no selection, no chunk cache, no conversion), and the
extent is grown with the low-level ``set_extent``. Requires the numpy dtype
identical to the file's (layout.py guarantees it). A dataset with a filter
(``storage.compression``, rigd/session/codecs.py) gets its one-row chunks
encoded by the codec's ``encode`` (the bytes the filter pipeline would store,
made without the GIL, often ahead on the writer's encoder threads) or, for a
codec without one, through HDF5's filter pipeline (a low-level write of one hyperslab).
"""

from __future__ import annotations

import numpy as np


class ChunkRows:
    def __init__(self, ds, encode=None):
        self.id = ds.id
        self.rows = ds.chunks[0]
        self.shape = tuple(ds.shape[1:])
        self.tail = (0,) * len(self.shape)
        self.dtype = ds.dtype
        self.base = 0
        self.buf = np.zeros((self.rows, *self.shape), dtype=self.dtype) if self.rows > 1 else None
        self.filtered = ds.id.get_create_plist().get_nfilters() > 0
        self.encode = encode if self.filtered else None  # array -> the chunk's bytes as the filters store them
        if self.filtered and self.encode is None:
            import h5py

            self._mspace = h5py.h5s.create_simple((1, *self.shape))

    def extend(self, n: int) -> None:
        self.id.set_extent((n, *self.shape))

    def frame(self, n: int, arr: np.ndarray, chunk: bytes | None = None) -> None:
        """Write row ``n`` of a one-row-per-chunk dataset straight from ``arr`` (no copy if contiguous);
        ``chunk``: ``arr`` already encoded (rigd/session/encode.py), written as it is."""
        if chunk is not None or self.encode is not None:
            self.id.write_direct_chunk((n, *self.tail), self.encode(arr) if chunk is None else chunk)
            return
        if self.filtered:
            fspace = self.id.get_space()
            fspace.select_hyperslab((n, *self.tail), (1, *self.shape))
            self.id.write(self._mspace, fspace, np.ascontiguousarray(arr, dtype=self.dtype).reshape(1, *self.shape))
            return
        self.id.write_direct_chunk((n, *self.tail), np.ascontiguousarray(arr))

    def put(self, n: int, value) -> None:
        """Set row ``n`` in the in-memory chunk; :meth:`write` sends the chunk to the file."""
        if self.buf is None:
            self.frame(n, np.asarray(value, dtype=self.dtype).reshape(self.shape))
            return
        if not self.base <= n < self.base + self.rows:
            self.base = n - n % self.rows
            self.buf[...] = 0
        self.buf[n - self.base] = value

    def write(self) -> None:
        if self.buf is not None:
            self.id.write_direct_chunk((self.base, *self.tail), self.buf)
