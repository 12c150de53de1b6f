"""Two-layer-board calibration of the Spy-See rigs (seed 000, section 3) and the camera models.

Imports nothing from :mod:`rigd`; the daemon and the processing stage use it.
"""
