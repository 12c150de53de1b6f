"""`rigd devices list`: what the config says is there, and what answers (open + identity, short timeouts)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import typer


def register(devices_app: typer.Typer) -> None:
    devices_app.command("list")(list_devices)


def probe_all(cfg, timeout_s: float = 2.0, factory=None) -> list[dict[str, Any]]:
    """Open every configured device in parallel, read its identity, close it. Bounded by ``timeout_s`` + 1 s."""
    import threading
    import time

    from rigd.daemon.rigs import default_factory, device_specs, safe_close

    factory = factory or (lambda spec: default_factory(spec, timeout_s=timeout_s))
    specs = device_specs(cfg)
    rows: list[dict[str, Any]] = [{"role": s.role, "kind": s.kind, "where": _where(s), "answers": False,
                                   "identity": None, "error": "did not answer in time"} for s in specs]

    def one(i: int) -> None:
        dev = None
        try:
            dev = factory(specs[i])
            dev.open()
            ident = dev.identity()
            rows[i].update(answers=True, identity=ident.as_dict(), error="")
        except Exception as exc:  # noqa: BLE001 - any failure is a row in the table, not a crash
            rows[i]["error"] = f"{type(exc).__name__}: {exc}"
        finally:
            if dev is not None:
                safe_close(dev)

    threads = [threading.Thread(target=one, args=(i,), daemon=True) for i in range(len(specs))]
    for t in threads:
        t.start()
    end = time.monotonic() + timeout_s + 1.0
    for t in threads:
        t.join(max(0.0, end - time.monotonic()))
    return rows


def _where(spec) -> str:
    c = spec.config
    if spec.kind == "controller":
        return c.port
    if spec.kind == "tof":
        return f"{c.host}:{c.xmlrpc_port}/{c.data_port}"
    if spec.kind == "colour":
        return str(c.device)
    if spec.kind == "depthcam":
        return f"usb {c.vid:04x}:{c.pid:04x}" + (f" serial {c.serial}" if c.serial else "")
    return ""


def list_devices(
    config: Optional[Path] = typer.Option(None, "--config", "-c",
                                          help="Trolley config (TOML); default $RIGD_CONFIG or /etc/rigd/rigd.toml."),
    timeout: float = typer.Option(2.0, "--timeout", min=0.1, max=30, help="Seconds to wait for each device."),
    as_json: bool = typer.Option(False, "--json", help="JSON output."),
) -> None:
    """List the configured devices and whether each answers (exit 1 if any does not)."""
    from rigd.config import load_config

    cfg = load_config(config)
    rows = probe_all(cfg, timeout_s=timeout)
    if as_json:
        typer.echo(json.dumps(rows, indent=2, default=str))
    else:
        for r in rows:
            if r["answers"]:
                ident = r["identity"] or {}
                what = " ".join(str(x) for x in (ident.get("model"), ident.get("serial"), ident.get("firmware")) if x)
                typer.echo(f"{r['role']:<12} {r['where']:<28} ok       {what}")
            else:
                typer.echo(f"{r['role']:<12} {r['where']:<28} MISSING  {r['error']}")
    missing = [r["role"] for r in rows if not r["answers"]]
    if missing:
        typer.echo(f"rigd: {len(missing)} of {len(rows)} devices do not answer: {', '.join(missing)}", err=True)
        raise typer.Exit(1)
