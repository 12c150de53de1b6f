"""Deterministic scene simulator: what each device of the trolley would see, with ground truth."""
