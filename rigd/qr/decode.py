"""rigd's QR decoder: plain zbar first, then preprocessing variants and OpenCV, within a time budget.

Order of work on one image (each step runs only while time is left):

1. zbar on the plain grey image (most labels stop here, a few ms); for a
   small image (< 0.4 Mpx) that did not decode, the whole-image variants of
   step 3 come next, as they are cheaper there than step 2;
2. candidates not yet covered by a decode: first compact patches of dense
   high-contrast edges (cheap), then — if nothing decoded or some patch stayed
   unread — OpenCV's finder search (``detectMulti``, classic and ArUco-based).
   Each candidate is padded, cropped, rescaled to ~240 px and run through the
   crop variants and OpenCV's decoder: small crops are cheap, so candidates
   go before whole-image work;
3. if nothing has decoded at all, whole-image variants (channel choice, glare
   inpainting, CLAHE, field flattening, sharpening, binarisation, scales,
   inverted polarity, small rotations) and OpenCV on the whole image.

Results are de-duplicated by text (first decode wins, it came from the
cheapest variant). Candidates that stay undecoded are reported, so the plant
tracker can tell "a label I cannot read" from "no label".
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from rigd.qr import engines
from rigd.qr.variants import Variant, crop_variants, full_frame_variants, to_grey

DEFAULT_BUDGET_MS = 250.0
SMALL_IMAGE_PX = 400_000  # below this, whole-image variants go before the finder search


@dataclass(frozen=True)
class Code:
    """One decoded symbol. ``corners``: 4 [x, y] points in the caller's image, clockwise
    (image axes, y down) from the corner nearest the image origin. ``quality``: 1.0 when
    the plain image decoded, lower the further down the variant list the decode came."""

    text: str
    corners: list[list[float]]
    quality: float
    method: str


@dataclass
class DecodeReport:
    codes: list[Code] = field(default_factory=list)
    unread: list[list[list[float]]] = field(default_factory=list)  # candidate quads nobody decoded
    ms: float = 0.0
    attempts: int = 0
    out_of_time: bool = False

    @property
    def detected_but_unread(self) -> bool:
        return bool(self.unread)


def order_corners(pts: np.ndarray) -> np.ndarray:
    """Clockwise in image coordinates, starting with the corner of smallest x + y."""
    pts = np.asarray(pts, dtype=np.float64).reshape(4, 2)
    c = pts.mean(axis=0)
    ang = np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0])  # y down: increasing angle = clockwise
    pts = pts[np.argsort(ang)]
    start = int(np.argmin(pts.sum(axis=1)))
    return np.roll(pts, -start, axis=0)


def _inside(point: np.ndarray, quad: np.ndarray, margin: float = 0.0) -> bool:
    return cv2.pointPolygonTest(quad.astype(np.float32), (float(point[0]), float(point[1])), True) >= -margin


def _side(quad: np.ndarray) -> float:
    return float(np.mean([np.linalg.norm(quad[i] - quad[(i + 1) % 4]) for i in range(4)]))


def pot_band(shape: tuple[int, ...], top_fraction: float = 0.25) -> tuple[int, int, int, int]:
    """ROI (x, y, w, h) of the lower band of a frame, where rig0 sees the pots and their labels."""
    h, w = shape[:2]
    y0 = int(round(h * top_fraction))
    return 0, y0, w, h - y0


class _Run:
    """State of one decode call: the budget, the found codes, the attempt count."""

    def __init__(self, budget_ms: float, n_variants: int, max_wall_ms: float | None = None):
        # The budget counts this thread's CPU time, not wall time: the same image gets the same
        # work (and the same result) on an idle and on a loaded machine.
        self.t0 = time.perf_counter()
        self.cpu0 = time.thread_time()
        self.budget_s = budget_ms / 1000.0
        # ...but a loaded machine (or OpenCV's own worker threads) must not stretch the latency
        # without bound: a wall-clock cap, 4x the budget unless told otherwise.
        self.wall_s = (4.0 * budget_ms if max_wall_ms is None else max_wall_ms) / 1000.0
        self.codes: dict[str, Code] = {}
        self.quads: list[np.ndarray] = []
        self.attempts = 0
        self.rank = 0
        self.n = max(n_variants, 1)
        self.out_of_time = False

    def time_left(self) -> bool:
        if time.thread_time() - self.cpu0 < self.budget_s and time.perf_counter() - self.t0 < self.wall_s:
            return True
        self.out_of_time = True
        return False

    def add(self, raws, to_caller, method: str) -> int:
        new = 0
        quality = round(max(0.05, 1.0 - self.rank / self.n), 3)
        for text, pts, _q in raws:
            quad = order_corners(to_caller(pts))
            if text not in self.codes:
                self.codes[text] = Code(text, quad.round(2).tolist(), quality, method)
                self.quads.append(quad)
                new += 1
        return new


def _unmap(variant: Variant, shape: tuple[int, int], ox: float, oy: float):
    """Function taking points in the variant's image back to the caller's image."""

    def fn(pts: np.ndarray) -> np.ndarray:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if variant.rotate_deg:
            h, w = shape
            m = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), variant.rotate_deg, 1.0)
            inv = cv2.invertAffineTransform(m)
            p = p @ inv[:, :2].T + inv[:, 2]
        p = p / variant.scale
        return p + [ox, oy]

    return fn


def _try(run: _Run, variant: Variant, grey, colour, ox: float, oy: float) -> int:
    img = variant.fn(grey, colour)
    if img is None:
        return 0
    run.attempts += 1
    raws = engines.zbar_decode(img, inverted=variant.inverted)
    return run.add(raws, _unmap(variant, grey.shape, ox, oy), "zbar:" + variant.name)


def _try_opencv(run: _Run, grey, ox: float, oy: float, tag: str, kind: str) -> int:
    run.attempts += 1
    raws = engines.opencv_decode(grey, kind)
    return run.add(raws, lambda p: np.asarray(p).reshape(-1, 2) + [ox, oy], f"opencv-{kind}:{tag}")


def _covered(run: _Run, quad: np.ndarray) -> bool:
    c = quad.mean(axis=0)
    return any(_inside(c, q, margin=0.25 * _side(q)) for q in run.quads)


def decode_report(
    image: np.ndarray,
    roi: tuple[int, int, int, int] | None = None,
    budget_ms: float = DEFAULT_BUDGET_MS,
    detect: bool = True,
    max_wall_ms: float | None = None,
) -> DecodeReport:
    """Decode every QR symbol in ``image`` (RGB or grey uint8); ``roi`` = (x, y, w, h) limits the search.

    Corners are returned in ``image`` coordinates whatever the ROI. The budget
    bounds the extra work in CPU milliseconds of the calling thread (so results do
    not depend on machine load); the plain zbar pass always runs (``budget_ms=0``:
    nothing else); ``max_wall_ms`` (default 4 x budget) caps the wall-clock time
    too, for a loaded machine. One step may overrun the budget by its own cost (a few ms
    to a few tens of ms on 1280x480).
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f"expected a 2-D grey or 3-D colour image, got shape {image.shape}")
    if image.dtype != np.uint8:  # 16-bit, float, bool: stretch to 8 bits
        image = cv2.normalize(image.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    ox = oy = 0
    if roi is not None:
        x, y, w, h = (int(v) for v in roi)
        H, W = image.shape[:2]
        x0, y0, x1, y1 = max(0, x), max(0, y), min(W, x + w), min(H, y + h)
        if x1 <= x0 or y1 <= y0:
            raise ValueError(f"roi {roi} lies outside the {W}x{H} image")
        image, ox, oy = image[y0:y1, x0:x1], x0, y0
    colour = image if image.ndim == 3 else None
    grey = to_grey(image)
    full = full_frame_variants(grey.shape)
    run = _Run(budget_ms, len(full) + 4, max_wall_ms)

    _try(run, Variant("plain", lambda g, c: g), grey, colour, ox, oy)
    run.rank = 1
    done_full = 0
    if not run.codes and grey.size <= SMALL_IMAGE_PX:
        # Small image: whole-image zbar variants cost ~1 ms each, OpenCV's finder search tens of ms.
        done_full = _full_frame(run, full, grey, colour, ox, oy, start=0)

    # Edge-texture candidates first: cheap (~3 ms) and they find labels whose finder patterns
    # are washed out. They do not count as unread labels (leaf texture can look like this too).
    unread: list[np.ndarray] = []
    open_texture = 0
    if detect and run.time_left():
        for quad in engines.texture_candidates(grey):
            if not run.time_left():
                open_texture += 1
                continue
            if not _covered(run, quad + [ox, oy]) and not _decode_candidate(run, grey, colour, quad, ox, oy):
                open_texture += 1
    # OpenCV's finder search (tens of ms) only when something may still be missing; its quads that
    # stay undecoded are the "detected but unread" labels.
    if detect and run.time_left() and (not run.codes or open_texture):
        cands = [q for q in engines.opencv_detect(grey) if _side(q) >= 8]
        for quad in cands:
            full_quad = quad + [ox, oy]
            if _covered(run, full_quad):
                continue
            if not _decode_candidate(run, grey, colour, quad, ox, oy) and not _covered(run, full_quad):
                unread.append(full_quad)

    if not run.codes:
        _full_frame(run, full, grey, colour, ox, oy, start=done_full)
        for kind in ("plain", "aruco"):
            if run.codes or not run.time_left():
                break
            run.rank += 1
            _try_opencv(run, grey, ox, oy, "full", kind)
    # A candidate some later whole-image pass did decode is not unread any more.
    unread = [q for q in unread if not _covered(run, q)]
    return DecodeReport(
        codes=list(run.codes.values()),
        unread=[order_corners(q).round(2).tolist() for q in unread],
        ms=(time.perf_counter() - run.t0) * 1000.0,
        attempts=run.attempts,
        out_of_time=run.out_of_time,
    )


def _full_frame(run: _Run, full: list[Variant], grey, colour, ox, oy, start: int) -> int:
    """Whole-image variants from ``start`` until one decodes or time runs out; returns where it stopped."""
    i = start
    while i < len(full) and not run.codes and run.time_left():
        run.rank = i + 2
        _try(run, full[i], grey, colour, ox, oy)
        i += 1
    return i


def _decode_candidate(run: _Run, grey, colour, quad: np.ndarray, ox: float, oy: float) -> bool:
    side = _side(quad)
    pad = 0.6 * side
    h, w = grey.shape
    x0 = int(max(0, quad[:, 0].min() - pad))
    y0 = int(max(0, quad[:, 1].min() - pad))
    x1 = int(min(w, quad[:, 0].max() + pad + 1))
    y1 = int(min(h, quad[:, 1].max() + pad + 1))
    g = np.ascontiguousarray(grey[y0:y1, x0:x1])
    c = None if colour is None else np.ascontiguousarray(colour[y0:y1, x0:x1])
    if min(g.shape) < 8:
        return False
    base_rank = run.rank
    for i, variant in enumerate(crop_variants(side)):
        if not run.time_left():
            return False
        run.rank = base_rank + i
        if _try(run, variant, g, c, ox + x0, oy + y0):
            return True
    for kind in ("plain", "aruco"):
        if not run.time_left():
            return False
        if _try_opencv(run, g, ox + x0, oy + y0, "crop", kind):
            return True
    return False


def decode(
    image: np.ndarray,
    roi: tuple[int, int, int, int] | None = None,
    budget_ms: float = DEFAULT_BUDGET_MS,
    max_wall_ms: float | None = None,
) -> list[Code]:
    """The decoded symbols of ``image`` (see :func:`decode_report` for the unread candidates too)."""
    return decode_report(image, roi=roi, budget_ms=budget_ms, max_wall_ms=max_wall_ms).codes


def decode_plain(image: np.ndarray) -> list[Code]:
    """Plain pyzbar, for comparison: grey image, one zbar pass, zbar's own text conversion."""
    from pyzbar import pyzbar

    grey = to_grey(np.asarray(image))
    out = []
    for r in pyzbar.decode(grey, symbols=[pyzbar.ZBarSymbol.QRCODE]):
        pts = np.array([[p.x, p.y] for p in r.polygon], dtype=np.float64)
        if len(pts) != 4:
            pts = cv2.boxPoints(cv2.minAreaRect(pts.astype(np.float32)))
        out.append(Code(r.data.decode("utf-8", "replace"), order_corners(pts).tolist(), 1.0, "pyzbar"))
    return out
