"""Isolation overhead: wall time of a suite with model-free cells run in their own processes, against the
same cells run in the harness's process.

Both runs plan the same cells (``--suite``, default ``paper-doyle``: 100 ``rl-search`` cells and one LQG
cell), run them with the same executor (``local``, ``--jobs`` workers) into a fresh store each, and
time the whole run. The isolated run is the harness's default (`bench.harness.runner.run_cell`); the
baseline passes ``isolate=False``, which hands the method the environment in the worker itself. The
script checks that both runs stored the same controllers and costs, and prints both wall times, the
ratio, and the number of oracle calls that crossed the pipe. The runs alternate (``--repeats``), so a
slow moment of the machine does not fall on one side only.

Per call (``--calls N``, default 2000, before the suite): a model-free method (`CallTimer`) times ``N``
exact-cost-and-gradient calls for a batch of ten Doyle policies (the seed's theta_LQG), once in this
process and once isolated; the difference is the round trip through the pipe.

Run: ``python benchmarks/isolation_overhead.py [--suite paper-doyle] [--jobs 2] [--repeats 1] [--calls N]
[--json]`` (``--repeats 0``: the per-call figures only)
"""

from __future__ import annotations

import argparse
import functools
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import methods
from bench.harness import runner, suites
from bench.harness.executors import make_executor
from bench.harness.store import Store
from bench.toolkit.method import ModelFreeMethod, Synthesis
from bench.toolkit.parameters import Param
from bench.toolkit.policies import make

THETA_LQG = (-0.1095, -0.0491, -21.02, 23.21)


class CallTimer(ModelFreeMethod):
    """Times ``calls`` batched oracle calls (ten policies each) after one warm-up call."""

    name = "t-call-timer"
    stochastic = False
    parameters = {"calls": Param(2000, "timed policy_cost calls", low=1)}

    def synthesize(self, env: Any, params: Any, seed: int) -> Synthesis:
        par = make("companion", 2)
        batch = np.tile(THETA_LQG, (10, 1))
        env.policy_cost(par, batch)
        t0 = time.perf_counter()
        for _ in range(params["calls"]):
            env.policy_cost(par, batch)
        per_call = (time.perf_counter() - t0) / params["calls"]
        return Synthesis(par.controller(THETA_LQG, env.spec.dt), info={"per_call_s": per_call})


def per_call(calls: int) -> dict[str, float]:
    """Seconds per oracle call, in this process and isolated (`CallTimer` on Doyle)."""
    import isolation_overhead  # this file as a module, so that the isolated process can import CallTimer

    registry = methods.registry()
    registry.names()
    registry._entries[CallTimer.name] = isolation_overhead.CallTimer()
    registry._sources[CallTimer.name] = "plugin benchmarks/isolation_overhead.py"
    cell = runner.Cell("doyle", CallTimer.name, {"calls": calls}, 0)
    return {label: runner.run_cell(cell, isolate=isolate)["info"]["per_call_s"]
            for label, isolate in (("in-process", False), ("isolated", True))}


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
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    call = per_call(args.calls)
    if args.repeats < 1:  # the per-call figures only
        print(json.dumps({"per_call_s": call}, indent=2) if args.json else
              f"policy_cost, 10 Doyle policies: {call['in-process'] * 1e3:.3f} ms in this process, "
              f"{call['isolated'] * 1e3:.3f} ms isolated")
        return {"per_call_s": call}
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
              "overhead": best["isolated"] / best["in-process"] - 1.0, "oracle_calls": calls, "same_rows": same,
              "per_call_s": call}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"one policy_cost call (10 Doyle policies), {args.calls} calls: {call['in-process'] * 1e3:.3f} ms in "
              f"this process, {call['isolated'] * 1e3:.3f} ms isolated (+{(call['isolated'] - call['in-process']) * 1e3:.3f}"
              f" ms per round trip)")
        print(f"{args.suite}: {len(cells)} cells, {args.jobs} workers, best of {args.repeats}")
        print(f"  in-process  {best['in-process']:8.1f} s")
        print(f"  isolated    {best['isolated']:8.1f} s   ({result['overhead']:+.1%}; {calls} oracle calls "
              f"crossed the pipe)")
        print(f"  same controllers and costs: {same}")
    return result


if __name__ == "__main__":
    main()
