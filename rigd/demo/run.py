"""`rigd demo`: a complete simulated scan through the real daemon, drivers and session writer.

1. render a greenhouse row with the simulator (progress bar on stderr);
2. start the fake trolley (controller on a pty, O3D201s on loopback TCP, colour
   cameras behind the OpenCV capture interface, depth camera as a pyusb backend);
3. start the daemon with its control socket, start a scan over the socket, let
   the controller fire every 5 cm until the row is scanned, stop over the socket;
4. read the session back and compare what it holds with the simulator's truth.
"""

from __future__ import annotations

import json

import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rigd.errors import UserError


@dataclass
class DemoSummary:
    session: Path
    triggers: int
    rigs: dict[str, dict[str, int]]
    depthcam: dict[str, int] | None
    plants: list[dict[str, Any]]
    plants_truth: list[str]
    events: dict[str, int]
    positions_mm: list[float]
    scan_s: float
    render_s: float
    preview: Path | None = None
    problems: list[str] = field(default_factory=list)
    processed: dict[str, Any] | None = None  # `rigd process` of the leaf rig, per plant beside the truth

    @property
    def plant_ids(self) -> list[str]:
        return [p["plant_id"] for p in self.plants]

    def as_dict(self) -> dict[str, Any]:
        return {"session": str(self.session), "triggers": self.triggers, "rigs": self.rigs,
                "depthcam": self.depthcam, "plants": self.plants, "plants_truth": self.plants_truth,
                "events": self.events, "scan_s": round(self.scan_s, 2), "render_s": round(self.render_s, 2),
                "preview": str(self.preview) if self.preview else None, "problems": self.problems,
                "processed": self.processed}

    def text(self) -> str:
        lines = [f"session   {self.session}",
                 f"triggers  {self.triggers} in {self.scan_s:.1f} s "
                 f"({self.triggers / self.scan_s if self.scan_s else 0:.1f} Hz), "
                 f"positions {self.positions_mm[0]:.0f} … {self.positions_mm[-1]:.0f} mm"
                 if self.positions_mm else f"triggers  {self.triggers}"]
        for name, c in self.rigs.items():
            lines.append(f"{name:9} frames ok {c['ok']:3d}  late {c['late']:2d}  missing {c['missing']:2d}  "
                         f"corrupt {c['corrupt']:2d}")
        if self.depthcam is not None:
            c = self.depthcam
            lines.append(f"depthcam  frames ok {c['ok']:3d}  missing {c['missing']:2d}")
        lines.append(f"plants    {len(self.plants)} decoded, {len(self.plants_truth)} labels in view (truth)")
        truth = set(self.plants_truth)
        for p in self.plants:
            mark = "ok" if p["plant_id"] in truth else ("unknown" if p["plant_id"].startswith("unknown")
                                                          else "NOT IN TRUTH")
            # first_trigger -1: the label was only read beside a newer one, so it owns no trigger.
            span = (f"triggers {p['first_trigger']:3d}–{p['last_trigger']:3d}" if p["first_trigger"] >= 0
                    else "no trigger of its own")
            lines.append(f"  {p['plant_id']:18} {span:<21}  decodes {p['decode_count']:3d}  [{mark}]")
        missed = [t for t in self.plants_truth if t not in self.plant_ids]
        if missed:
            lines.append(f"  missed: {', '.join(missed)}")
        lines.append("events    " + ", ".join(f"{k} {v}" for k, v in sorted(self.events.items())))
        if self.processed:
            pr = self.processed
            lines.append(f"leaves    {pr['rig']} triggers {pr['triggers'][0]}–{pr['triggers'][1] - 1}: "
                         f"{pr['physical_leaves']} leaves from {pr['detections']} detections in {pr['images']} "
                         f"images ({pr['seconds']:.0f} s); per plant, measured | truth of the same leaves:")
            for pl in pr["plants"]:
                mark = "" if pl["known"] else "  (unknown)"
                lines.append(f"  {pl['plant_id'] or '(no plant)':18} {pl['n_leaves']:3d} leaves {pl['total_area_cm2']:7.1f} cm²"
                             f"  | {pl['truth_leaves']:3d} matched {pl['truth_area_cm2']:7.1f} cm², "
                             f"{pl['right_plant']} on the right plant{mark}")
            if pr.get("r") is not None:
                lines.append(f"  per leaf vs truth: n={pr['n_matched']}  r={pr['r']:.3f}  RMSE={pr['rmse_cm2']:.1f} cm²")
        if self.preview:
            lines.append(f"preview   {self.preview}")
        for p in self.problems:
            lines.append(f"PROBLEM   {p}")
        return "\n".join(lines)


def _progress(total: int, desc: str):
    from tqdm import tqdm

    # disable=None: a bar on a terminal, nothing when stderr is a pipe or a log.
    return tqdm(total=total, desc=desc, unit="trigger", file=sys.stderr, leave=False, disable=None)


