"""Where cells run: an executor takes cells and yields their rows as they finish.

Interface
---------
An executor is a small class registered in `EXECUTORS` under its ``name`` (the ``--executor``
choice of ``python -m bench run``)::

    class Executor:
        name: ClassVar[str]
        def __init__(self, *, jobs: int | None = None, timeout: float | None = None,
                     address: str | None = None) -> None: ...
        def run(self, cells: Sequence[Cell], run_cell: Callable[[Cell], dict], *,
                on_start: Callable[[Cell], None] | None = None) -> Iterator[dict]: ...

``run`` yields one row (a dict in the `bench.harness.store` format, with ``cell_id``) per cell, in any
order, as soon as each finishes. ``run_cell`` is `bench.harness.runner.run_cell`, a picklable top-level
function, so an executor only has to ship ``(run_cell, cell)`` somewhere and bring the row back;
it never writes the store (the parent does). A cell stopped by the per-cell ``timeout`` must
still yield a row: `bench.harness.runner.timeout_row`. ``on_start``, when given, is called in the
thread iterating ``run`` with a cell when the executor knows that cell has started running (the
progress line shows the current cells); an executor that cannot know does not call it. ``run`` must
clean up its workers when the generator is closed early (``close()`` is called on Ctrl-C).

A new executor is a subclass plus ``@register``; ``address`` is passed through from ``--address``.

Built-ins
---------
``local`` (default)
    ``jobs`` persistent worker processes (spawned once, so modules are imported once per
    worker); a cell running past ``timeout`` seconds has its worker killed and replaced, and
    yields a ``"timeout"`` row. A worker that dies yields a ``"failed"`` row and is replaced.
    BLAS libraries are limited to one thread per worker (unless the user set
    ``OMP_NUM_THREADS`` etc.) so that ``jobs`` workers do not oversubscribe the cores.
``serial``
    In this process, one cell after another (debugging, tests); ``timeout`` (counted after a
    one-time import warm-up, as for ``local``) is enforced with
    ``SIGALRM`` where available, which interrupts Python code but not a long call inside a C
    extension.
``dask``
    One task per cell on an existing Dask distributed cluster (``address``). On the worker the
    cell runs in a child interpreter of the worker process (`bench.harness.cell_process`, kept for
    the next cell), killed at ``timeout`` for a ``"timeout"`` row; a cell whose worker dies is run
    again by the scheduler, or yields a ``"failed"`` row naming the lost worker (`DaskExecutor`).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import signal
import threading
import time
import uuid
from collections import deque
from multiprocessing.connection import wait
from typing import Any, Callable, ClassVar, Iterator, Sequence

from bench.harness.cell_process import run_in_child
from bench.harness.runner import (
    Cell,
    CellTimeout,
    failed_row,
    format_error,
    timeout_row,
    warm_up,
)
from bench.kernel.errors import InvalidDataError, UnknownNameError

Row = dict[str, Any]
RunCell = Callable[[Cell], Row]
OnStart = Callable[[Cell], None]


class Executor:
    """Base class; see the module docstring for the contract."""

    name: ClassVar[str] = ""

    def __init__(self, *, jobs: int | None = None, timeout: float | None = None, address: str | None = None) -> None:
        if jobs is not None and jobs < 1:
            raise InvalidDataError("--jobs", f"must be >= 1, got {jobs}")
        if timeout is not None and not timeout > 0:
            raise InvalidDataError("--timeout", f"must be > 0 seconds (or omitted), got {timeout}")
        self.jobs = jobs or os.cpu_count() or 1
        self.timeout = timeout
        self.address = address

    def run(self, cells: Sequence[Cell], run_cell: RunCell, *, on_start: OnStart | None = None) -> Iterator[Row]:
        """Yield the row of every cell as it finishes (``on_start(cell)`` as each starts, where known)."""
        raise NotImplementedError

    def describe(self) -> str:
        """One line for logs."""
        return f"{self.name} executor"


EXECUTORS: dict[str, type[Executor]] = {}


def register(cls: type[Executor]) -> type[Executor]:
    """Class decorator adding an executor to `EXECUTORS` (and so to ``--executor``)."""
    if not cls.name:
        raise TypeError(f"{cls.__name__} has no name")
    EXECUTORS[cls.name] = cls
    return cls


def make_executor(name: str, **options: Any) -> Executor:
    """Build the executor called ``name`` with ``jobs``/``timeout``/``address`` options."""
    if name not in EXECUTORS:
        raise UnknownNameError("executor", name, list(EXECUTORS))
    return EXECUTORS[name](**options)


# --------------------------------------------------------------------------- serial
@contextlib.contextmanager
def _alarm(seconds: float | None) -> Iterator[None]:
    usable = (seconds is not None and hasattr(signal, "setitimer")
              and threading.current_thread() is threading.main_thread())
    if not usable:
        yield
        return

    def _raise(signum: int, frame: Any) -> None:
        raise CellTimeout()

    previous = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, float(seconds))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


@register
class SerialExecutor(Executor):
    """Run cells one after another in this process (see the module docstring)."""

    name: ClassVar[str] = "serial"

    def run(self, cells: Sequence[Cell], run_cell: RunCell, *, on_start: OnStart | None = None) -> Iterator[Row]:
        if cells and self.timeout is not None:
            warm_up()
        for cell in cells:
            if on_start is not None:
                on_start(cell)
            t0 = time.monotonic()
            try:
                with _alarm(self.timeout):
                    row = run_cell(cell)
            except CellTimeout:
                row = timeout_row(cell, self.timeout, time.monotonic() - t0)
            yield row

    def describe(self) -> str:
        return "serial executor (in-process)"


# --------------------------------------------------------------------------- local processes
_BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
              "NUMEXPR_NUM_THREADS")


@contextlib.contextmanager
def _single_thread_blas(enabled: bool) -> Iterator[None]:
    """Set unset BLAS thread variables to 1 while workers are spawned (they inherit os.environ)."""
    added = [v for v in _BLAS_VARS if enabled and v not in os.environ]
    for v in added:
        os.environ[v] = "1"
    try:
        yield
    finally:
        for v in added:
            os.environ.pop(v, None)


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(0.5)
        if os.getppid() != parent_pid:  # the parent died (e.g. kill -9): do not linger
            os._exit(1)


def _worker_main(conn: Any, run_cell: RunCell, parent_pid: int) -> None:
    """A persistent worker: receive cells until ``None`` or EOF, send back rows."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()

    warm_up()  # import once per worker, before the clock of the first cell starts
    conn.send(("ready", None))
    while True:
        try:
            cell = conn.recv()
        except (EOFError, OSError):
            return
        if cell is None:
            return
        try:
            row = run_cell(cell)
        except BaseException as exc:  # noqa: BLE001 - report, keep serving
            row = failed_row(cell, f"worker: {format_error(exc)}")
        try:
            conn.send(("row", row))
        except (BrokenPipeError, OSError):
            return


