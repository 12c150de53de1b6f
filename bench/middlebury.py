"""The four Middlebury pairs of ../shared/benchdata/stereo and their synthetic low-resolution
'ToF' range (shared by bench/stereo.py and bench/process.py --middlebury).

Synthetic ToF: the ground truth averaged over ``block`` x ``block`` cells + N(0, noise_px),
nearest-upsampled, then eqs. 13-15's min/max over the (2r+1)^2 patch, widened by k. Data:
Middlebury College (see the folder's SOURCE.md and docs/processing.md for the citation).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "benchdata" / "stereo"
if not ROOT.exists():
    ROOT = Path("/work/shared/benchdata/stereo")


def pairs(root: Path = ROOT):
    """Yield (name, left RGB, right RGB, GT disparity float32, GT-known mask)."""
    scenes = json.loads((root / "scenes.json").read_text())
    for name, sc in scenes.items():
        if name.startswith("_"):
            continue
        L = cv2.cvtColor(cv2.imread(str(root / name / sc["left"])), cv2.COLOR_BGR2RGB)
        R = cv2.cvtColor(cv2.imread(str(root / name / sc["right"])), cv2.COLOR_BGR2RGB)
        raw = cv2.imread(str(root / name / sc["disp_left"]), cv2.IMREAD_UNCHANGED).astype(np.float32)
        yield name, L, R, raw / sc["disp_scale"], raw != sc["invalid_value"]


def held_out_pairs(root: Path = ROOT):
    """Pairs the defaults were never chosen on (same tuple as ``pairs``): teddy and cones seen
    from their right view (both images mirrored and swapped, so the right view's ground truth
    disp6 becomes a left-view one in the Middlebury convention) and Middlebury 2014's
    Motorcycle (quarter size) as scikit-image ships it, +inf = unknown."""
    scenes = json.loads((root / "scenes.json").read_text())
    for name, sc in scenes.items():
        if name.startswith("_") or not sc.get("disp_right"):
            continue
        L = cv2.cvtColor(cv2.imread(str(root / name / sc["left"])), cv2.COLOR_BGR2RGB)
        R = cv2.cvtColor(cv2.imread(str(root / name / sc["right"])), cv2.COLOR_BGR2RGB)
        raw = cv2.imread(str(root / name / sc["disp_right"]), cv2.IMREAD_UNCHANGED).astype(np.float32)
        flip = lambda a: np.ascontiguousarray(a[:, ::-1])  # noqa: E731
        yield f"{name}-R", flip(R), flip(L), flip(raw) / sc["disp_scale"], flip(raw != sc["invalid_value"])
    from skimage.data import stereo_motorcycle

    L, R, gt = stereo_motorcycle()
    known = np.isfinite(gt)
    yield "motorcycle", L, R, np.where(known, gt, 0).astype(np.float32), known


def synthetic_tof_range(gt, known, *, block: int = 8, noise_px: float = 1.0, r: int = 10, k: float = 1.0,
                        seed: int = 0):
    """(d_min, d_max) float32, NaN where no GT fell into the patch."""
    rng = np.random.default_rng(seed)
    H, W = gt.shape
    hb, wb = -(-H // block), -(-W // block)
    coarse = np.full((hb, wb), np.nan, np.float32)
    for by in range(hb):
        for bx in range(wb):
            c = gt[by * block:(by + 1) * block, bx * block:(bx + 1) * block]
            m = known[by * block:(by + 1) * block, bx * block:(bx + 1) * block]
            if m.any():
                coarse[by, bx] = c[m].mean() + rng.normal(0, noise_px)
    up = np.repeat(np.repeat(coarse, block, 0), block, 1)[:H, :W]
    ok = np.isfinite(up)
    ker = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    lo = cv2.erode(np.where(ok, up, 1e9).astype(np.float32), ker)
    hi = cv2.dilate(np.where(ok, up, -1e9).astype(np.float32), ker)
    have = hi > -1e8
    return (np.where(have, lo - k, np.nan).astype(np.float32), np.where(have, hi + k, np.nan).astype(np.float32))


def full_range(gt) -> tuple[int, int]:
    """The 'all possible disparities' of a pair: 0 .. StereoSGBM's numDisparities - 1."""
    nd = 16 * int(np.ceil((gt.max() + 2) / 16))
    return 0, nd - 1


def bad1(d, gt, known) -> float:
    """% of GT-known pixels with |d - GT| > 1 px (no estimate counts as bad)."""
    e = np.abs(d[known] - gt[known])
    return 100.0 * float(np.mean(~(e <= 1.0)))


