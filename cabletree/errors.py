"""User-facing errors.

Everything a user can cause (a bad tree or cable file, an unknown name, unreachable hardware, a
command the safety envelope refuses) raises a subclass of :class:`CabletreeError`. The command
line prints the message of such an error on one line, without a traceback, and exits with
status 2. Programming errors are left to raise whatever Python raises.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

__all__ = [
    "BackendError",
    "CabletreeError",
    "ConfigError",
    "HardwareError",
    "Location",
    "SafetyError",
    "TreeError",
    "UnknownNameError",
    "did_you_mean",
]


class CabletreeError(Exception):
    """Base class of every error a user can cause; printed without a traceback."""


@dataclass(frozen=True)
class Location:
    """A place in a text file, 1-based like compilers print it.

    Args:
        file: path of the file as the user gave it.
        line: 1-based line number, or 0 when unknown.
        column: 1-based column number, or 0 when unknown.
    """

    file: str
    line: int = 0
    column: int = 0

    def __str__(self) -> str:
        if self.line <= 0:
            return self.file
        return f"{self.file}:{self.line}:{max(self.column, 1)}"


class ConfigError(CabletreeError):
    """A configuration file (cable, hardware, calibration, model) is missing or invalid.

    Args:
        message: what is wrong.
        where: the file, and where known the line and column.
        field: the offending field, dotted (``plug.diameter_m``), when there is one.
    """

    def __init__(self, message: str, where: Location | str | None = None, field: str | None = None):
        self.message = message
        self.where = Location(where) if isinstance(where, str) else where
        self.field = field
        prefix = f"{self.where}: " if self.where is not None else ""
        subject = f"field '{field}': " if field else ""
        super().__init__(f"{prefix}{subject}{message}")


class TreeError(CabletreeError):
    """A task tree file is invalid; carries every problem found, each with its location.

    Args:
        problems: ``(location, message)`` pairs, in file order.
    """

    def __init__(self, problems: Iterable[tuple[Location, str]]):
        self.problems = list(problems)
        super().__init__("\n".join(f"{loc}: {msg}" for loc, msg in self.problems))


class UnknownNameError(CabletreeError):
    """A name (cable preset, behaviour, suite, controller) is not known."""


class BackendError(CabletreeError):
    """A backend cannot be created or has failed (simulation or hardware)."""


class HardwareError(BackendError):
    """Real hardware is unreachable, faulted or answering wrongly."""


class SafetyError(CabletreeError):
    """A command was refused by the safety envelope, or the robot entered a safety stop."""


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """A " (did you mean 'x'?)" suffix for a misspelt name, or "" when nothing is close.

    Args:
        name: what the user wrote.
        choices: the valid names.

    Returns:
        The suffix to append to an error message.
    """
    import difflib

    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""
