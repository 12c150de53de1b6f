"""The fit report: d against Z with the fitted eq. 5 curve (seed 000, Fig. 4c), per rig, as a PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration.calib import Calibration


def plot_report(cal: Calibration, path: str | Path, dpi: int = 100) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = cal.provenance.baseline_cm
    rigs = list(cal.rigs.values())
    fig, axes = plt.subplots(len(rigs), 4, figsize=(17, 0.4 + 3.6 * len(rigs)), squeeze=False,
                             layout="constrained")
    for row, r in zip(axes, rigs):
        for ax, pts, f, unit, title in ((row[0], r.points.colour, r.f, "px", "colour"),
                                        (row[1], r.points.tof, r.f_tof, "ToF px", "ToF")):
            a = np.array(pts, float).reshape(-1, 3)
            use = a[:, 2] > 0
            zz = np.linspace(a[:, 0].min() * 0.95, a[:, 0].max() * 1.03, 200) if len(a) else np.array([40, 140])
            ax.plot(a[use, 0], a[use, 1], ".", ms=4, color="tab:blue", label="square centres")
            if (~use).any():
                ax.plot(a[~use, 0], a[~use, 1], "x", ms=5, color="tab:red", label="rejected")
            ax.plot(zz, s * f / zz, "-", color="k", lw=1, label=f"d = s·f/Z, f = {f:.1f}")
            ax.set_xlabel("Z (cm)")
            ax.set_ylabel(f"disparity d ({unit})")
            ax.set_title(f"{r.name} {title}: f{'′' if title == 'ToF' else ''} = {f:.2f} px, "
                         f"RMS {r.rms_px if title == 'colour' else r.rms_tof_px:.3f} px")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        ax = row[2]
        for pts, f, colour, name in ((r.points.colour, r.f, "tab:blue", "colour"),
                                     (r.points.tof, r.f_tof, "tab:orange", "ToF")):
            a = np.array(pts, float).reshape(-1, 3)
            use = a[:, 2] > 0
            ax.plot(a[use, 0], a[use, 1] - s * f / a[use, 0], ".", ms=3, color=colour, label=name)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xlabel("Z (cm)")
        ax.set_ylabel("d − s·f/Z (px)")
        ax.set_title(f"{r.name} residuals of the inliers (colour px, ToF px)", fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        ax = row[3]
        a = np.array(r.points.depth, float).reshape(-1, 3)
        if len(a):
            ax.plot(a[:, 0], a[:, 1], ".", color="tab:green", label="board layers")
            zz = np.linspace(a[:, 0].min(), a[:, 0].max(), 10)
            ax.plot(zz, r.tof_gain * zz + r.tof_offset_cm, "k-", lw=1,
                    label=f"Z = {r.tof_gain:.4f}·z′ + {r.tof_offset_cm:.2f}")
        ax.set_xlabel("ToF z′ (cm)")
        ax.set_ylabel("Z (cm)")
        ax.set_title(f"{r.name} z′→Z line, RMS {r.rms_depth_cm:.2f} cm\n"
                     f"ToF offset X0 = {r.x0_cm:.2f} cm, Y0 = {r.y0_cm:.2f} cm", fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"rigd calibration {cal.provenance.created_utc}  (s = {s:g} cm, "
                 f"{len(cal.provenance.captures)} capture set(s))", fontsize=11)
    out = Path(path)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
