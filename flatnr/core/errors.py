"""User-facing error types.

Every problem a user can cause is reported as a typed exception whose message
names the file, the key (or line) and what to do; the CLI turns these into a
message on stderr and exit code 2, never a traceback.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Problem:
    """One problem found in a model: where it is and what is wrong."""

    source: str
    key: str
    message: str

    def __str__(self) -> str:
        where = f"{self.source}: {self.key}" if self.key else self.source
        return f"{where}: {self.message}"


class FlatnrError(Exception):
    """Base class of errors caused by user input (CLI exit code 2)."""


class ExpressionError(FlatnrError):
    """An expression string could not be parsed or is not allowed.

    ``position`` is the 0-based character offset of the problem, or None.
    """

    def __init__(self, message: str, position: int | None = None):
        self.message = message
        self.position = position
        super().__init__(message if position is None else f"{message} (at character {position + 1})")


class ModelError(FlatnrError):
    """A model is invalid; carries every problem found, not just the first."""

    def __init__(self, problems: list[Problem] | tuple[Problem, ...]):
        self.problems = tuple(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class DerivationTimeout(FlatnrError):
    """A symbolic derivation did not finish within its time limit."""

    def __init__(self, what: str, seconds: float):
        self.what = what
        self.seconds = seconds
        super().__init__(f"{what}: not found within {seconds:g} s (raise --timeout to allow more time)")
