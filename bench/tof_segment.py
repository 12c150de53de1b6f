"""ToF-only leaf segmentation and probing targets (seeds 001/002) against the simulator's truth.

    .venv/bin/python bench/tof_segment.py [--preset greenhouse] [--seed 1] [--rows 3] [--triggers 2,7,12]

Simulated rows ``seed .. seed + rows - 1``; every rig that sees leaves, at each trigger; one
O3D201 frame (64 x 48, distance + amplitude) at a time through
``processing.tof.segment.segment_frame`` with the rig's own ToF model. Against the truth
ToF leaf ids (leaves of >= 20 ToF pixels; processing/tof/score.py):
  detected   share of truth leaves with a segment of IoU >= 0.5
  over/under share split into pieces / merged with other leaves
  cand       candidate targets (one frame alone), cand_ok: their share that would be ok
  refused    candidates a neighbouring trigger's frame contradicts (processing/tof/confirm.py),
  unconf     candidates no neighbouring frame sees
  targets    proposed (confirmed) targets; t/leaf: per scored truth leaf
  probe_ok   share of proposed targets on the intended truth leaf, >= 1 px inside it and the
             approach within 20 deg of the truth surface normal at that pixel
  ms/frame   segment_frame + confirmation wall time, median (rendering not included); cpu_ms
             the same in this process's CPU time (what the other jobs on a busy machine do not inflate)
The ``clean`` preset is run alongside as a reference, and the preset's rigs are also shown
split into those with a ToF channel of their own (``-own``) and those sharing one
(``-shared``: the greenhouse look pairs rig1 and rig3, whose interference ripple of a few
cm tilts small patches' normals; rigd's config refuses such a pair). The last line is
the chosen preset over every rig:
``detected=<fraction> probe_ok=<fraction> ms_per_frame=<x>``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from processing.tof.params import TofParams
from processing.tof.score import match, probe_ok
from processing.tof.segment import segment_frame
from processing.tof.stage import confirm_rig
from rigd.sim.presets import CLEAN, GREENHOUSE, make_scene
from rigd.sim.render import leaf_ids, render_tof


SCORED_MIN_PX = 20  # truth leaves smaller than this in the ToF image are not scored


def shared_channel_rigs(scene) -> set[int]:
    """Rigs whose ToF shares modulation frequency and slot with another (the greenhouse look's
    default pairs rig1 and rig3; rigd's config refuses that, rigd/config.py)."""
    look = scene.look
    if look is None:
        return set()
    ch = [tuple(c) for c in look.tof_channels[: len(scene.trolley.rigs)]]
    return {i for i, c in enumerate(ch) if ch.count(c) > 1}


def run(preset: str, seeds: list[int], triggers: list[int], p: TofParams, shared: bool | None = None) -> dict:
    """``shared``: None = every rig, True / False = only rigs that do / do not share a ToF channel.

    Each scored trigger t is segmented with its neighbours t - d .. t + d (d = confirm_triggers),
    whose frames confirm or refuse its candidate targets, as ``rigd process`` does over a session."""
    tot = dict(leaves=0, detected=0, over=0, under=0, missed=0, cand=0, cand_ok=0, targets=0, ok=0, on=0,
               refused=0, unconfirmed=0, ang=[], ms=[], cpu_ms=[])
    span = p.confirm_triggers
    for seed in seeds:
        scene = make_scene(seed, preset)
        clash = shared_channel_rigs(scene)
        position_cm = [scene.shift_cm(i) for i in range(max(triggers) + span + 1)]
        for r, rig in enumerate(scene.trolley.rigs):
            if shared is not None and (r in clash) != shared:
                continue
            tm = rig.camera.tof_model()
            for t in triggers:
                dist, amp, sf = render_tof(scene, r, t)
                truth = leaf_ids(sf)
                if (truth > 0).sum() < 4 * SCORED_MIN_PX:  # e.g. the bottom rig looking at pots
                    continue
                nbrs = [j for d in range(1, span + 1) for j in (t - d, t + d) if j >= 0]
                segs = {j: segment_frame(*render_tof(scene, r, j)[:2], tm, p, height_cm=rig.height_cm) for j in nbrs}
                t0, c0 = time.perf_counter(), time.process_time()
                segs[t] = seg = segment_frame(dist, amp, tm, p, height_cm=rig.height_cm)
                cand = {lf.label: lf.target != "none" for lf in seg.leaves}
                confirm_rig({j: segs[j] for j in [t] + nbrs}, position_cm, tm, p)  # all confirmed, t's counted
                tot["ms"].append(1000 * (time.perf_counter() - t0))
                tot["cpu_ms"].append(1000 * (time.process_time() - c0))
                m = match(seg.labels, truth, SCORED_MIN_PX)
                for k in ("leaves", "detected", "over", "under", "missed"):
                    tot[k] += m[k]
                tn = np.stack(sf.normal, axis=-1)
                for lf in seg.leaves:
                    if not cand[lf.label]:
                        continue
                    ok = probe_ok(lf, seg.labels, truth, tn)
                    tot["cand"] += 1
                    tot["cand_ok"] += ok["ok"]
                    tot["refused"] += lf.target == "refused"
                    tot["unconfirmed"] += lf.target == "unconfirmed"
                    if lf.target != "ok":
                        continue
                    tot["targets"] += 1
                    tot["ok"] += ok["ok"]
                    tot["on"] += ok["on_leaf"]
                    tot["ang"].append(ok["angle_deg"])
    n = max(tot["leaves"], 1)
    return dict(frames=len(tot["ms"]), leaves=tot["leaves"], detected=tot["detected"] / n, over=tot["over"] / n,
                under=tot["under"] / n, missed=tot["missed"] / n, candidates=tot["cand"],
                candidates_ok=tot["cand_ok"] / max(tot["cand"], 1), refused=tot["refused"],
                unconfirmed=tot["unconfirmed"], targets=tot["targets"], targets_per_leaf=tot["targets"] / n,
                targets_per_detected=tot["targets"] / max(tot["detected"], 1),
                probe_ok=tot["ok"] / max(tot["targets"], 1), on_leaf=tot["on"] / max(tot["targets"], 1),
                angle_med=float(np.median(tot["ang"])) if tot["ang"] else float("nan"),
                ms_per_frame=float(np.median(tot["ms"])) if tot["ms"] else float("nan"),
                cpu_ms=float(np.median(tot["cpu_ms"])) if tot["cpu_ms"] else float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default=GREENHOUSE)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rows", type=int, default=3, help="simulated rows (seeds seed .. seed + rows - 1)")
    ap.add_argument("--triggers", default="2,7,12")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a TofParams value (repeatable), e.g. --set confirm_triggers=2")
    a = ap.parse_args()
    seeds = list(range(a.seed, a.seed + a.rows))
    triggers = [int(x) for x in a.triggers.split(",")]
    p = TofParams(**dict(kv.split("=", 1) for kv in a.set))
    presets = [a.preset] + ([CLEAN] if a.preset != CLEAN else [])
    res = {}
    print(f"{'preset':11s} {'frames':>6s} {'leaves':>6s} {'detected':>8s} {'over':>5s} {'under':>5s} "
          f"{'missed':>6s} {'cand':>5s} {'cand_ok':>7s} {'refused':>7s} {'unconf':>6s} {'targets':>7s} "
          f"{'t/leaf':>6s} {'probe_ok':>8s} {'on_leaf':>7s} {'ang_med':>7s} {'ms/frame':>8s} {'cpu_ms':>6s}")
    rows = [(pr, None) for pr in presets]
    if a.preset != CLEAN:
        rows += [(a.preset, False), (a.preset, True)]
    for preset, shared in rows:
        r = run(preset, seeds, triggers, p, shared)
        if shared is None:
            res[preset] = r
        name = preset if shared is None else f"{preset[:5]}-{'shared' if shared else 'own'}"
        print(f"{name:11s} {r['frames']:6d} {r['leaves']:6d} {r['detected']:8.3f} {r['over']:5.3f} "
              f"{r['under']:5.3f} {r['missed']:6.3f} {r['candidates']:5d} {r['candidates_ok']:7.3f} "
              f"{r['refused']:7d} {r['unconfirmed']:6d} {r['targets']:7d} {r['targets_per_leaf']:6.3f} "
              f"{r['probe_ok']:8.3f} {r['on_leaf']:7.3f} {r['angle_med']:7.1f} {r['ms_per_frame']:8.1f} "
              f"{r['cpu_ms']:6.1f}",
              flush=True)
    r = res[a.preset]
    print(f"load average {os.getloadavg()[0]:.2f} (timings are wall clock on a shared machine)", file=sys.stderr)
    print(f"detected={r['detected']:.3f} probe_ok={r['probe_ok']:.3f} ms_per_frame={r['ms_per_frame']:.1f}")


if __name__ == "__main__":
    main()
