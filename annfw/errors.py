"""Errors that the command line maps to exit codes."""

from __future__ import annotations


class AnnfwError(Exception):
    """Base class. ``exit_code`` is what ``annfw`` exits with."""

    exit_code = 2


class InputError(AnnfwError):
    """Bad user input: a model or board file, arguments, a missing manifest (exit 2)."""

    exit_code = 2

    def __init__(self, file: str | None, field: str | None, expected: str):
        self.file = file
        self.field = field
        self.expected = expected
        where = []
        if file:
            where.append(str(file))
        if field:
            where.append(field)
        super().__init__(f"{': '.join(where)}: {expected}" if where else expected)


class BuildError(AnnfwError):
    """The C does not build, or a runner fails (exit 3)."""

    exit_code = 3



class Terminated(KeyboardInterrupt):
    """SIGTERM arrived: handled as an interruption (a recording is closed and marked "interrupted",
    reason ``SIGTERM``), exit 143 (128 + 15)."""

    exit_code = 143
