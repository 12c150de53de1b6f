"""Depth stage (seed 000 section 4): ToF search range, the eq. 9 energy and its optimisers
(SGM default, guided filter, alpha-expansion reference), occlusion check, quality score.
The public entry point is :func:`processing.stereo.match`."""
