"""The project's exceptions: one base class, subclasses of the built-in type users expect."""

from __future__ import annotations


class LqgBenchError(Exception):
    """Base class of every error raised on purpose by lqgbench."""


class InvalidDataError(LqgBenchError, ValueError):
    """Input data with the wrong shape, symmetry, definiteness or structure.

    Parameters
    ----------
    field : str
        Name of the offending field (e.g. ``"Q"`` or ``"controller.AK"``).
    reason : str
        What is wrong with it.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class InvalidProblemError(InvalidDataError):
    """A problem's data fails validation (the message names the field)."""


class InvalidControllerError(InvalidDataError):
    """A controller's matrices are inconsistent (the message names the field)."""


class UnknownNameError(LqgBenchError, ValueError):
    """A problem, method, parameter or suite name that is not registered."""

    def __init__(self, kind: str, name: str, known: list[str] | tuple[str, ...]) -> None:
        self.kind = kind
        self.name = name
        self.known = list(known)
        listing = ", ".join(sorted(self.known)) or "(none)"
        super().__init__(f"unknown {kind} {name!r}; known: {listing}")


class MethodError(LqgBenchError, RuntimeError):
    """A method failed to synthesise a controller."""
