"""Matrix checks shared by problem and controller validation; each error names the field."""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.kernel.errors import InvalidDataError


def as_matrix(
    value: Any,
    field: str,
    *,
    rows: int | None = None,
    cols: int | None = None,
    error: type[InvalidDataError] = InvalidDataError,
) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array, checking its shape.

    Scalars become 1x1 matrices and 1-D arrays become columns, so ``R=1`` and
    ``B=[0.1, 0.2]`` are accepted as the paper writes them.
    """
    if np.iscomplexobj(value):  # a cast to float would drop the imaginary parts with only a warning
        raise error(field, "has complex entries; expected a real matrix")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise error(field, f"not a numeric matrix ({exc})") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    elif arr.ndim != 2:
        raise error(field, f"expected a 2-D matrix, got an array with {arr.ndim} dimensions")
    if not np.all(np.isfinite(arr)):
        raise error(field, "contains NaN or infinite entries")
    if rows is not None and arr.shape[0] != rows:
        raise error(field, f"expected {rows} rows, got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise error(field, f"expected {cols} columns, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


def check_symmetric(
    mat: np.ndarray, field: str, *, error: type[InvalidDataError] = InvalidDataError
) -> None:
    """Raise unless ``mat`` is square and symmetric to 1e-10 relative."""
    if mat.shape[0] != mat.shape[1]:
        raise error(field, f"must be square, got shape {mat.shape}")
    scale = max(1.0, float(np.max(np.abs(mat))))
    if np.max(np.abs(mat - mat.T)) > 1e-10 * scale:
        raise error(field, "must be symmetric")


def check_definite(
    mat: np.ndarray,
    field: str,
    *,
    strict: bool,
    error: type[InvalidDataError] = InvalidDataError,
    what: str = "",
) -> None:
    """Raise unless symmetric ``mat`` is positive semidefinite (or definite if ``strict``).

    ``what`` names the matrix in the message when it is not ``field`` itself (a joint matrix
    that ``field`` is a block of).
    """
    check_symmetric(mat, field, error=error)
    eigs = np.linalg.eigvalsh(0.5 * (mat + mat.T))
    scale = max(1.0, float(np.max(np.abs(eigs))))
    subject = f"{what} " if what else ""
    if strict and eigs.min() <= 1e-12 * scale:
        raise error(field, f"{subject}must be positive definite (smallest eigenvalue {eigs.min():.3g})")
    if not strict and eigs.min() < -1e-10 * scale:
        raise error(field, f"{subject}must be positive semidefinite (smallest eigenvalue {eigs.min():.3g})")


#: What a sample time must be, as error messages say it.
SAMPLE_TIME = "a positive finite sample time (seconds)"


def positive_number(field: str, value: Any, what: str = "a positive number",
                    error: type[InvalidDataError] = InvalidDataError) -> float:
    """``value`` as a finite float ``> 0``; ``error`` (an `InvalidDataError`) naming ``field`` otherwise
    (booleans refused).

    Examples
    --------
    >>> positive_number("limit", 10)
    10.0
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if isinstance(value, bool) or not np.isfinite(number) or number <= 0:
        raise error(field, f"must be {what}, got {value!r}")
    return number
