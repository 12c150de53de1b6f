"""Colour camera (OpenCV / V4L2): ``ColourCamera``; fake in ``fake.py``."""

from drivers.colour.device import ColourCamera

__all__ = ["ColourCamera"]