#: Extra seconds a fresh worker may take to import before its first cell's clock starts.
STARTUP_S = 120.0


class _Worker:
    def __init__(self, ctx: Any, run_cell: RunCell) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_worker_main, args=(child, run_cell, os.getpid()), daemon=True,
                                   name="lqgbench-worker")
        self.process.start()
        child.close()
        self.cell: Cell | None = None
        self.ready = False
        self.started = time.monotonic()

    def assign(self, cell: Cell) -> None:
        self.conn.send(cell)
        self.cell = cell
        if self.ready:
            self.started = time.monotonic()

    def deadline(self, timeout: float) -> float:
        """When the current cell times out (a worker still importing gets ``STARTUP_S`` more)."""
        return self.started + timeout + (0.0 if self.ready else STARTUP_S)

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()

    def stop(self) -> None:
        if self.cell is None and self.process.is_alive():
            with contextlib.suppress(OSError):
                self.conn.send(None)
            self.process.join(2)
        self.kill()


@register
class LocalExecutor(Executor):
    """Persistent worker processes on this machine, with a per-cell timeout (see the module docstring)."""

    name: ClassVar[str] = "local"

    def run(self, cells: Sequence[Cell], run_cell: RunCell, *, on_start: OnStart | None = None) -> Iterator[Row]:
        pending = deque(cells)
        if not pending:
            return
        ctx = mp.get_context("spawn")
        n = min(self.jobs, len(pending))

        def start() -> _Worker:
            with _single_thread_blas(self.jobs > 1):
                return _Worker(ctx, run_cell)

        slots: list[_Worker | None] = [None] * n  # a slot is (re)filled only when a cell needs it
        try:
            while True:
                for i, w in enumerate(slots):
                    if pending and (w is None or w.cell is None):
                        if w is None:
                            w = slots[i] = start()
                        w.assign(pending.popleft())
                        if w.ready and on_start is not None:
                            on_start(w.cell)
                busy = [w for w in slots if w is not None and w.cell is not None]
                if not busy:
                    return
                wait_s = None
                if self.timeout is not None:
                    wait_s = max(0.0, min(w.deadline(self.timeout) for w in busy) - time.monotonic())
                ready = set(wait([w.conn for w in busy], wait_s))
                now = time.monotonic()
                for i, w in enumerate(slots):
                    if w is None or w.cell is None:
                        continue
                    cell = w.cell
                    if w.conn in ready:
                        try:
                            kind, row = w.conn.recv()
                        except (EOFError, OSError):
                            w.process.join(1)
                            row = failed_row(cell, f"worker process died (exit code {w.process.exitcode}) "
                                                   f"while running this cell")
                            w.kill()
                            slots[i] = None
                        else:
                            if kind == "ready":  # imports done: the cell's clock starts now
                                w.ready, w.started = True, now
                                if on_start is not None:
                                    on_start(cell)
                                continue
                            w.cell = None
                        yield row
                    elif self.timeout is not None and now >= w.deadline(self.timeout):
                        w.kill()
                        slots[i] = None
                        yield timeout_row(cell, self.timeout, now - w.started)
        finally:
            for w in slots:
                if w is not None:
                    w.stop()

    def describe(self) -> str:
        return f"local executor ({self.jobs} worker processes)"


