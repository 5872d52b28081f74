"""Warnings raised while a cell runs, captured for its row instead of printed over the progress line.

`capture_warnings` records every warning raised inside its block (each repetition counted), grouped
by category and message, with Python's default filters otherwise (deprecation, import and resource
warnings are not shown, as outside a test run); the row stores them in its
``warnings`` column (`bench.harness.store`). `convergence_note` picks out a library's report that an
iteration did not converge (scipy's pole placement: "Convergence was not reached ..."; any
``*ConvergenceWarning``), which the runner also names in the row's ``solver_status``.
"""

from __future__ import annotations

import contextlib
import warnings
from typing import Any, Iterator, Sequence

#: At most this many distinct warnings are kept per cell (the rest are counted in the last entry).
MAX_DISTINCT = 20
#: Characters kept of each warning's message.
MAX_MESSAGE = 300
#: Categories Python's default filters hide outside ``__main__``; hidden here too.
_IGNORED = (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning)


class WarningLog:
    """The warnings of one cell: ``entries`` is a list of ``{"category", "message", "count"}`` in order of
    first appearance (JSON values, as stored)."""

    def __init__(self) -> None:
        self.entries: list[dict[str, Any]] = []
        self._index: dict[tuple[str, str], dict[str, Any]] = {}
        self.dropped = 0

    def add(self, category: str, message: str) -> None:
        """Count one warning."""
        message = " ".join(str(message).split())[:MAX_MESSAGE]
        key = (category, message)
        entry = self._index.get(key)
        if entry is not None:
            entry["count"] += 1
        elif len(self.entries) < MAX_DISTINCT:
            entry = self._index[key] = {"category": category, "message": message, "count": 1}
            self.entries.append(entry)
        else:
            self.dropped += 1

    def extend(self, entries: Sequence[dict[str, Any]]) -> None:
        """Merge entries captured elsewhere (the agent process of a model-free cell)."""
        for e in entries:
            for _ in range(max(1, int(e.get("count", 1)))):
                self.add(str(e.get("category", "Warning")), str(e.get("message", "")))

    def to_list(self) -> list[dict[str, Any]]:
        """The stored form (a last entry counts warnings beyond `MAX_DISTINCT` distinct ones)."""
        extra = [{"category": "lqgbench", "message": "further distinct warnings not kept", "count": self.dropped}]
        return [dict(e) for e in self.entries] + (extra if self.dropped else [])


@contextlib.contextmanager
def capture_warnings() -> Iterator[WarningLog]:
    """Record every warning raised in the block into the yielded `WarningLog` (nothing is printed).

    Examples
    --------
    >>> import warnings
    >>> with capture_warnings() as log:
    ...     for _ in range(3):
    ...         warnings.warn("Convergence was not reached after maxiter iterations.")
    >>> log.to_list()
    [{'category': 'UserWarning', 'message': 'Convergence was not reached after maxiter iterations.', 'count': 3}]
    """
    log = WarningLog()

    def record(message: Any, category: type[Warning], *args: Any, **kwargs: Any) -> None:
        log.add(category.__name__, str(message))

    with warnings.catch_warnings():
        warnings.simplefilter("always")  # every repetition, also of warnings a module showed once before
        for category in _IGNORED:
            warnings.filterwarnings("ignore", category=category)
        warnings.showwarning = record
        yield log


def convergence_note(entries: Sequence[dict[str, Any]]) -> str | None:
    """``"library warning: <message>"`` for the first warning that reports non-convergence, else None."""
    for e in entries:
        category, message = str(e.get("category", "")), str(e.get("message", ""))
        if "convergence" in category.lower() or "converge" in message.lower():
            return f"library warning: {category}: {message.splitlines()[0] if message else ''}"
    return None
