"""The project's exception base classes and the CLI's exit codes.

Every exception class of every package derives from :class:`SkidbenchError`, so a
caller (the CLI, a script around the Python API) catches one type. Those that mean
bad user input (a scenario, a trajectory, a fault spec, a file, an option) derive
from :class:`BadInputError`, which is also a :class:`ValueError`: code that catches
``ValueError`` keeps catching them.

The module sits in ``dbc``, the lowest layer, and imports nothing, so every package
may import it (docs/DESIGN.md, the dependency rule).
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["BadInputError", "ExitCode", "SkidbenchError", "exit_code_for"]


class SkidbenchError(Exception):
    """Base of every exception the project raises on purpose."""


class BadInputError(SkidbenchError, ValueError):
    """Bad user input: the CLI prints one line and exits 2, before anything runs."""


class ExitCode(IntEnum):
    """The process exit codes of the CLI (and of a run's outcome)."""

    OK = 0
    """Finished; every check met."""
    FAILED = 1
    """A failed run (stopped by a fault, a requirement not met) or an internal error."""
    BAD_INPUT = 2
    """Bad user input: nothing ran and nothing in --out was touched."""
    INTERRUPTED = 130
    """Ctrl-C or SIGTERM: what finished is kept (128 + SIGINT, the shell's convention)."""


def exit_code_for(exc: BaseException) -> ExitCode:
    """The exit code for an exception that ends a command."""
    if isinstance(exc, BadInputError):
        return ExitCode.BAD_INPUT
    if isinstance(exc, KeyboardInterrupt):
        return ExitCode.INTERRUPTED
    return ExitCode.FAILED
