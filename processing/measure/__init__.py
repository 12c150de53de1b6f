"""Leaf measurement: 3-D surface area (seed 000 section 6)."""
