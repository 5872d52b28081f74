"""A small progress display on stderr: cells done/total, failures, elapsed time, ETA.

On a terminal the bar redraws in place once the run has lasted a second; otherwise (a log file,
a CI job) one line is printed per finished cell.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Progress of ``total`` cells.

    Parameters
    ----------
    total : int
        Cells to compute.
    stream : file, optional
        Where to write (stderr by default).
    enabled : bool
        False disables all output (``--quiet``).
    delay : float
        Seconds before the in-place bar first appears.
    """

    def __init__(self, total: int, stream: TextIO | None = None, *, enabled: bool = True, delay: float = 1.0) -> None:
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and total > 0
        self.delay = delay
        self.done = 0
        self.failures = 0
        self.start = time.monotonic()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._drawn = False

    def line(self) -> str:
        """The status text: ``[####....] 3/10 cells, 1 failed, 0:12 elapsed, ETA 0:28``."""
        elapsed = time.monotonic() - self.start
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        eta = _clock(elapsed / self.done * (self.total - self.done)) if self.done else "?"
        return (f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} cells, "
                f"{self.failures} failed, {_clock(elapsed)} elapsed, ETA {eta}")

    def update(self, row: dict[str, Any]) -> None:
        """Record one finished row and redraw."""
        self.done += 1
        if row.get("status") in ("failed", "timeout"):
            self.failures += 1
        if not self.enabled:
            return
        if self.tty:
            if time.monotonic() - self.start >= self.delay or self.done == self.total:
                self.stream.write("\r" + self.line())
                self.stream.flush()
                self._drawn = True
        else:
            elapsed = time.monotonic() - self.start
            eta = _clock(elapsed / self.done * (self.total - self.done))
            self.stream.write(f"[{self.done}/{self.total}] {row.get('problem')} {row.get('method_id')} "
                              f"seed={row.get('seed')} {row.get('status')} ({self.failures} failed, "
                              f"{_clock(elapsed)} elapsed, ETA {eta})\n")
            self.stream.flush()

    def close(self) -> None:
        """End the in-place line."""
        if self.enabled and self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
