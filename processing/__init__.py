"""Processing stage (seed 000 sections 4-6): a session's colour + ToF frames -> per-leaf 3-D areas.

``params`` (every parameter, one pydantic model) -> ``plan`` (which image is matched with
which, baseline, skip reason; plain data) -> ``runner`` (executes a plan over a session):
``depth/`` (ToF range eqs. 13-15, the eq. 9 energy and its optimisers, occlusion check,
quality score eqs. 16-18), ``segment/`` (leaves), ``measure/`` (areas), ``results``
(the results HDF5), ``tune`` (section 4.4). ``stereo.match`` is the public matcher.
Imports ``calibration`` and the read side of ``rigd.session`` only. See docs/processing.md.
"""
