"""ToF-only leaf segmentation and probing targets (seeds 001/002) on one O3D201 frame.

``params`` (TofParams) -> ``surface`` (quadratic fits from moment sums) -> ``segment``
(Felzenszwalb over-segmentation, the seeds' merging, removal) -> ``leaves`` (per-leaf
centroid, normal, area, probing target). Everything is a pure function of one frame.
"""
