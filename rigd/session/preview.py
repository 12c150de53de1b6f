"""PNG contact sheet of a session: colour and false-colour ToF distance per rig."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers import tagging
from rigd.session import layout as L
from rigd.session.errors import SessionError
from rigd.session.reader import SessionReader


def pick_triggers(n: int, k: int) -> list[int]:
    """``k`` rows spread evenly over ``0..n-1`` (first and last included)."""
    if n <= 0 or k <= 0:
        return []
    k = min(k, n)
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, k)})


def contact_sheet(path, out, triggers: int = 4, dpi: int = 100) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    with SessionReader(path) as r:
        rows = pick_triggers(r.n_triggers, triggers)
        if not rows:
            raise SessionError(f"{path}: no committed triggers to preview")
        rigs = r.rigs
        if not rigs:
            raise SessionError(f"{path}: session has no rigs to preview")
        trig = r.triggers
        # colour frames are 8:3, ToF 64:50 (+ colour bar): give each its own width
        fig, axes = plt.subplots(len(rows), 2 * len(rigs), figsize=(5.2 * len(rigs), 1.9 * len(rows) + 0.6),
                                 squeeze=False, gridspec_kw={"width_ratios": [2.6, 1.6] * len(rigs)})
        for ri, i in enumerate(rows):
            for k, name in enumerate(rigs):
                rig = r.rig(name)
                status = L.STATUS_NAMES.get(int(rig.status[i]), "?")
                ax_c, ax_t = axes[ri, 2 * k], axes[ri, 2 * k + 1]
                ax_c.imshow(tagging.hide_u8(rig.colour(i)))  # a fake's trigger tag is for tests, not people
                ax_c.set_title(f"{name} colour  #{int(trig['index'][i])}  {status}", fontsize=7)
                dist = rig.tof_distance(i)[: rig.valid_tof_rows]
                # The O3D201 marks invalid pixels with a negative distance: grey, outside the colour scale.
                valid = np.isfinite(dist) & (dist > 0)
                finite = dist[valid]
                if finite.size:
                    lo, hi = np.percentile(finite, [2, 98])
                    cmap = matplotlib.colormaps["viridis_r"].with_extremes(bad="0.35")
                    im = ax_t.imshow(np.ma.masked_where(~valid, dist), cmap=cmap, vmin=lo,
                                     vmax=max(hi, lo + 1e-3))
                    cb = fig.colorbar(im, ax=ax_t, fraction=0.046, pad=0.02)
                    cb.ax.tick_params(labelsize=5)
                    cb.formatter.set_useOffset(False)
                    cb.update_ticks()
                    cb.set_label("m", fontsize=6)
                else:
                    ax_t.imshow(np.zeros(dist.shape), cmap="gray", vmin=0, vmax=1)
                    ax_t.text(0.5, 0.5, "no ToF", ha="center", va="center", color="w",
                              transform=ax_t.transAxes, fontsize=8)
                ax_t.set_title(f"{name} ToF distance  {trig['position_mm'][i]:.0f} mm", fontsize=7)
                for ax in (ax_c, ax_t):
                    ax.set_xticks([])
                    ax.set_yticks([])
        fig.suptitle(f"{r.info.session_id}  row {r.info.row_id}  {r.n_triggers} triggers", fontsize=9)
        fig.tight_layout()
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
        plt.close(fig)
    return out
