"""Errors meant for people, not tracebacks.

Anything derived from :class:`UserError` is caught by the CLI, printed as one
clear message on stderr and turned into its exit code (2 for bad input by
default). Library callers can catch it like any exception.
"""


class UserError(Exception):
    """A problem caused by input (config, file, argument) that the user can fix."""

    exit_code = 2

    def __init__(self, message: str, *, hint: str | None = None, exit_code: int | None = None):
        super().__init__(message)
        self.message = message
        self.hint = hint
        if exit_code is not None:
            self.exit_code = exit_code

    def __str__(self) -> str:
        # one line on stderr: the hint (what to do next) follows the message on the same line
        if self.hint:
            return f"{self.message} (hint: {self.hint})"
        return self.message


class ConfigError(UserError):
    """The configuration file is unreadable or has invalid values (one line per problem)."""

    def __init__(self, problems: list[str], source: str = "config"):
        self.problems = problems
        self.source = source
        text = "\n".join(f"{source}: {p}" for p in problems)
        super().__init__(text, hint="fix the values above; `rigd config check FILE` re-checks")
