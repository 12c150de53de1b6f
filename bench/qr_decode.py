#!/usr/bin/env python3
"""Benchmark: rigd's QR decoder vs plain pyzbar on the real-world zxing / zxing-cpp images.

    .venv/bin/python bench/qr_decode.py [--data DIR] [--budget-ms 250] [--sets qrcode-1,...]
                                        [--synthetic N] [--plot out.png]

Counts an image as read when a decoded text equals its ``.txt`` exactly.
Prints one line per set, the per-image times (median / p95 / max, wall ms)
and, last, ``rigd=<rate> pyzbar=<rate>``. ``--synthetic N`` also runs N
simulated pot labels (two per frame, 55-120 cm) and N hard ones.
Data: ``../shared/benchdata/qr`` from the repo root unless ``--data`` says otherwise
(see that folder's SOURCE.md for provenance and licences).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rigd.qr import decode_plain, decode_report, pot_band  # noqa: E402
from rigd.qr.benchdata import find_root, load_cases  # noqa: E402


def _timed(fn, *a, **kw):
    t0 = time.perf_counter()
    out = fn(*a, **kw)
    return out, (time.perf_counter() - t0) * 1000.0


def real_images(root: Path, sets: list[str] | None, budget_ms: float):
    cases = load_cases(root, sets)
    per_set = defaultdict(lambda: [0, 0, 0])  # n, rigd, pyzbar
    t_rigd, t_plain, methods = [], [], defaultdict(int)
    for case in tqdm(cases, desc="benchdata", unit="img", file=sys.stderr):
        bgr = cv2.imread(str(case.image), cv2.IMREAD_COLOR)
        if bgr is None:
            print(f"unreadable image: {case.image}", file=sys.stderr)
            continue
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        rep, ms = _timed(decode_report, rgb, budget_ms=budget_ms)
        plain, pms = _timed(decode_plain, rgb)
        hit = [c for c in rep.codes if c.text == case.expected]
        s = per_set[case.set_name]
        s[0] += 1
        s[1] += bool(hit)
        s[2] += any(c.text == case.expected for c in plain)
        t_rigd.append(ms)
        t_plain.append(pms)
        if hit:
            methods[hit[0].method.split(":")[0] + ":" + hit[0].method.split(":")[1].split("-")[0]] += 1
    return per_set, t_rigd, t_plain, methods


def synthetic(n: int, budget_ms: float, hard: bool):
    from rigd.qr.synth import random_pair, render_many

    rng = np.random.default_rng(20261213 + hard)
    ours = plain = total = 0
    times = []
    for i in tqdm(range((n + 1) // 2), desc="synthetic" + (" hard" if hard else ""), file=sys.stderr):
        scenes = random_pair(rng, (f"R12-P{2 * i:04d}", f"R12-P{2 * i + 1:04d}"), hard=hard)
        frame, _ = render_many(scenes)
        rep, ms = _timed(decode_report, frame, roi=pot_band(frame.shape), budget_ms=budget_ms)
        times.append(ms)
        pl = decode_plain(frame)
        for s in scenes:
            total += 1
            ours += any(c.text == s.text for c in rep.codes)
            plain += any(c.text == s.text for c in pl)
    return total, ours, plain, times


def _stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"median {np.median(a):.1f} ms, p95 {np.percentile(a, 95):.1f} ms, max {a.max():.1f} ms"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=None, help="benchdata/qr folder")
    ap.add_argument("--sets", default=None, help="comma-separated set folders (default: all)")
    ap.add_argument("--budget-ms", type=float, default=250.0, help="rigd's per-image CPU budget")
    ap.add_argument("--synthetic", type=int, default=0, help="also N simulated labels (+ N hard)")
    ap.add_argument("--plot", type=Path, default=None, help="write a PNG bar chart of the rates per set")
    args = ap.parse_args()
    root = args.data or find_root(REPO)
    if args.data is not None and not args.data.is_dir():
        print(f"--data {args.data}: no such folder", file=sys.stderr)
        return 2
    if root is None:  # `make bench` on a machine without the data: say so, do not fail
        print("benchdata/qr not found next to the repo (../shared/benchdata/qr): skipped; "
              "pass --data DIR", file=sys.stderr)
        return 0
    sets = args.sets.split(",") if args.sets else None

    if args.synthetic:
        for hard in (False, True):
            total, ours, plain, times = synthetic(args.synthetic, args.budget_ms, hard)
            print(f"synthetic{'-hard' if hard else ''}: {total} labels  rigd {ours / total:.3f}  "
                  f"pyzbar {plain / total:.3f}  rigd per frame: {_stats(times)}")

    per_set, t_rigd, t_plain, methods = real_images(Path(root), sets, args.budget_ms)
    n = sum(v[0] for v in per_set.values())
    if n == 0:
        print("no cases found", file=sys.stderr)
        return 2
    print(f"{'set':<20} {'images':>6} {'rigd':>6} {'pyzbar':>6}")
    for name, (k, a, b) in sorted(per_set.items()):
        print(f"{name:<20} {k:>6} {a:>6} {b:>6}")
    ours = sum(v[1] for v in per_set.values())
    plain = sum(v[2] for v in per_set.values())
    print(f"total {n} images: rigd {ours} read, pyzbar {plain} read")
    print(f"time per image: rigd {_stats(t_rigd)}; pyzbar {_stats(t_plain)}")
    print("rigd decodes by first successful step: "
          + ", ".join(f"{k} {v}" for k, v in sorted(methods.items(), key=lambda kv: -kv[1])))
    if args.plot:
        _plot(per_set, args.plot)
    print(f"rigd={ours / n:.3f} pyzbar={plain / n:.3f}")
    return 0


def _plot(per_set, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(per_set)
    r = [per_set[k][1] / per_set[k][0] for k in names]
    p = [per_set[k][2] / per_set[k][0] for k in names]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.bar(x - 0.2, p, 0.4, label="plain pyzbar")
    ax.bar(x + 0.2, r, 0.4, label="rigd")
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("images read (exact text)")
    ax.set_ylim(0, 1.05)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"plot: {path}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
