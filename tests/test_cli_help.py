"""Every command and group answers --help (typer/Unix conventions), exit 0, text on stdout."""

import typer.main

from rigd.cli import app


def _walk(cmd, path: tuple[str, ...] = ()):
    yield path, cmd
    if hasattr(cmd, "commands"):
        for name, sub in cmd.commands.items():
            yield from _walk(sub, path + (name,))


def test_every_command_has_help():
    from typer.testing import CliRunner

    root = typer.main.get_command(app)
    runner = CliRunner()
    seen = 0
    for path, cmd in _walk(root):
        res = runner.invoke(app, [*path, "--help"])
        assert res.exit_code == 0, (path, res.output)
        assert "Usage" in res.output, path
        if path:
            assert (cmd.help or cmd.short_help), f"command {' '.join(path)} has no help text"
        seen += 1
    assert seen >= 3


def test_version(cli):
    r = cli("--version")
    assert r.returncode == 0 and r.stdout.startswith("rigd ")
