"""Two fixes to how typer (with rich) lays out `--help`, applied once when the CLI is built.

- A flag takes no value, but typer shows ``<bool>`` in its type column (``--json <bool>``):
  flags get no type.
- typer re-flows the first paragraph of a command's docstring but keeps the hard line breaks of
  the others, so they wrap at the source's width and then again at the terminal's: every
  paragraph is re-flowed, except one marked ``\\b`` (click's "keep as is") or one whose lines are
  indented or bulleted (examples, lists).

Both are checked in tests/test_cli_help.py; if a typer release moves these hooks, the help
still works (only unfixed) and that test says so.
"""

from __future__ import annotations


def _reflow(paragraph: str) -> str:
    lines = paragraph.splitlines()
    if paragraph.startswith("\b") or any(line.startswith((" ", "- ", "* ", "$ ")) for line in lines[1:]):
        return paragraph
    return " ".join(line.strip() for line in lines)


def apply() -> None:
    try:
        from typer import core, rich_utils
    except ImportError:  # typer without rich: plain click help, neither problem arises
        return
    option = getattr(core, "TyperOption", None)
    if option is not None and hasattr(option, "display_type_rich"):
        plain = option.display_type_rich

        def display_type_rich(self, ctx):
            if getattr(self, "is_flag", False) and self.metavar is None:
                return None
            return plain(self, ctx)

        option.display_type_rich = display_type_rich
    if hasattr(rich_utils, "_fix_linebreaks"):
        rich_utils._fix_linebreaks = lambda paragraphs, markup_mode: "\n\n".join(_reflow(p) for p in paragraphs)