# --------------------------------------------------------------------------- dask
#: Topic prefix of the events a Dask task logs when its cell starts (one topic per run).
_START_TOPIC = "lqgbench-cell-started"


def _dask_task(run_cell: RunCell, cell: Cell, timeout: float | None, topic: str | None) -> Row:
    """What a Dask worker runs for one cell: the cell in the worker process's child
    (`bench.harness.cell_process`), killed at ``timeout``; ``topic``: where to log the cell's start."""

    def started() -> None:
        with contextlib.suppress(Exception):  # no worker (a test calling this directly): no event
            from distributed import get_worker

            get_worker().log_event(topic, cell.id)

    return run_in_child(run_cell, cell, timeout, startup_s=STARTUP_S, on_start=started if topic else None)


def _lost_worker_row(cell: Cell, exc: BaseException) -> Row:
    """The failed row of a cell the scheduler gave up because its workers died (``distributed.KilledWorker``)."""
    worker = getattr(getattr(exc, "last_worker", None), "address", "unknown")
    allowed = getattr(exc, "allowed_failures", None)
    tries = f" after {allowed + 1} attempt{'s' if allowed else ''}" if isinstance(allowed, int) else ""
    return failed_row(cell, f"lost Dask worker {worker}: it died while running this cell, and the scheduler gave "
                            f"the cell up{tries} (KilledWorker; distributed.scheduler.allowed-failures)")


@register
class DaskExecutor(Executor):
    """Cells on an existing Dask distributed cluster (``--executor dask --address tcp://HOST:PORT``).

    Each cell is one task (``client.submit(..., pure=False)``); rows come back to this process as
    tasks finish and the parent writes the store, so resume works exactly as with ``local``. Workers
    must import this repository's packages (start ``dask worker`` from the repository root or with it
    on ``PYTHONPATH``; docs/cluster.md).

    On the worker, the task runs the cell in a child interpreter of the worker process
    (`bench.harness.cell_process`: one per worker thread, started once, its imports not counted in
    the cell's time), which is killed at ``timeout`` and gives a ``"timeout"`` row; the next cell
    gets a new child. Without a timeout the cell still runs in the child. A worker that dies
    mid-cell (its child exits with it) makes the scheduler run the task again elsewhere, up to
    ``distributed.scheduler.allowed-failures`` times; the row is then the rerun's, and past that
    limit a ``"failed"`` row naming the lost worker. Exactly one row is yielded per cell.

    ``on_start`` is called (in this thread) when a task reports from its worker that its cell
    started, once per cell; it may come after other cells' rows, never after the cell's own.
    Closing the generator early (Ctrl-C) cancels the tasks not yet finished and closes the client;
    the cluster keeps running (a cell already running goes on until it ends or times out).
    """

    name: ClassVar[str] = "dask"

    def run(self, cells: Sequence[Cell], run_cell: RunCell, *, on_start: OnStart | None = None) -> Iterator[Row]:
        if not self.address:
            raise InvalidDataError("--address", "the dask executor needs the scheduler address, e.g. "
                                                "--address tcp://127.0.0.1:8786")
        if not cells:
            return
        from distributed import Client, KilledWorker

        client = Client(self.address, timeout="30s")
        events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        topic = f"{_START_TOPIC}-{uuid.uuid4().hex}" if on_start is not None else None
        futures: dict[Any, tuple[Any, Cell]] = {}  # by task key, until its row is yielded
        try:
            if topic is not None:
                client.subscribe_topic(topic, lambda event: events.put(("started", event[1])))
            for cell in cells:
                future = client.submit(_dask_task, run_cell, cell, self.timeout, topic, pure=False)
                futures[future.key] = (future, cell)
                future.add_done_callback(lambda f: events.put(("done", f.key)))
            running = {cell.id: cell for cell in cells}  # cells whose row is not yielded yet
            started: set[str] = set()
            while futures:
                try:
                    kind, key = events.get(timeout=1.0)  # a timeout, so that Ctrl-C is seen promptly
                except queue.Empty:
                    continue
                if kind == "started":
                    if on_start is not None and key in running and key not in started:
                        started.add(key)
                        on_start(running[key])
                    continue
                if key not in futures:
                    continue
                future, cell = futures.pop(key)
                try:
                    row = future.result()
                except KilledWorker as exc:
                    row = _lost_worker_row(cell, exc)
                except Exception as exc:  # noqa: BLE001 - a task's failure becomes its row
                    row = failed_row(cell, f"dask task failed: {type(exc).__name__}: {exc}")
                running.pop(cell.id, None)
                yield row
        finally:
            if futures:
                client.cancel([future for future, _ in futures.values()])
            if topic is not None:
                with contextlib.suppress(Exception):
                    client.unsubscribe_topic(topic)
            client.close()

    def describe(self) -> str:
        limit = f"; --timeout {self.timeout:g} s per cell on the workers" if self.timeout is not None else ""
        return f"dask executor (scheduler {self.address}{limit})"
