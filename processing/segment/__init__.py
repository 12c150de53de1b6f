"""Leaf segmentation (seed 000 section 5)."""
