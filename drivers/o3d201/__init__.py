"""ifm O3D201 time-of-flight camera: driver, wire-level fake, recorder. See PROTOCOL.md."""

from drivers.o3d201.device import O3D201Camera

__all__ = ["O3D201Camera"]
