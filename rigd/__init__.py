"""rigd — acquisition and rig-control daemon for the Spy-See phenotyping trolley."""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("rigd")
except _metadata.PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+src"
