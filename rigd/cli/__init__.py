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
        rc = app(args=argv, prog_name="rigd", standalone_mode=False)
    except UserError as exc:
        _fail(str(exc), exc.exit_code)
    except KeyboardInterrupt:
        _fail("interrupted", 130)
    except Exception as exc:
        # click's usage errors (typer may vendor click, so matched by their API, not by class):
        # one line naming the option, not the usage block
        if hasattr(exc, "format_message") and isinstance(getattr(exc, "exit_code", None), int):
            ctx = getattr(exc, "ctx", None)
            where = f" (see `{ctx.command_path} --help`)" if ctx is not None and exc.exit_code == 2 else ""
            _fail(" ".join(exc.format_message().split()) + where, exc.exit_code)
        if type(exc).__name__ == "Abort":  # end of input at a prompt
            _fail("interrupted", 130)
        raise
    sys.exit(rc if isinstance(rc, int) else 0)


def _fail(message: str, code: int) -> None:
    typer.echo(f"rigd: error: {message}", err=True)
    sys.exit(code)
