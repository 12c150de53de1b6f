"""The plan of a processing run as plain data: which image is matched with which, and why not.

Trigger i of a rig is matched with i + 1 (the session's last trigger with i - 1); the
baseline is the measured travel ``(position_mm[j] - position_mm[i]) / 10`` cm (its sign
tells the matcher which way the scene moved). Pure: no I/O, so a plan can be printed,
tested and stored before any image is read.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

MIN_TRAVEL_CM = 0.1  # less than 1 mm of travel is no stereo baseline


@dataclass(frozen=True)
class PairPlan:
    rig: str
    trigger: int
    partner: int
    baseline_cm: float
    skip: str | None = None  # None = process; else "frame" / "nomove"

    @property
    def status(self) -> str:
        return "ok" if self.skip is None else f"skipped-{self.skip}"

    def as_dict(self) -> dict:
        return asdict(self)


def plan_pairs(rigs: dict[str, np.ndarray], position_mm: np.ndarray, rows: range) -> list[PairPlan]:
    """``rigs``: rig name -> per-trigger frame status (0 = ok); ``rows``: the triggers to process."""
    pos = np.asarray(position_mm, float)
    n = len(pos)
    out = []
    for name, status in rigs.items():
        for i in rows:
            j = i + 1 if i + 1 < n else i - 1
            s_cm = float(pos[j] - pos[i]) / 10.0
            skip = None
            if status[i] != 0 or status[j] != 0:
                skip = "frame"
            elif abs(s_cm) < MIN_TRAVEL_CM:
                skip = "nomove"
            out.append(PairPlan(rig=name, trigger=int(i), partner=int(j), baseline_cm=s_cm, skip=skip))
    return out
