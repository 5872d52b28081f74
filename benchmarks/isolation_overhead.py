"""Isolation overhead: wall time of a suite with model-free cells run in their own processes, against the
same cells run in the harness's process.

Both runs plan the same cells (``--suite``, default ``paper-doyle``: 100 ``rl-search`` cells and one LQG
cell), run them with the same executor (``local``, ``--jobs`` workers) into a fresh store each, and
time the whole run. The isolated run is the harness's default (`bench.harness.runner.run_cell`); the
baseline passes ``isolate=False``, which hands the method the environment in the worker itself. The
script checks that both runs stored the same controllers and costs, and prints both wall times, the
ratio, and the number of oracle calls that crossed the pipe. The runs alternate (``--repeats``), so a
slow moment of the machine does not fall on one side only.

Run: ``python benchmarks/isolation_overhead.py [--suite paper-doyle] [--jobs 2] [--repeats 1] [--json]``
"""

from __future__ import annotations

import argparse
import functools
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.harness import runner, suites
from bench.harness.executors import make_executor
from bench.harness.store import Store


def _timed_run(cells: list[runner.Cell], jobs: int, isolate: bool, db: Path) -> tuple[float, list[dict[str, Any]]]:
    cell_fn = runner.run_cell if isolate else functools.partial(runner.run_cell, isolate=False)
    with Store(db) as store:
        t0 = time.perf_counter()
        runner.run(cells, store, make_executor("local", jobs=jobs, timeout=None), cell_fn=cell_fn)
        wall = time.perf_counter() - t0
        rows = store.rows()
    return wall, rows


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="paper-doyle")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    cells = runner.plan(suites.get(args.suite).entries, suite=args.suite)
    walls: dict[str, list[float]] = {"in-process": [], "isolated": []}
    stored: dict[str, list[dict[str, Any]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            for label, isolate in (("in-process", False), ("isolated", True)):
                wall, rows = _timed_run(cells, args.jobs, isolate, Path(tmp) / f"{label}-{k}.sqlite")
                walls[label].append(wall)
                stored[label] = rows
    key = {label: {r["cell_id"]: (r["status"], r["cost"], str(r["controller"])) for r in rows}
           for label, rows in stored.items()}
    same = key["in-process"] == key["isolated"]
    calls = sum(r.get("oracle_calls") or 0 for r in stored["isolated"])
    best = {label: min(values) for label, values in walls.items()}
    result = {"suite": args.suite, "cells": len(cells), "jobs": args.jobs, "walls_s": walls,
              "in_process_s": best["in-process"], "isolated_s": best["isolated"],
              "overhead": best["isolated"] / best["in-process"] - 1.0, "oracle_calls": calls, "same_rows": same}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{args.suite}: {len(cells)} cells, {args.jobs} workers, best of {args.repeats}")
        print(f"  in-process  {best['in-process']:8.1f} s")
        print(f"  isolated    {best['isolated']:8.1f} s   ({result['overhead']:+.1%}; {calls} oracle calls "
              f"crossed the pipe)")
        print(f"  same controllers and costs: {same}")
    return result


if __name__ == "__main__":
    main()
