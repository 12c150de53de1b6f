"""`rigd qr decode IMAGE...`: read plant QR labels from image files.

Exit codes: 0 every image was read (whether or not it held a code);
2 bad input: bad arguments, or at least one image file could not be read (named
on stderr, the others are still decoded).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

qr_app = typer.Typer(help="QR plant labels: decode images with rigd's decoder.", no_args_is_help=True)


def _parse_roi(text: str | None):
    from rigd.errors import UserError

    if text is None:
        return None
    try:
        x, y, w, h = (int(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--roi {text!r}: expected X,Y,W,H in pixels, e.g. 0,200,1280,280") from None
    if w <= 0 or h <= 0:
        raise UserError(f"--roi {text!r}: width and height must be positive")
    return x, y, w, h


@qr_app.command("decode")
def decode_cmd(
    images: List[Path] = typer.Argument(..., help="Image files (PNG, JPEG, WebP, … anything OpenCV reads)."),
    as_json: bool = typer.Option(False, "--json", help="One JSON object per line and image on stdout."),
    budget_ms: float = typer.Option(250.0, "--budget-ms", min=1.0, help="Time budget per image for the "
                                    "preprocessing variants (the plain pass always runs)."),
    roi: Optional[str] = typer.Option(None, "--roi", help="Search only X,Y,W,H (pixels); corners stay in "
                                      "full-image coordinates."),
    plain: bool = typer.Option(False, "--plain", help="Plain pyzbar only (for comparison)."),
) -> None:
    """Decode the QR codes in each IMAGE.

    Human output: one line per image (path, time, number of codes), then one
    indented line per code. With --json: {"image", "codes": [{"text", "corners",
    "quality", "method"}], "unread", "ms"} per line. An unreadable image is named on
    stderr and skipped; the exit code is then 2 (bad input).
    """
    import time

    import cv2

    from rigd.qr import decode_plain, decode_report

    region = _parse_roi(roi)
    failed = 0
    for path in images:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        if img is None:
            why = "no such file" if not path.exists() else "not an image OpenCV can read"
            typer.echo(f"rigd qr decode: {path}: {why}", err=True)
            failed += 1
            continue
        rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        t0 = time.perf_counter()
        try:
            if plain:
                codes, unread = decode_plain(rgb if region is None else _crop(rgb, region)), []
                if region is not None:
                    codes = [_shift(c, max(0, region[0]), max(0, region[1])) for c in codes]
            else:
                rep = decode_report(rgb, roi=region, budget_ms=budget_ms)
                codes, unread = rep.codes, rep.unread
        except ValueError as exc:
            typer.echo(f"rigd qr decode: {path}: {exc}", err=True)
            failed += 1
            continue
        ms = (time.perf_counter() - t0) * 1000.0
        if as_json:
            typer.echo(json.dumps({
                "image": str(path),
                "codes": [{"text": c.text, "corners": c.corners, "quality": c.quality, "method": c.method}
                          for c in codes],
                "unread": unread,
                "ms": round(ms, 2),
            }, ensure_ascii=False))
        else:
            extra = f", {len(unread)} detected but unread" if unread else ""
            typer.echo(f"{path}: {len(codes)} code(s){extra} in {ms:.1f} ms")
            for c in codes:
                corner_text = " ".join(f"({x:.0f},{y:.0f})" for x, y in c.corners)
                typer.echo(f"  {c.text!r}  quality {c.quality:.2f}  {c.method}  corners {corner_text}")
    if failed:
        if len(images) > 1:
            typer.echo(f"rigd qr decode: {failed} of {len(images)} image(s) could not be read", err=True)
        raise typer.Exit(2)


def _shift(code, dx, dy):
    from dataclasses import replace

    return replace(code, corners=[[x + dx, y + dy] for x, y in code.corners])


def _crop(img, roi):
    x, y, w, h = roi
    return img[max(0, y):y + h, max(0, x):x + w]


def register(app: typer.Typer) -> None:
    """Add `rigd qr …` to the root app."""
    app.add_typer(qr_app, name="qr")
