"""Processing stage (seed 000 sections 4-6): a session's colour + ToF frames -> per-leaf 3-D areas.

``tof_range`` (ToF -> colour search range, eqs. 13-15) -> ``stereo`` (dense disparity
inside that range) -> ``leaves`` (segmentation) -> ``area`` (triangle-mesh area) ->
``results`` (the results HDF5); ``run`` chains them over a session. See docs/processing.md.
"""