def run_demo(out: Path | None = None, *, triggers: int = 20, seed: int = 1, speed_mm_s: float = 250.0,
             depthcam: bool = True, row: str = "DEMO-R1", preview: bool = True,
             timeout_s: float | None = None, quiet: bool = False, preset: str = "clean",
             process: bool = False, process_rig: str = "rig1") -> DemoSummary:
    from rigd.daemon.client import Client
    from rigd.demo.bank import FrameBank
    from rigd.demo.trolley import FakeTrolley

    import logging

    # Per-frame events are counted in the summary and kept in the session, not echoed as they happen.
    logging.getLogger("rigd").setLevel(logging.ERROR)
    if triggers < 2:
        raise UserError(f"--triggers must be at least 2 (got {triggers})")
    out = Path(out) if out else Path(tempfile.mkdtemp(prefix="rigd-demo-"))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create the output directory {out}: {exc.strerror}") from None

    t0 = time.monotonic()
    bar = None if quiet else _progress(triggers, "rendering the row")
    bank = FrameBank(seed, triggers, depthcam=depthcam, preset=preset,
                     progress=(lambda i: bar.update(1)) if bar else None)
    if bar:
        bar.close()
    render_s = time.monotonic() - t0

    trolley = FakeTrolley(bank, out, speed_mm_s=speed_mm_s, depthcam=depthcam).start()
    daemon = trolley.daemon()
    problems: list[str] = []
    try:
        daemon.start()
        client = Client(trolley.cfg.control.socket, timeout_s=60.0)
        t_scan = time.monotonic()
        # The daemon stops the scan by itself after exactly `triggers` triggers.
        started = client.call("scan.start", row=row, operator="demo", note=f"simulated row, seed {seed}",
                              max_triggers=triggers)
        limit = timeout_s or max(60.0, triggers * 2.0)
        bar = None if quiet else _progress(triggers, "scanning")
        done = 0
        end = time.monotonic() + limit
        while True:
            st = client.call("status")
            state = st.get("state")
            n = triggers if state in ("idle", "fault") else int(st.get("triggers") or 0)
            if bar:
                bar.update(max(0, min(n, triggers) - done))
            done = max(done, min(n, triggers))
            if state in ("idle", "fault"):
                break
            if time.monotonic() > end:
                problems.append(f"only {n} of {triggers} triggers within {limit:.0f} s; stopping")
                client.call("scan.stop")
                st = client.call("status")
                break
            time.sleep(0.05)  # refresh interval of the progress display, not synchronisation
        if bar:
            bar.close()
        scan_s = time.monotonic() - t_scan
        if st.get("state") == "fault":
            problems.append(f"daemon fault: {st.get('reason')}")
        last = st.get("last_scan") or {}
    finally:
        daemon.stop()
        trolley.stop()
    session = Path(last.get("session") or started.get("session", ""))
    summary = summarise(session, bank, scan_s=scan_s, render_s=render_s, problems=problems)
    from rigd.sim.output import truth_document, write_json

    # The scene's truth beside the session: `rigd process --truth out/truth.json`.
    write_json(out / "truth.json", truth_document(bank.scene, []))
    if process and session.exists() and not problems:
        summary.processed = process_row(session, out, bank.scene, rig=process_rig, quiet=quiet)
    if preview:
        from rigd.session.preview import contact_sheet

        summary.preview = contact_sheet(session, out / "preview.png")
    return summary


def summarise(session: Path, bank: Any, *, scan_s: float, render_s: float, problems: list[str]) -> DemoSummary:
    from rigd.session import open_session

    with open_session(session) as r:
        n = r.n_triggers
        rigs = {name: r.rig(name).counts() for name in bank.rig_names}
        depth = r.depthcam.counts() if r.depthcam is not None else None
        plants = r.plant_list()
        plants.sort(key=lambda p: p["first_trigger"])
        events: dict[str, int] = {}
        for e in r.event_list():
            events[e["level"]] = events.get(e["level"], 0) + 1
        positions = [float(x) for x in r.triggers["position_mm"]]
    return DemoSummary(session=session, triggers=n, rigs=rigs, depthcam=depth, plants=plants,
                       plants_truth=bank.plants_seen(n), events=events, positions_mm=positions,
                       scan_s=scan_s, render_s=render_s, problems=problems)



PROCESS_TRIGGERS = 6


def process_row(session: Path, out: Path, scene: Any, *, rig: str, quiet: bool = False) -> dict[str, Any]:
    """`rigd process` of one rig of the demo session, each plant beside the simulator's truth.

    Reads ``out/truth.json`` (the scene's truth), writes ``out/results.h5``; the truth of a plant
    is that of the truth leaves its physical leaves matched (processing.report.match_truth)."""
    from processing.report import match_truth, pair_stats
    from rigd.session import open_session
    from processing.results import read_results
    from processing.runner import process_session
    t0 = time.monotonic()
    bar = None if quiet else _progress(0, f"processing {rig}")

    def progress(done: int, total: int) -> None:
        if bar:
            bar.total = total
            bar.update(done - bar.n)

    res_path = out / "results.h5"
    res_path.unlink(missing_ok=True)
    # At most PROCESS_TRIGGERS consecutive triggers from the middle of the row: the demo stays
    # within its time budget while showing the plants (`rigd process` does the whole row).
    with open_session(session) as r:
        n = r.n_triggers
    lo = max(0, (n - PROCESS_TRIGGERS) // 2)
    s = process_session(session, res_path, rigs=[rig], triggers=f"{lo}:{min(n, lo + PROCESS_TRIGGERS)}",
                        progress=progress)
    if bar:
        bar.close()
    res = read_results(res_path)
    truth = json.loads((out / "truth.json").read_text())
    pairs = match_truth(res, truth, where="demo truth")
    plant_of = {p["index"]: p["id"] for p in truth["plants"]}
    plants = []
    for pl in s["plants"]:
        mine = [(a, b) for a, b in pairs if a["plant_id"] == pl["plant_id"]]
        plants.append(dict(pl, truth_leaves=len(mine), truth_area_cm2=float(sum(b["area_cm2"] for _, b in mine)),
                           right_plant=sum(plant_of.get(b["plant_index"]) == pl["plant_id"] for _, b in mine)))
    st = pair_stats(pairs)
    return dict(rig=rig, triggers=s["triggers"], images=s["rigs"][rig]["images"], detections=s["leaves"],
                physical_leaves=s["physical_leaves"], seconds=time.monotonic() - t0, plants=plants,
                n_matched=st["n"], r=st["r"], rmse_cm2=st["rmse_cm2"], results=str(res_path))
