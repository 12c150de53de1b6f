"""PNG overlays for people: the ToF segmentation with probing targets, and the measured leaf midlines."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from processing.overlay import _colour

TOF_ZOOM = 8  # 64 x 48 ToF pixels -> 512 x 384


def _write(path: Path, img: np.ndarray) -> Path:
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write {path}")
    return Path(path)


def write_tof_overlay(path: Path, amplitude: np.ndarray, seg) -> Path:
    """Log amplitude in grey, each leaf tinted, its confirmed target a white cross with the approach
    drawn (a target the neighbouring triggers did not confirm: a grey tilted cross)."""
    a = np.log(np.maximum(np.asarray(amplitude, float)[: seg.labels.shape[0]], 1.0))
    g = np.uint8(255 * (a - a.min()) / max(float(np.ptp(a)), 1e-9))
    img = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR).astype(np.float32)
    for lf in seg.leaves:
        m = seg.labels == lf.label
        img[m] = 0.45 * img[m] + 0.55 * np.array(_colour(lf.label), np.float32)
    img = cv2.resize(img.astype(np.uint8), None, fx=TOF_ZOOM, fy=TOF_ZOOM, interpolation=cv2.INTER_NEAREST)
    for lf in seg.leaves:
        m = (seg.labels == lf.label).astype(np.uint8)
        big = cv2.resize(m, None, fx=TOF_ZOOM, fy=TOF_ZOOM, interpolation=cv2.INTER_NEAREST)
        cs, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cs, -1, _colour(lf.label), 1)
        if lf.target_px is not None:
            cx, cy = (np.array(lf.target_px) + 0.5) * TOF_ZOOM
            c = (int(cx), int(cy))
            ok = lf.target == "ok"  # refused / unconfirmed candidates: a grey tilted cross, no arrow
            cv2.drawMarker(img, c, (255, 255, 255) if ok else (128, 128, 128),
                           cv2.MARKER_CROSS if ok else cv2.MARKER_TILTED_CROSS, 14, 2)
            n = np.array(lf.approach[:2])
            if ok:
                cv2.arrowedLine(img, (int(cx - 30 * n[0]), int(cy - 30 * n[1])), c, (255, 255, 255), 1,
                                tipLength=0.3)
        x, y = lf.bbox[0] * TOF_ZOOM, lf.bbox[1] * TOF_ZOOM + 12
        cv2.putText(img, f"{lf.label}", (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    if seg.note:
        cv2.putText(img, seg.note[:70], (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 255), 1, cv2.LINE_AA)
    return _write(path, img)


def write_length_overlay(path: Path, rgb: np.ndarray, frame, shown: Callable[[np.ndarray], np.ndarray] | None = None
                         ) -> Path:
    """The RGB (brightened) with each leaf outlined, its midline, base (circle) and tip (dot), its length."""
    img = cv2.convertScaleAbs(cv2.cvtColor(shown(rgb) if shown else rgb, cv2.COLOR_RGB2BGR), alpha=3.0)
    for r in frame.rows:
        c = _colour(r["leaf"])
        m = (frame.labels == r["leaf"]).astype(np.uint8)
        cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cs, -1, c, 2)
        pts = frame.midlines.get(r["leaf"])
        if pts is not None:
            cv2.polylines(img, [np.rint(pts).astype(np.int32).reshape(-1, 1, 2)], False, (255, 255, 255), 2)
        cv2.circle(img, (int(r["base_x"]), int(r["base_y"])), 7, (255, 255, 255), 2)
        cv2.circle(img, (int(r["tip_x"]), int(r["tip_y"])), 5, (255, 255, 255), -1)
        best = r["midline_mm"] if np.isfinite(r["midline_mm"]) else r["rgb_mm"]
        cv2.putText(img, f"{r['leaf']}: {best:.0f} mm", (int(r["tip_x"]) + 8, int(r["tip_y"])),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.7, c, 2, cv2.LINE_AA)
    for k, note in enumerate(frame.notes):
        cv2.putText(img, note, (10, 30 + 28 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 255), 2, cv2.LINE_AA)
    return _write(path, img)
