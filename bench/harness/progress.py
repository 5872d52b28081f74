"""The progress display of ``bench run`` on stderr: counts, the running cells, and an ETA that is measured.

On a terminal one status line redraws in place, every second and at each event (cut to the
terminal's width); otherwise (a log file,
a CI job) one line is printed per finished cell. Nothing else a cell does is printed over it: warnings
raised inside cells are stored with their rows (`bench.harness.capture`).

The ETA
-------
Cells of different methods differ in cost by orders of magnitude, so the time left is estimated per
remaining cell, from the measured compute times (``synthesis_time + score_time`` of the stored rows)
of the finished cells most like it (`Estimator`): the same method on the same problem; else the same
method on the problems of the nearest order (a problem's order is learned from its first finished
row); else the same method anywhere. The sum is divided by the number of workers, less what the
running cells have already spent. Cells of a method with no finished cell yet have no estimate: the
ETA is then a lower bound, ``ETA >= 3:20 (+5 cells not timed yet)``.
"""

from __future__ import annotations

import math
import shutil
import sys
import threading
import time
from collections import Counter
from typing import Any, Sequence, TextIO

from bench.harness.runner import Cell


def clock(seconds: float) -> str:
    """``m:ss`` or ``h:mm:ss``.

    Examples
    --------
    >>> clock(75), clock(3725)
    ('1:15', '1:02:05')
    """
    seconds = int(round(max(0.0, seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def cell_label(problem: str, method_id: str, seed: Any) -> str:
    """``problem method_id seed=S``: how progress and summaries name a cell."""
    return f"{problem} {method_id} seed={seed}"


class Estimator:
    """Compute-time estimates of cells from the finished cells of the same run (see the module docstring)."""

    def __init__(self) -> None:
        self._by_cell: dict[tuple[str, str], list[float]] = {}
        self._order: dict[str, int] = {}

    def add(self, row: dict[str, Any]) -> None:
        """Learn from one finished row (its compute time and its problem's order)."""
        order = row.get("problem_order")
        if isinstance(order, int) and not isinstance(order, bool):
            self._order[row["problem"]] = order
        spent = sum(float(row[k]) for k in ("synthesis_time", "score_time")
                    if isinstance(row.get(k), (int, float)) and math.isfinite(row[k]))
        self._by_cell.setdefault((row["method"], row["problem"]), []).append(spent)

    def seconds(self, method: str, problem: str) -> float | None:
        """The estimated compute time of a cell of ``method`` on ``problem``, or None if nothing is known."""
        same = self._by_cell.get((method, problem))
        if same:
            return sum(same) / len(same)
        mine = {p: v for (m, p), v in self._by_cell.items() if m == method}
        if not mine:
            return None
        order = self._order.get(problem)
        sized = {p: v for p, v in mine.items() if p in self._order}
        if order is not None and sized:
            nearest = min(abs(math.log(max(self._order[p], 1) / max(order, 1))) for p in sized)
            close = [t for p, v in sized.items()
                     if abs(math.log(max(self._order[p], 1) / max(order, 1))) <= nearest + 1e-12 for t in v]
            return sum(close) / len(close)
        spent = [t for v in mine.values() for t in v]
        return sum(spent) / len(spent)


class Progress:
    """Progress of the cells of one run.

    Parameters
    ----------
    cells : sequence of Cell, or int
        The cells this run computes (or just their number: then no ETA per cell).
    stream : file, optional
        Where to write (stderr by default).
    enabled : bool
        False disables all output (``--quiet``).
    delay : float
        Seconds before the in-place line first appears.
    workers : int
        Cells computed at once (the ETA divides the work left by it).
    """

    def __init__(self, cells: Sequence[Cell] | int, stream: TextIO | None = None, *, enabled: bool = True,
                 delay: float = 1.0, workers: int = 1) -> None:
        self.cells = [] if isinstance(cells, int) else list(cells)
        self.total = cells if isinstance(cells, int) else len(self.cells)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and self.total > 0
        self.delay = delay
        self.workers = max(1, int(workers))
        self.done = 0
        self.counts: Counter[str] = Counter()
        self.start = time.monotonic()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.estimator = Estimator()
        self.running: dict[str, tuple[Cell, float]] = {}
        self._finished: set[str] = set()
        self._drawn = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        if self.enabled and self.tty:
            threading.Thread(target=self._tick, name="lqgbench-progress", daemon=True).start()

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            self._draw()

    @property
    def failures(self) -> int:
        """Failed and timed-out cells so far."""
        return self.counts["failed"] + self.counts["timeout"]

    # ------------------------------------------------------------------ events
    def started(self, cell: Cell) -> None:
        """A cell started running (``on_start`` of the executors)."""
        self.running[cell.id] = (cell, time.monotonic())
        self._draw()

    def update(self, row: dict[str, Any]) -> None:
        """Record one finished row and redraw (``on_row`` of the runner)."""
        self.done += 1
        self.counts[str(row.get("status"))] += 1
        self.running.pop(str(row.get("cell_id")), None)
        self._finished.add(str(row.get("cell_id")))
        self.estimator.add(row)
        if not self.enabled:
            return
        if self.tty:
            self._draw(force=self.done == self.total)
        else:
            status = str(row.get("status"))
            spent = self._spent(row)
            self.stream.write(f"[{self.done}/{self.total}] {cell_label(row.get('problem'), row.get('method_id'), row.get('seed'))}"
                              f" {status} in {spent:.1f} s ({self._counts()}; {self._times()})\n")
            self.stream.flush()

    def close(self) -> None:
        """End the in-place line (and its redrawing)."""
        self._stop.set()
        with self._lock:
            if self.enabled and self.tty and self._drawn:
                self.stream.write("\n")
                self.stream.flush()
                self._drawn = False

    # ------------------------------------------------------------------ text
    @staticmethod
    def _spent(row: dict[str, Any]) -> float:
        return sum(float(row[k]) for k in ("synthesis_time", "score_time")
                   if isinstance(row.get(k), (int, float)) and math.isfinite(row[k]))

    def _counts(self) -> str:
        parts = [f"{self.counts['failed']} failed"]
        parts += [f"{self.counts[s]} {s}" for s in ("timeout", "skipped") if self.counts[s]]
        return ", ".join(parts)

    def eta(self) -> str:
        """``ETA m:ss``, ``ETA >= m:ss (+k cells not timed yet)``, or ``ETA ?`` before anything is known."""
        if self.done >= self.total:
            return "ETA 0:00"
        if not self.cells:
            if not self.done:
                return "ETA ?"
            elapsed = time.monotonic() - self.start
            return f"ETA {clock(elapsed / self.done * (self.total - self.done))}"
        now = time.monotonic()
        work, unknown = 0.0, 0
        estimates: dict[tuple[str, str], float | None] = {}  # one estimate per method and problem
        for cell in self.cells:
            if cell.id in self._finished:
                continue
            key = (cell.method, cell.problem)
            if key not in estimates:
                estimates[key] = self.estimator.seconds(*key)
            estimate = estimates[key]
            if estimate is None:
                unknown += 1
                continue
            began = self.running.get(cell.id)
            work += max(0.0, estimate - (now - began[1])) if began else estimate
        if unknown and not work:
            return "ETA ?"
        text = clock(work / self.workers)
        return f"ETA >= {text} (+{unknown} cells not timed yet)" if unknown else f"ETA {text}"

    def _times(self) -> str:
        return f"{clock(time.monotonic() - self.start)} elapsed, {self.eta()}"

    def line(self) -> str:
        """The status text: ``[####....] 3/10 done (1 failed), 0:12 elapsed, ETA 0:28 | running: ...``."""
        width = 20
        filled = int(width * self.done / self.total) if self.total else width
        text = f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} done ({self._counts()}), {self._times()}"
        if self.running:
            now = time.monotonic()
            cells = sorted(self.running.values(), key=lambda item: item[1])
            shown = ", ".join(f"{cell_label(c.problem, c.method_id, c.seed)} {clock(now - t)}" for c, t in cells[:2])
            text += f" | running: {shown}" + (f" +{len(cells) - 2}" if len(cells) > 2 else "")
        return text

    def _draw(self, force: bool = False) -> None:
        if not (self.enabled and self.tty) or self._stop.is_set():
            return
        if not force and time.monotonic() - self.start < self.delay:
            return
        columns = shutil.get_terminal_size((100, 24)).columns
        with self._lock:
            text = self.line()
            if len(text) > columns - 1:
                text = text[:columns - 2] + "…"
            try:
                self.stream.write("\r\033[K" + text)
                self.stream.flush()
            except (OSError, ValueError):  # the terminal went away: stop drawing, the run goes on
                self._stop.set()
                return
            self._drawn = True
