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


#: The three things a cell that is not ``ok`` can mean, the first words of its ``solver_status``: no
#: controller of the method's class meets the cell's demand (with the certificate), the method does not
#: apply here (with the one that does), or a solver gave up (a defect, with the statuses).
INFEASIBLE = "infeasible"
CANNOT = "cannot"
SOLVER_FAILED = "solver failed"
VERDICTS = (INFEASIBLE, CANNOT, SOLVER_FAILED)


class MethodError(LqgBenchError, RuntimeError):
    """A method failed to synthesise a controller.

    Parameters
    ----------
    message : str
        What happened, with the numbers.
    verdict : {"infeasible", "cannot", "solver failed"}, optional
        Which of the three it is (`VERDICTS`); the harness writes it at the head of the row's
        ``solver_status``. Unset: a failure the method did not classify, counted as a solver failure.
    """

    def __init__(self, message: str, verdict: str | None = None) -> None:
        if verdict is not None and verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}, got {verdict!r}")
        self.verdict = verdict
        super().__init__(message)
