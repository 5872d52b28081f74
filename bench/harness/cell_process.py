"""A cell run in a child interpreter that can be killed at its deadline (used on Dask workers).

`run_in_child` sends ``(run_cell, cell)`` to a `CellProcess`, a fresh interpreter started with
`subprocess` (``python -c``, as the agent of `bench.harness.isolation` is: a Dask worker is usually a
daemonic process, which may not start `multiprocessing` children), and waits for the row. A cell
still running ``timeout`` seconds after it was sent has its process killed and gives
`bench.harness.runner.timeout_row`; a process that dies mid-cell gives a ``"failed"`` row.

One child serves one cell at a time and is kept for the next cell of the same process (and thread):
starting an interpreter and importing numpy, scipy, python-control and the registries costs 1-3 s,
and that start-up (`bench.harness.runner.warm_up`, at most ``startup_s`` seconds) is done before a
cell's clock starts. A child is discarded, and a new one started for the next cell, after a timeout
or when it died. A child exits when the process that started it goes away (its pipe closes, or its
parent pid changes while it is busy), so a killed Dask worker leaves no cell running behind it.

Messages are length-prefixed pickles (`bench.harness.channel.Channel`, trusted on both sides: both ends
are this module). The child receives the parent's ``sys.path`` first, so plugins and test modules
import there too, and writes the protocol on a duplicate of its standard output, whose file
descriptor 1 is pointed at standard error, so that what a method prints cannot corrupt it.

Waiting uses ``select`` on the pipe, so this module runs cells on POSIX systems (Linux, macOS).
"""

from __future__ import annotations

import atexit
import os
import select
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from bench.harness.channel import Channel
from bench.harness.child import ChildInterpreter
from bench.harness.runner import Cell, failed_row, format_error, timeout_row, warm_up

Row = dict[str, Any]

_ROOT = str(Path(__file__).resolve().parents[2])
_BOOT = f"import sys; sys.path.insert(0, {_ROOT!r}); from bench.harness.cell_process import main; main()"


class CellProcess(ChildInterpreter):
    """One child interpreter that runs cells, and the pipe to it.

    Parameters
    ----------
    startup_s : float
        Seconds the child may take to send ``"ready"`` (its imports done) before it is given up.
    """

    def __init__(self, startup_s: float) -> None:
        super().__init__(_BOOT, trusted=True)
        self.startup_s = startup_s
        self.started = time.monotonic()
        self.ready = False
        try:
            self.channel.send("hello", self.paths)
        except OSError:  # it died at once; `wait_ready` reports it
            pass

    def readable(self, deadline: float | None) -> bool:
        """Wait until the child has written something (or closed its end), or until ``deadline``
        (`time.monotonic`; None: no limit). True if there is something to read."""
        fd = self.process.stdout.fileno()  # type: ignore[union-attr]
        while True:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return False
            ready, _, _ = select.select([fd], [], [], remaining)
            if ready:
                return True

    def wait_ready(self) -> str | None:
        """Wait for the child's imports; None when it is ready, else why it cannot serve a cell."""
        if self.ready:
            return None
        if not self.readable(self.started + self.startup_s):
            return f"its process did not finish importing within {self.startup_s:g} s"
        try:
            message = self.channel.receive()
        except (EOFError, OSError):
            return f"its process exited (status {self.process.wait()}) while importing; see the worker's log"
        if message[0] != "ready":
            return f"its process sent {message[0]!r} instead of 'ready'"
        self.ready = True
        return None



_IDLE: list[CellProcess] = []
_LOCK = threading.Lock()


def _acquire(startup_s: float) -> CellProcess:
    with _LOCK:
        while _IDLE:
            child = _IDLE.pop()
            if child.alive():
                return child
            child.kill()
    return CellProcess(startup_s)


def _release(child: CellProcess) -> None:
    with _LOCK:
        _IDLE.append(child)


def shutdown() -> None:
    """Close every idle child of this process (also run at exit; a child whose parent dies without it
    exits on its own, its pipe closed)."""
    with _LOCK:
        children, _IDLE[:] = list(_IDLE), []
    for child in children:
        child.close()


atexit.register(shutdown)


