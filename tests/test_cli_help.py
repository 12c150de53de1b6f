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


def test_help_shows_no_bool_type_for_flags_and_reflows_paragraphs():
    from typer.testing import CliRunner

    runner = CliRunner()
    root = typer.main.get_command(app)
    for path, _ in _walk(root):
        out = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "200"}).output
        assert "<bool>" not in out, path  # a flag takes no value
    out = runner.invoke(app, ["demo", "--help"], env={"COLUMNS": "200"}).output
    # The docstring's second paragraph has hard line breaks at ~85 columns; at 200 it is one line.
    assert "(loopback TCP, a pseudo-terminal, a pyusb backend) fed by the simulator." in out
    assert "--json" in out and "--keep" in out
