"""Leaf length from the RGB-D camera (seed 003), one frame at a time.

``params`` (LengthParams) -> ``leaves`` (2g - r - b, opening, depth cuts, tips given back ->
leaf masks) -> ``measure`` (tip and base, projected length BC, height difference AC from the
depth levels, L = sqrt(BC² + AC²), and the 3-D length along the midline through the depth
map; ``surface``: the smooth 1/Z fit both use) -> ``visible`` (is the leaf wholly seen:
image border, depth range, occluders). Pure functions of one frame's RGB, levels and the
level -> mm mapping.
"""
