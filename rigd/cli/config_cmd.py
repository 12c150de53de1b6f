"""`rigd config …`: check a configuration file."""

from __future__ import annotations

from pathlib import Path

import typer

config_app = typer.Typer(help="Check the trolley configuration.", no_args_is_help=True)


@config_app.command("check")
def check(
    file: Path = typer.Argument(None, help="TOML file (default: $RIGD_CONFIG or /etc/rigd/rigd.toml)."),
    json_out: bool = typer.Option(False, "--json", help="Print the validated config as JSON."),
) -> None:
    """Validate FILE; print one line per problem and exit 2 if anything is wrong."""
    from rigd.config import check_files, load_config, resolve_config_path

    cfg = load_config(file)
    check_files(cfg, source=str(resolve_config_path(file)))
    if json_out:
        typer.echo(cfg.model_dump_json(indent=2))
    else:
        mode = cfg.trigger.mode
        typer.echo(
            f"{resolve_config_path(file)}: ok — {len(cfg.rigs)} rigs, trigger {mode}, "
            f"depth camera {'yes' if cfg.depthcam else 'no'}, sessions in {cfg.storage.directory}",
            err=True,
        )


def register(app: typer.Typer) -> None:
    app.add_typer(config_app, name="config")
