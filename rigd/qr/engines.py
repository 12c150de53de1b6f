"""The two decoding engines: zbar (through pyzbar's ctypes wrapper) and OpenCV.

Each engine takes one 8-bit grey image and returns ``(text, corners, quality)``
tuples with corners as a (4, 2) float array in that image's pixel coordinates.
"""

from __future__ import annotations

import threading
from ctypes import c_void_p, cast, string_at

import cv2
import numpy as np
from pyzbar import wrapper as zw
from pyzbar.pyzbar import _FOURCC, _image, _image_scanner, _symbols_for_image

from rigd.qr.text import bytes_to_text

# zbar >= 0.23.1 config values that pyzbar's enum does not list.
_CFG_BINARY = 4  # hand back the payload bytes unconverted (we guess the charset ourselves)
_CFG_TEST_INVERTED = 0x81  # also try light-on-dark symbols

Raw = tuple[str, np.ndarray, int]


def zbar_decode(grey: np.ndarray, inverted: bool = False) -> list[Raw]:
    """All QR symbols zbar finds in ``grey`` (uint8, 2-D, C-contiguous)."""
    grey = np.ascontiguousarray(grey, dtype=np.uint8)
    h, w = grey.shape
    data = grey.tobytes()
    out: list[Raw] = []
    with _image_scanner() as scanner:
        zw.zbar_image_scanner_set_config(scanner, zw.ZBarSymbol.NONE, zw.ZBarConfig.CFG_ENABLE, 0)
        zw.zbar_image_scanner_set_config(scanner, zw.ZBarSymbol.QRCODE, zw.ZBarConfig.CFG_ENABLE, 1)
        zw.zbar_image_scanner_set_config(scanner, zw.ZBarSymbol.QRCODE, _CFG_BINARY, 1)
        if inverted:
            zw.zbar_image_scanner_set_config(scanner, zw.ZBarSymbol.NONE, _CFG_TEST_INVERTED, 1)
        with _image() as img:
            zw.zbar_image_set_format(img, _FOURCC["L800"])
            zw.zbar_image_set_size(img, w, h)
            zw.zbar_image_set_data(img, cast(data, c_void_p), len(data), None)
            if zw.zbar_scan_image(scanner, img) <= 0:
                return out
            for sym in _symbols_for_image(img):
                payload = string_at(zw.zbar_symbol_get_data(sym), zw.zbar_symbol_get_data_length(sym))
                n = zw.zbar_symbol_get_loc_size(sym)
                pts = np.array(
                    [[zw.zbar_symbol_get_loc_x(sym, i), zw.zbar_symbol_get_loc_y(sym, i)] for i in range(n)],
                    dtype=np.float64,
                )
                if len(pts) != 4:
                    pts = cv2.boxPoints(cv2.minAreaRect(pts.astype(np.float32))).astype(np.float64)
                out.append((bytes_to_text(payload), pts, int(zw.zbar_symbol_get_quality(sym))))
    return out


_local = threading.local()


def _detector(kind: str):
    # OpenCV detector objects keep state between calls: one set per thread (decode workers).
    cache = getattr(_local, "detectors", None)
    if cache is None:
        cache = _local.detectors = {}
    if kind not in cache:
        cache[kind] = cv2.QRCodeDetectorAruco() if kind == "aruco" else cv2.QRCodeDetector()
    return cache[kind]


class _quiet_opencv:
    """OpenCV logs unsupported QR modes as ERROR lines on stderr; an unreadable label is not an error here.

    The log level is process-wide: a counter under a lock restores it only when the last
    concurrent decoder leaves."""

    _lock = threading.Lock()
    _depth = 0
    _saved = 0

    def __enter__(self):
        with _quiet_opencv._lock:
            if _quiet_opencv._depth == 0:
                _quiet_opencv._saved = cv2.utils.logging.getLogLevel()
                cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
            _quiet_opencv._depth += 1

    def __exit__(self, *exc):
        with _quiet_opencv._lock:
            _quiet_opencv._depth -= 1
            if _quiet_opencv._depth == 0:
                cv2.utils.logging.setLogLevel(_quiet_opencv._saved)
        return False


def opencv_decode(grey: np.ndarray, kind: str = "plain") -> list[Raw]:
    """OpenCV's own detector + decoder (``kind`` = "plain" or "aruco" finder search)."""
    try:
        with _quiet_opencv():
            ok, texts, points, _ = _detector(kind).detectAndDecodeMulti(grey)
    except cv2.error:
        return []
    if not ok or points is None:
        return []
    return [(t, np.asarray(p, dtype=np.float64).reshape(4, 2), 1) for t, p in zip(texts, points) if t]


def opencv_detect(grey: np.ndarray) -> list[np.ndarray]:
    """Candidate symbol quads (no decoding), from both OpenCV finder searches."""
    quads: list[np.ndarray] = []
    for kind in ("plain", "aruco"):
        try:
            with _quiet_opencv():
                ok, points = _detector(kind).detectMulti(grey)
        except cv2.error:
            continue
        if ok and points is not None:
            quads.extend(np.asarray(p, dtype=np.float64).reshape(4, 2) for p in points)
    return quads


def texture_candidates(grey: np.ndarray, max_candidates: int = 4) -> list[np.ndarray]:
    """Axis-aligned quads around compact patches of dense high-contrast edges (where a symbol's
    modules are), for codes whose finder patterns OpenCV cannot find (glare, blur, tiny size)."""
    gx = cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_16S, 0, 1, ksize=3)
    energy = cv2.boxFilter(cv2.convertScaleAbs(gx) // 2 + cv2.convertScaleAbs(gy) // 2, -1, (9, 9))
    peak = int(energy.max())
    if peak < 40:
        return []
    mask = (energy >= max(40, peak * 0.45)).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((7, 7), np.uint8))
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask)
    found = []
    for x, y, w, h, area in stats[1:]:
        if w < 14 or h < 14 or max(w, h) > 3 * min(w, h) or area < 0.4 * w * h:
            continue
        score = float(energy[y : y + h, x : x + w].mean())
        found.append((score, np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]], dtype=np.float64)))
    found.sort(key=lambda t: -t[0])
    return [q for _, q in found[:max_candidates]]
