"""`rigd daemon`, `rigd scan start|stop|pause|resume`, `rigd status`, `rigd hz`, `rigd jitter`.

The daemon runs in the foreground (systemd ``Type=notify``); every other command
is a client of its control socket (``--socket PATH``, else the config's
``control.socket``, else ``/run/rigd/rigd.sock``). Data on stdout, messages on
stderr; a client problem is one line and exit 1, bad arguments exit 2.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, Optional

import typer

scan_app = typer.Typer(help="Start, stop, pause and resume the scan of a row (talks to `rigd daemon`).",
                       no_args_is_help=True)

CONFIG_HELP = "Trolley config (TOML); default $RIGD_CONFIG or /etc/rigd/rigd.toml."
SOCKET_HELP = "Control socket of the daemon; default from the config's control.socket."


def register(app: typer.Typer) -> None:
    app.command("daemon")(daemon)
    app.command("status")(status)
    app.command("hz")(hz)
    app.command("jitter")(jitter)
    app.add_typer(scan_app, name="scan")


# -- the daemon ------------------------------------------------------------------------------------

def daemon(
    config: Optional[Path] = typer.Option(None, "--config", "-c", help=CONFIG_HELP),
    socket_path: Optional[Path] = typer.Option(None, "--socket", help="Override control.socket."),
    log_level: str = typer.Option("info", "--log-level", help="debug | info | warning | error"),
) -> None:
    """Run the acquisition daemon in the foreground (what systemd starts; sd_notify READY/WATCHDOG/STATUS).

    SIGTERM or SIGINT finish the current trigger, close the session cleanly and exit 0.
    """
    import logging
    import signal

    from rigd.config import load_config
    from rigd.daemon.notify import Notifier
    from rigd.daemon.service import Daemon
    from rigd.errors import UserError

    level = getattr(logging, log_level.upper(), None)
    if not isinstance(level, int):
        raise UserError(f"--log-level: {log_level!r} is not one of debug, info, warning, error")
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s" if os.environ.get("INVOCATION_ID")
                        else "%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg = load_config(config)
    d = Daemon(cfg, socket_path=socket_path, notifier=Notifier())

    def _stop(signum, _frame):
        d.request_stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    code = d.run()
    raise typer.Exit(code)


# -- clients -----------------------------------------------------------------------------------------

def _client(config: Optional[Path], socket_path: Optional[Path], timeout_s: float = 60.0):
    from rigd.config import DEFAULT_CONFIG_PATH, ENV_CONFIG, ControlConfig, load_config
    from rigd.daemon.client import Client

    if socket_path is None and os.environ.get("RIGD_SOCKET"):
        socket_path = Path(os.environ["RIGD_SOCKET"])
    if socket_path is None:
        if config is not None or os.environ.get(ENV_CONFIG) or DEFAULT_CONFIG_PATH.exists():
            socket_path = load_config(config).control.socket
        else:
            socket_path = ControlConfig().socket
    return Client(socket_path, timeout_s=timeout_s)


def _print_json(obj: Any) -> None:
    typer.echo(json.dumps(obj, indent=2, sort_keys=True, default=str))


def _scan(cmd: str, config, socket_path, **args) -> dict:
    return _client(config, socket_path).call(cmd, **args)


@scan_app.command("start")
def scan_start(
    row: str = typer.Option(..., "--row", "-r", help="Row id, e.g. R12 (letters, digits, . _ -)."),
    operator: str = typer.Option("", "--operator", help="Who is pushing the trolley."),
    note: str = typer.Option("", "--note", help="Free text stored in the session."),
    max_triggers: Optional[int] = typer.Option(None, "--max-triggers", min=1,
                                               help="Stop by itself after this many triggers."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help=CONFIG_HELP),
    socket_path: Optional[Path] = typer.Option(None, "--socket", help=SOCKET_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the reply as JSON."),
) -> None:
    """Open a session for a row and start triggering (devices are checked first)."""
    extra = {"max_triggers": max_triggers} if max_triggers is not None else {}
    res = _scan("scan.start", config, socket_path, row=row, operator=operator, note=note, **extra)
    if as_json:
        _print_json(res)
    else:
        typer.echo(f"scanning row {res['row']} ({res['mode']} mode) -> {res['session']}")


@scan_app.command("stop")
def scan_stop(
    config: Optional[Path] = typer.Option(None, "--config", "-c", help=CONFIG_HELP),
    socket_path: Optional[Path] = typer.Option(None, "--socket", help=SOCKET_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the reply as JSON."),
) -> None:
    """Finish the current trigger, close the session file and go idle."""
    res = _scan("scan.stop", config, socket_path)
    if as_json:
        _print_json(res)
    else:
        typer.echo(f"row {res.get('row')}: {res.get('triggers')} triggers, {res.get('dropped')} dropped, "
                   f"{res.get('plants')} plants -> {res.get('session')}")


@scan_app.command("pause")
def scan_pause(
    config: Optional[Path] = typer.Option(None, "--config", "-c", help=CONFIG_HELP),
    socket_path: Optional[Path] = typer.Option(None, "--socket", help=SOCKET_HELP),
) -> None:
    """Stop triggering but keep the session open (e.g. while moving round an obstacle)."""
    typer.echo(_scan("scan.pause", config, socket_path)["state"])


@scan_app.command("resume")
def scan_resume(
    config: Optional[Path] = typer.Option(None, "--config", "-c", help=CONFIG_HELP),
    socket_path: Optional[Path] = typer.Option(None, "--socket", help=SOCKET_HELP),
) -> None:
    """Continue a paused scan in the same session."""
    typer.echo(_scan("scan.resume", config, socket_path)["state"])


def _fmt(v: Any, nd: int = 1, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}{unit}"
    return f"{v}{unit}"


def format_status(st: dict) -> str:
    lines = []
    head = f"state: {st['state']}"
    reason = st.get("reason") or ""
    parts = reason.split("; ") if reason.startswith("devices not answering: ") else [reason]
    if reason:
        head += f" ({parts[0]})" if len(parts) == 1 else f" ({parts[0].split(': ', 1)[0]}):"
    lines.append(head)
    if len(parts) > 1:
        parts[0] = parts[0].split(": ", 1)[1]
        lines += [f"  {p}" for p in parts]
    if "row" in st:
        lines.append(f"row {st['row']}  {st['mode']} mode  {st['triggers']} triggers  "
                     f"{_fmt(st.get('rate_hz'))} Hz" + (f" of {_fmt(st['target_hz'])}" if st.get("target_hz") else "")
                     + f"  late {st.get('late_triggers', 0)}  skipped slots {st.get('skipped_slots', 0)}")
        lines.append(f"session: {st['session']}")
        w = st.get("writer", {})
        lines.append(f"writer: queue {_fmt(st.get('queue_depth'))}  dropped {st.get('dropped', 0)}  "
                     f"written {w.get('written', '-')}  last write {_fmt(w.get('last_write_ms'))} ms")
        qr = st.get("qr") or {}
        lines.append(f"plants seen: {st.get('plants_seen', 0)}  qr decoded {qr.get('done', 0)}, "
                     f"skipped {qr.get('skipped', 0)}")
    elif st.get("last_scan"):
        ls = st["last_scan"]
        lines.append(f"last scan: row {ls['row']}, {ls['triggers']} triggers, {ls['dropped']} dropped, "
                     f"{ls['stopped_reason']} -> {ls['session']}")
    lines.append(f"disk free: {_fmt(st.get('disk_free_mb'), 0)} MB")
    if st.get("rigs"):
        lines.append("rigs:")
        for name, r in st["rigs"].items():
            lines.append(f"  {name:<12} ok {r['ok']}  late {r['late']}  missing {r['missing']}  "
                         f"corrupt {r['corrupt']}  flash missed {r['flash_missed']}")
    lines.append("devices:")
    for role, h in st.get("devices", {}).items():
        fr = h.get("frames")
        state = h.get("state") or ("up" if h.get("up") else "not open")
        extra = ""
        if fr:
            extra = (f"ok {fr['ok']}  late {fr['late']}  missing {fr['missing']}  corrupt {fr['corrupt']}  "
                     f"{_fmt(h.get('hz'))} Hz")
        elif "errors" in h:
            extra = f"errors {h['errors']}"
        err = f"  ({h['last_error']})" if h.get("last_error") and state != "up" else ""
        lines.append(f"  {role:<12} {state:<13} {extra}{err}")
    ev = st.get("events") or []
    if ev:
        lines.append("recent events:")
        import datetime as dt

        for e in ev[-5:]:
            t = dt.datetime.fromtimestamp(e["t_utc_ns"] / 1e9, dt.timezone.utc).strftime("%H:%M:%S")
            lines.append(f"  {t} {e['level']:<7} {e['source']}: {e['message']}")
    return "\n".join(lines)


def status(
    watch: bool = typer.Option(False, "--watch", "-w", help="Keep updating until Ctrl-C."),
    interval: float = typer.Option(1.0, "--interval", min=0.05, max=60, help="Seconds between --watch updates."),
    as_json: bool = typer.Option(False, "--json", help="JSON (one object per line with --watch)."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help=CONFIG_HELP),
    socket_path: Optional[Path] = typer.Option(None, "--socket", help=SOCKET_HELP),
    count: int = typer.Option(0, "--count", min=0, help="With --watch: stop after this many updates (0 = never)."),
) -> None:
    """State, triggers, rate, per-rig health, plants seen, queue depth, drops, disk free."""
    c = _client(config, socket_path)
    if not watch:
        st = c.call("status")
        if as_json:
            _print_json(st)
        else:
            typer.echo(format_status(st))
        return
    tty = sys.stdout.isatty()
    try:
        for i, st in enumerate(c.subscribe(interval_s=interval), 1):
            if as_json:
                typer.echo(json.dumps(st, sort_keys=True, default=str))
            else:
                if tty:
                    typer.echo("\x1b[H\x1b[2J", nl=False)
                typer.echo(format_status(st) + ("" if tty else "\n"))
            if count and i >= count:
                return
    except KeyboardInterrupt:
        return


def hz(
    config: Optional[Path] = typer.Option(None, "--config", "-c", help=CONFIG_HELP),
    socket_path: Optional[Path] = typer.Option(None, "--socket", help=SOCKET_HELP),
    as_json: bool = typer.Option(False, "--json", help="JSON output."),
) -> None:
    """Achieved trigger rate and frame rate per device (over the last ~64 frames)."""
    res = _client(config, socket_path).call("hz")
    if as_json:
        _print_json(res)
        return
    typer.echo(f"{'trigger':<14} {_fmt(res.get('trigger_hz'), 2):>8} Hz"
               + (f"  (target {_fmt(res['target_hz'], 2)})" if res.get("target_hz") else ""))
    for role, v in res.get("devices", {}).items():
        typer.echo(f"{role:<14} {_fmt(v, 2):>8} Hz")


def jitter(
    config: Optional[Path] = typer.Option(None, "--config", "-c", help=CONFIG_HELP),
    socket_path: Optional[Path] = typer.Option(None, "--socket", help=SOCKET_HELP),
    as_json: bool = typer.Option(False, "--json", help="JSON output."),
) -> None:
    """Trigger lateness (p50/p99/max), trigger and frame interval statistics, inter-rig skew."""
    res = _client(config, socket_path).call("jitter")
    if as_json:
        _print_json(res)
        return
    if "lateness_ms" not in res:
        typer.echo(f"no scan ({res.get('state')}): nothing measured yet")
        return

    def row(name: str, s: dict, unit: str) -> str:
        return (f"{name:<22} n {s['n']:>6}  p50 {_fmt(s['p50'], 2):>8}  p99 {_fmt(s['p99'], 2):>8}  "
                f"max {_fmt(s['max'], 2):>8}  std {_fmt(s['std'], 2):>8} {unit}")

    typer.echo(row("trigger lateness", res["lateness_ms"], "ms"))
    typer.echo(row("trigger interval", res["trigger_interval_ms"], "ms"))
    typer.echo(row("controller interval", res["controller_interval_ms"], "ms"))
    # One unit on screen: the skew is measured in µs (and stays so in --json), shown in ms like the rest.
    skew_ms = {k: (v / 1000.0 if isinstance(v, (int, float)) and k != "n" else v) for k, v in res["skew_us"].items()}
    typer.echo(row("rig skew", skew_ms, "ms"))
    for role, s in res.get("frame_interval_ms", {}).items():
        typer.echo(row(f"{role} interval", s, "ms"))
    typer.echo(f"skipped time slots: {res.get('skipped_slots', 0)}")
