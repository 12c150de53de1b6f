"""The `rigd` command line.

Each sub-module owns one group of commands and exposes ``register(app)``; this
module only composes them and turns :class:`~rigd.errors.UserError` into one
message on stderr plus its exit code (no traceback for a user error).
Heavy imports (h5py, cv2, numpy) stay inside the command functions so that
``rigd --help`` is fast.
"""

from __future__ import annotations

import sys

import typer

from rigd import __version__
from rigd.cli import help_format
from rigd.errors import UserError

help_format.apply()

app = typer.Typer(
    name="rigd",
    help="Acquisition and rig control for the Spy-See phenotyping trolley.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"rigd {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Acquisition and rig control for the Spy-See phenotyping trolley."""


def _register_all() -> None:
    from rigd.cli import (
        calibrate_cmd,
        config_cmd,
        daemon_cmd,
        demo_cmd,
        devices_cmd,
        fake_cmd,
        process_cmd,
        qr_cmd,
        session_cmd,
        sim_cmd,
    )

    for mod in (
        config_cmd,
        session_cmd,
        sim_cmd,
        devices_cmd,
        fake_cmd,
        qr_cmd,
        calibrate_cmd,
        daemon_cmd,
        demo_cmd,
        process_cmd,
    ):
        mod.register(app)


_register_all()


def main(argv: list[str] | None = None) -> None:
    try:
        app(args=argv, prog_name="rigd")
    except UserError as exc:
        typer.echo(f"rigd: error: {exc}", err=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        typer.echo("rigd: interrupted", err=True)
        sys.exit(130)
