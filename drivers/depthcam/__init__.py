"""USB RGB-D depth camera (pyusb): ``DepthCamera``; wire format in ``protocol.py`` / ``PROTOCOL.md``."""

from drivers.depthcam.device import DepthCamera, levels_to_mm

__all__ = ["DepthCamera", "levels_to_mm"]
