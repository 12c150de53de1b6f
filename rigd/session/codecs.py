"""Lossless compression of a session's image datasets: the codecs offered, by name.

``storage.compression`` in the config names one of :data:`CODECS`; the writer
creates every per-trigger image dataset (colour, ToF distance/amplitude/header,
depth-camera rgb/depth/levels) with its HDF5 filter, and the small per-trigger
tables stay unfiltered (the writer rewrites their current chunk every trigger).

``gzip`` and ``lzf`` are h5py's built-in filters; the ``blosc-*`` and ``zstd``
codecs are HDF5 filter plugins shipped by the ``hdf5plugin`` package (MIT),
which registers them with HDF5 when imported. The writer makes the chunks of gzip and the
blosc codecs itself (:meth:`Codec.encoder`: zlib, python-blosc, both without holding the GIL)
and hands them to HDF5 as they are; the reading side is the HDF5 filter either way. :func:`load_plugins` does that,
and the writer, the reader and recovery call it, so rigd's own tools read every
codec; plain h5py needs ``import hdf5plugin`` first, h5dump needs
``HDF5_PLUGIN_PATH`` (docs/session-format.md). The default was chosen with
bench/session_write.py (figures in docs/session-format.md).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT = "blosc-lz4"


@dataclass(frozen=True)
class Codec:
    name: str
    summary: str
    plugin: bool = False  # needs hdf5plugin (else h5py's own filters)
    h5dump: bool = True   # h5dump can read it (with HDF5_PLUGIN_PATH for a plugin)

    def filter_kwargs(self, itemsize: int) -> dict[str, Any]:
        """``create_dataset`` keyword arguments for a dataset of this item size."""
        if self.name == "none":
            return {}
        if self.name == "gzip":
            return {"compression": "gzip", "compression_opts": 1, "shuffle": itemsize > 1}
        if self.name == "lzf":
            return {"compression": "lzf", "shuffle": itemsize > 1}
        load_plugins()
        import hdf5plugin

        if self.name == "blosc-lz4":
            return dict(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.BITSHUFFLE))
        if self.name == "blosc-zstd":
            return dict(hdf5plugin.Blosc(cname="zstd", clevel=3, shuffle=hdf5plugin.Blosc.BITSHUFFLE))
        if self.name == "zstd":
            return dict(hdf5plugin.Zstd(clevel=3))
        raise AssertionError(self.name)

    def encoder(self, itemsize: int) -> Callable[[np.ndarray], bytes] | None:
        """The chunk bytes the dataset's filter pipeline would store, made here without the GIL
        (python-blosc with its GIL release on, zlib releases it itself); None = let HDF5's
        pipeline filter the chunk (lzf, zstd: no such encoder at hand), which holds the GIL."""
        if self.name == "gzip":
            def gzip(a: np.ndarray) -> bytes:
                raw = _byte_shuffle(a) if itemsize > 1 else memoryview(np.ascontiguousarray(a)).cast("B")
                return zlib.compress(raw, 1)
            return gzip
        if self.name in ("blosc-lz4", "blosc-zstd"):
            import blosc

            _blosc_setup(blosc)
            cname, clevel = ("lz4", 5) if self.name == "blosc-lz4" else ("zstd", 3)
            # The settings are checked once here; per chunk the extension is called directly, because
            # blosc.compress re-checks them and re-parses the library's version string on every call
            # (~30 us with the GIL held, a dozen chunks per trigger).
            blosc.compress(b"\0" * 64, typesize=itemsize, clevel=clevel, shuffle=blosc.BITSHUFFLE, cname=cname)
            ext = getattr(getattr(blosc, "blosc_extension", None), "compress", None)

            def blosc_chunk(a: np.ndarray) -> bytes:
                a = np.ascontiguousarray(a)
                if ext is None:
                    return blosc.compress(a, typesize=itemsize, clevel=clevel, shuffle=blosc.BITSHUFFLE,
                                          cname=cname)
                return ext(a, itemsize, clevel, blosc.BITSHUFFLE, cname)
            return blosc_chunk
        return None


def _byte_shuffle(a: np.ndarray) -> bytes:
    """HDF5's shuffle filter: byte k of every element, then byte k+1, ..."""
    a = np.ascontiguousarray(a)
    return a.view(np.uint8).reshape(-1, a.dtype.itemsize).T.tobytes()


_blosc_ready = False


def _blosc_setup(blosc) -> None:
    global _blosc_ready
    if not _blosc_ready:
        blosc.set_releasegil(True)  # the trigger thread and the camera workers run while a chunk compresses
        blosc.set_nthreads(1)       # one core for the writer; the cameras need the other
        _blosc_ready = True


CODECS: dict[str, Codec] = {c.name: c for c in (
    Codec("none", "no filter (the old layout; fastest to write, largest)"),
    Codec("gzip", "h5py built-in deflate level 1 (+ byte shuffle for floats); readable everywhere"),
    Codec("lzf", "h5py built-in LZF (+ byte shuffle for floats); h5py only, h5dump cannot read it",
          h5dump=False),
    Codec("blosc-lz4", "Blosc LZ4 level 5 with bit shuffle (hdf5plugin)", plugin=True),
    Codec("blosc-zstd", "Blosc Zstd level 3 with bit shuffle (hdf5plugin)", plugin=True),
    Codec("zstd", "plain Zstd level 3 (hdf5plugin)", plugin=True),
)}
NAMES = tuple(CODECS)


def codec(name: str) -> Codec:
    try:
        return CODECS[name]
    except KeyError:
        raise ValueError(f"compression {name!r}: use one of {', '.join(NAMES)}") from None


_loaded = False


def load_plugins() -> bool:
    """Register hdf5plugin's filters with this process's HDF5 (idempotent); False when not installed."""
    global _loaded
    if not _loaded:
        try:
            import hdf5plugin  # noqa: F401 - importing registers the filters
        except ImportError:
            return False
        _loaded = True
    return True
