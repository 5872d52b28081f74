"""Dask executor: the cost of running each cell in a child of the worker, the time from a cell's deadline to
its timeout row, and what a run gives when a worker is killed mid-cell.

Starts ``distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True)`` on 127.0.0.1 (one
BLAS thread per worker) and, on it:

overhead
    ``--cells`` quick Doyle cells (``ltr``, ``q`` in 0..9, both forms: 20 cells) run by
    ``client.submit(run_cell, cell)`` in the worker process itself (the executor's former path, the
    baseline) and by `DaskExecutor` (each cell in the worker's child process, ``--timeout 60``); the
    runs alternate ``--repeats`` times after one warm-up run of each. Prints the wall time of each
    and the difference per cell (the difference x workers / cells), and checks the costs are equal.
timeout
    ``2 x workers`` cells that never end (`hang_cell`) with ``--timeout T`` (default 2 s): for each, the
    time from its start (the worker's event reaching this process) to its timeout row, less ``T``; then
    one quick cell per worker (whose child has to be started again).
killed
    ``8`` cells that sleep ``--delay`` seconds before running (`slow_cell`, ``lqg``) on 2 workers; one
    worker is sent SIGKILL 0.5 s after the first row arrives. Once with the scheduler's default
    ``allowed-failures`` (3) and once with 0: rows, statuses, duplicates, wall time, and when the
    Nanny's new worker joined.

Run: ``python benchmarks/dask_faults.py [--cells 20] [--repeats 10] [--timeout 2] [--delay 2] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from bench.harness import runner
from bench.harness.executors import DaskExecutor
from bench.harness.suites import SuiteEntry

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def hang_cell(cell: runner.Cell) -> dict[str, Any]:
    """A cell that never ends (stopped only by the timeout)."""
    time.sleep(3600)
    return runner.run_cell(cell)


def slow_cell(cell: runner.Cell) -> dict[str, Any]:
    """``run_cell`` after sleeping ``--delay`` seconds (passed to the workers as ``LQGBENCH_BENCH_DELAY``)."""
    time.sleep(float(os.environ.get("LQGBENCH_BENCH_DELAY", "2")))
    return runner.run_cell(cell)


def _direct(address: str, cells: list[runner.Cell]) -> list[dict[str, Any]]:
    """The executor's former path: ``run_cell`` in the worker process, no timeout."""
    from distributed import Client, as_completed

    with Client(address, timeout="30s") as client:
        futures = [client.submit(runner.run_cell, cell, pure=False) for cell in cells]
        return [f.result() for f in as_completed(futures)]


def _executor(address: str, cells: list[runner.Cell], timeout: float | None) -> list[dict[str, Any]]:
    return list(DaskExecutor(address=address, timeout=timeout).run(cells, runner.run_cell))


def overhead(address: str, n_cells: int, repeats: int) -> dict[str, Any]:
    cells = runner.plan([SuiteEntry(seeds=(0,))], problems=["doyle"], methods=["ltr"],
                        params={"q": [str(q) for q in range(10)], "form": ["delayed", "current"]})[:n_cells]
    _direct(address, cells)
    _executor(address, cells, 60.0)  # warm-up: imports in the workers, one child each
    times: dict[str, list[float]] = {"worker process": [], "child process": []}
    same = True
    for _ in range(repeats):
        for name, fn in (("worker process", lambda: _direct(address, cells)),
                         ("child process", lambda: _executor(address, cells, 60.0))):
            t0 = time.perf_counter()
            rows = fn()
            times[name].append(time.perf_counter() - t0)
            costs = {r["cell_id"]: r["cost"] for r in rows}
            if name == "worker process":
                reference = costs
            else:
                same = same and costs == reference
    best = {k: min(v) for k, v in times.items()}
    median = {k: statistics.median(v) for k, v in times.items()}
    return {"cells": len(cells), "times_s": times, "best_s": best, "median_s": median, "same_costs": same,
            "per_cell_s": (best["child process"] - best["worker process"]) * 2 / len(cells),
            "per_cell_median_s": (median["child process"] - median["worker process"]) * 2 / len(cells)}


