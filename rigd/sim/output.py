"""Write rendered triggers to a directory: PNGs for people, lossless arrays and truth.json for programs.

Layout (see docs/simulator.md)::

    OUT/truth.json                     parameters + plants + leaves + per-trigger summary
    OUT/tNNNN/rigR_colour.png          RGB, 1280 x 480
    OUT/tNNNN/rigR_tof_distance.npy    float32 (50, 64), metres, -1 = invalid
    OUT/tNNNN/rigR_tof_amplitude.npy   float32 (50, 64)
    OUT/tNNNN/rigR_tof.png             false colour distance | amplitude, x8, for people
    OUT/tNNNN/depthcam_rgb.png         RGB, 1280 x 960
    OUT/tNNNN/depthcam_levels.png      8-bit depth levels (lossless; 0 = out of range)
    OUT/tNNNN/overview.png             all rigs at a glance (colour | ToF), visible labels boxed
    OUT/tNNNN/truth.npz                depth and leaf-id masks (see TriggerTruth.arrays)

Every file is byte-for-byte reproducible (no time stamps, fixed zip dates).
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from rigd.sim.mesh import Kind

FORMAT = "rigd-sim-scene"
FORMAT_VERSION = 1


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Like ``np.savez_compressed`` but with fixed zip entry dates, so equal arrays give equal bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())


def tof_false_colour(distance: np.ndarray, amplitude: np.ndarray, scale: int = 8) -> np.ndarray:
    """BGR image: distance (turbo, 0.3-1.5 m, invalid black) beside log amplitude (grey)."""
    import cv2

    d = np.clip((distance - 0.3) / 1.2, 0, 1)
    dc = cv2.applyColorMap((d * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    dc[distance <= 0] = 0
    a = np.log1p(np.maximum(amplitude, 0))
    a = (np.clip(a / max(float(a.max()), 1e-6), 0, 1) * 255).astype(np.uint8)
    img = np.hstack([dc, cv2.cvtColor(a, cv2.COLOR_GRAY2BGR)])
    return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def overview(r, rig_names: list[str]) -> np.ndarray:
    """BGR contact sheet of one trigger for people: per rig (highest on top) colour | ToF distance.

    Yellow boxes: the QR labels the truth says are visible.
    """
    import cv2

    rows = []
    for name in reversed(rig_names):
        im = r.rigs[name]
        col = np.ascontiguousarray(im.colour[:, :, ::-1])
        for s in r.truth.rigs[name].labels:
            x0, y0, x1, y1 = s.bbox
            cv2.rectangle(col, (x0 - 4, y0 - 4), (x1 + 4, y1 + 4), (0, 220, 255), 3)
            cv2.putText(col, s.plant_id, (x0, max(y0 - 12, 20)), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (0, 220, 255), 2)
        col = cv2.resize(col, (640, 240), interpolation=cv2.INTER_AREA)
        tof = tof_false_colour(im.tof_distance[:48], im.tof_amplitude[:48], scale=5)[:, :320]
        cv2.putText(col, f"{name} t{r.index}", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        cv2.putText(tof, "ToF distance", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
        rows.append(np.hstack([col, tof]))
    return np.vstack(rows)


def _png(path: Path, img: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def write_trigger(out: Path, r, rig_names: list[str]) -> dict[str, str]:
    """Write one TriggerRender under ``out/tNNNN``; returns the files written (relative names)."""
    d = out / f"t{r.index:04d}"
    d.mkdir(parents=True, exist_ok=True)
    files = {}
    for name in rig_names:
        im = r.rigs[name]
        _png(d / f"{name}_colour.png", im.colour[:, :, ::-1])
        np.save(d / f"{name}_tof_distance.npy", im.tof_distance)
        np.save(d / f"{name}_tof_amplitude.npy", im.tof_amplitude)
        _png(d / f"{name}_tof.png", tof_false_colour(im.tof_distance, im.tof_amplitude))
    if r.depth_rgb is not None:
        _png(d / "depthcam_rgb.png", r.depth_rgb[:, :, ::-1])
        _png(d / "depthcam_levels.png", r.depth_levels)
    _png(d / "overview.png", overview(r, rig_names))
    save_npz(d / "truth.npz", r.truth.arrays())
    for p in sorted(d.iterdir()):
        files[p.name] = str(p.relative_to(out))
    return files


def truth_document(scene, summaries: list[dict]) -> dict:
    from rigd.sim.render import TOF_INVALID_M

    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "seed": scene.seed,
        "units": {"world": "cm", "tof_distance": "m", "depth_levels": "see trolley.depthcam", "times": "none"},
        "frame": "X along travel, Y down (height h -> Y = -h), Z away from the cameras; "
                 "rig r colour camera at (baseline*i, -height_r, 0) for trigger i",
        "conventions": {
            "tof_invalid_distance_m": TOF_INVALID_M,
            "tof_valid_rows": [0, 47],
            "tof_rows_48_49": "distance -1, amplitude 0 (not optical)",
            "depth_level_out_of_range": 0,
            "leaf_id_none": 0,
            "kind": {str(int(k)): k.name.lower() for k in Kind},
        },
        "preset": scene.preset,
        "trolley": scene.trolley.model_dump(mode="json"),
        "scene": scene.params.model_dump(mode="json"),
        "greenhouse": None if scene.look is None else scene.look.model_dump(mode="json"),
        **scene.truth_summary(),
        "triggers": summaries,
    }


def write_json(path: Path, doc: dict) -> None:
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