def run_in_child(run_cell: Callable[[Cell], Row], cell: Cell, timeout: float | None, *,
                 startup_s: float, on_start: Callable[[], None] | None = None) -> Row:
    """Run ``run_cell(cell)`` in this process's child and return the row (never raises for the cell).

    Parameters
    ----------
    run_cell : callable
        A picklable top-level function (`bench.harness.runner.run_cell`); it crosses by reference.
    cell : Cell
    timeout : float or None
        Seconds from sending the cell (after the child's imports) to killing its process. None: no
        limit; the cell still runs in the child (one code path).
    startup_s : float
        Seconds a new child may take to import before the cell is sent (not counted in ``timeout``;
        the Dask executor passes `bench.harness.executors.STARTUP_S`).
    on_start : callable, optional
        Called once the cell has been sent to a ready child.

    Returns
    -------
    dict
        The cell's row; `bench.harness.runner.timeout_row` at the deadline; a ``"failed"`` row when
        the child could not start or died while running the cell.
    """
    child = _acquire(startup_s)
    reusable = False
    try:
        for fresh in (child.ready is False, True):  # an idle child that died since it was kept: start another
            problem = child.wait_ready()
            if problem is not None:
                return failed_row(cell, f"cell not run: {problem}")
            try:
                child.channel.send("cell", run_cell, cell)
                break
            except OSError:
                code = child.process.wait()
                if fresh:
                    return failed_row(cell, f"cell not run: its process exited (status {code}) before receiving it")
                child.kill()
                child = CellProcess(startup_s)
            except Exception as exc:  # noqa: BLE001 - it cannot be pickled; nothing was written
                reusable = True
                return failed_row(cell, f"cell not run: it cannot be sent to its process: {format_error(exc, 0)}")
        t0 = time.monotonic()
        if on_start is not None:
            on_start()
        if not child.readable(None if timeout is None else t0 + timeout):
            elapsed = time.monotonic() - t0
            child.kill()
            return timeout_row(cell, timeout, elapsed)
        try:
            kind, row = child.channel.receive()
        except (EOFError, OSError):
            code = child.process.wait()
            return failed_row(cell, f"the cell's process died (exit status {code}) while running this cell")
        reusable = kind in ("row", "unreadable")
        if kind == "row":
            return row
        if kind == "unreadable":
            return failed_row(cell, f"cell not run: its process could not read it: {row}")
        return failed_row(cell, f"the cell's process sent {kind!r} instead of a row")
    finally:
        if reusable:
            _release(child)
        else:
            child.kill()


# --------------------------------------------------------------------------- the child's side
def _watch_parent(parent: int) -> None:
    """Exit when the process that started this one has gone (even in the middle of a cell)."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(3)


def main() -> None:
    """Serve cells until the parent closes the pipe (the child's entry point)."""
    parent = os.getppid()
    protocol_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # prints (also from C libraries) go to standard error
    sys.stdout = sys.stderr
    protocol_in = os.fdopen(os.dup(0), "rb")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the worker's to handle
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    channel = Channel(protocol_in, protocol_out, trusted=True)
    try:
        _, paths = channel.receive()
    except EOFError:
        return
    sys.path[:] = list(dict.fromkeys([*paths, *sys.path]))
    warm_up()  # imports before the first cell's clock starts
    channel.send("ready")
    while True:
        try:
            _, run_cell, cell = channel.receive()
        except EOFError:
            return
        except Exception as exc:  # noqa: BLE001 - e.g. the function's module does not import here
            channel.send("unreadable", format_error(exc, frames=0))
            continue
        try:
            row = run_cell(cell)
        except BaseException as exc:  # noqa: BLE001 - report, keep serving
            row = failed_row(cell, f"cell process: {format_error(exc)}")
        try:
            channel.send("row", row)
        except OSError:
            return
        except Exception as exc:  # noqa: BLE001 - e.g. a row that cannot be pickled
            channel.send("row", failed_row(cell, f"cell process: the row cannot be sent back: {format_error(exc)}"))


if __name__ == "__main__":
    main()


__all__ = ["CellProcess", "run_in_child", "shutdown"]