def timeout_latency(address: str, timeout: float, workers: int) -> dict[str, Any]:
    cells = [runner.Cell("doyle", "lqg", {}, seed) for seed in range(2 * workers)]
    starts: dict[str, float] = {}
    late, kill = [], []
    t0 = time.perf_counter()
    for row in DaskExecutor(address=address, timeout=timeout).run(
            cells, hang_cell, on_start=lambda c: starts.setdefault(c.id, time.perf_counter())):
        assert row["status"] == "timeout", row
        late.append(time.perf_counter() - starts[row["cell_id"]] - timeout)
        kill.append(row["synthesis_time"] - timeout)
    wall = time.perf_counter() - t0
    t1 = time.perf_counter()
    quick = _executor(address, [runner.Cell("doyle", "lqg", {}, 100 + i) for i in range(workers)], 60.0)
    return {"timeout_s": timeout, "cells": len(cells), "wall_s": wall,
            "start_to_row_minus_timeout_s": {"median": statistics.median(late), "max": max(late)},
            "worker_elapsed_minus_timeout_s": {"median": statistics.median(kill), "max": max(kill)},
            "next_cells_after_timeout_s": time.perf_counter() - t1, "next_ok": all(r["status"] == "ok" for r in quick)}


def killed(cluster: Any, delay: float, allowed_failures: int) -> dict[str, Any]:
    from distributed import Client

    address = cluster.scheduler_address
    cells = [runner.Cell("doyle", "lqg", {}, seed) for seed in range(8)]
    scheduler = cluster.scheduler
    default, scheduler.allowed_failures = scheduler.allowed_failures, allowed_failures
    rows: list[dict[str, Any]] = []
    killed_at = 0.0
    try:
        with Client(address, timeout="30s") as client:
            victim_address, victim = sorted(client.run(os.getpid).items())[0]
            t0 = time.perf_counter()
            for row in DaskExecutor(address=address, timeout=60).run(cells, slow_cell):
                rows.append({**row, "arrived": time.perf_counter() - t0})
                if len(rows) == 1:
                    time.sleep(0.5)
                    os.kill(victim, signal.SIGKILL)
                    killed_at = time.perf_counter() - t0
            wall = time.perf_counter() - t0
            client.wait_for_workers(2, timeout=300)
            back = time.perf_counter() - t0 - killed_at
    finally:
        scheduler.allowed_failures = default
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    return {"allowed_failures": allowed_failures, "cells": len(cells), "rows": len(rows),
            "unique_cells": len({r["cell_id"] for r in rows}), "statuses": statuses, "wall_s": wall,
            "killed_at_s": killed_at, "worker_back_after_s": back, "victim": victim_address,
            "errors": sorted({r["error"] for r in rows if r["status"] != "ok"})}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--timeout", type=float, default=2.0)
    ap.add_argument("--delay", type=float, default=2.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import dask_faults as me  # this file by its module name, so that workers unpickle its cell functions
    import distributed

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")])
    os.environ["LQGBENCH_BENCH_DELAY"] = str(args.delay)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=50) as cluster:
        address = cluster.scheduler_address
        result = {"overhead": me.overhead(address, args.cells, args.repeats),
                  "timeout": me.timeout_latency(address, args.timeout, 2),
                  "killed": [me.killed(cluster, args.delay, n) for n in (3, 0)]}
    if args.json:
        print(json.dumps(result, indent=2))
        return result
    o, t = result["overhead"], result["timeout"]
    print(f"overhead: {o['cells']} ltr cells on 2 workers, {len(o['times_s']['child process'])} runs each: best "
          f"{o['best_s']['worker process']:.2f} s in the worker process, {o['best_s']['child process']:.2f} s in its "
          f"child ({o['per_cell_s'] * 1e3:+.0f} ms per cell); median {o['median_s']['worker process']:.2f} s vs "
          f"{o['median_s']['child process']:.2f} s ({o['per_cell_median_s'] * 1e3:+.0f} ms per cell); "
          f"same costs: {o['same_costs']}")
    print(f"  all runs: {json.dumps({k: [round(x, 2) for x in v] for k, v in o['times_s'].items()})}")
    print(f"timeout {t['timeout_s']:g} s, {t['cells']} hanging cells: start to row "
          f"+{t['start_to_row_minus_timeout_s']['median']:.3f} s median, +{t['start_to_row_minus_timeout_s']['max']:.3f} "
          f"s max past the deadline (on the worker: +{t['worker_elapsed_minus_timeout_s']['max']:.3f} s); "
          f"next cell per worker (new child): {t['next_cells_after_timeout_s']:.2f} s, ok: {t['next_ok']}")
    for k in result["killed"]:
        print(f"killed worker (allowed-failures {k['allowed_failures']}): {k['rows']} rows for {k['cells']} cells "
              f"({k['unique_cells']} distinct), {k['statuses']}, wall {k['wall_s']:.1f} s, worker killed at "
              f"{k['killed_at_s']:.1f} s, back after {k['worker_back_after_s']:.1f} s")
        for e in k["errors"]:
            print(f"    {e}")
    return result


if __name__ == "__main__":
    sys.exit(main() and 0)
