"""The command line: ``python -m bench {run,list,show,report,export} [--db PATH] ...``.

Examples
--------
::

    python -m bench list
    python -m bench run                                   # the quick suite
    python -m bench run --problems doyle --methods lqg,rl-search --seeds 0-4 --param b=0,0.2
    python -m bench run --suite paper-doyle --jobs 2
    python -m bench show --problems doyle
    python -m bench report                                # lqgbench-report/results.md + figures/
    python -m bench export --format jsonl --out results.jsonl

Exit status: 0 on success (failed cells are results, not errors), 2 for a usage error
(unknown name, bad value: the message names the option), 130 when interrupted (finished cells
are kept; rerunning the same command resumes).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Sequence

import methods
import problems
from bench.harness import runner, suites
from bench.harness.executors import EXECUTORS, make_executor
from bench.harness.progress import Progress
from bench.harness.store import DEFAULT_PATH, Store
from bench.kernel.errors import InvalidDataError, LqgBenchError
from bench.report.document import write_report
from bench.report.export import export
from bench.report.tables import show

DEFAULT_TIMEOUT_S = 1800.0
#: Where ``report`` writes by default: a folder of the user's, never the repository's docs/.
DEFAULT_REPORT = "lqgbench-report/results.md"
#: Options that do not change any result, left out of the recorded ``command``.
_NOT_RECORDED = {"--db": 1, "--jobs": 1, "--executor": 1, "--address": 1, "--quiet": 0, "--force": 0,
                 "--retry-failed": 0}


def recorded_command(argv: Sequence[str]) -> str:
    """The ``python -m bench ...`` line stored with each row (without options that do not affect results).

    Examples
    --------
    >>> recorded_command(["run", "--db", "x.sqlite", "--suite", "paper", "--jobs=4"])
    'python -m bench run --suite paper'
    """
    kept: list[str] = []
    skip = 0
    for arg in argv:
        if skip:
            skip -= 1
            continue
        name = arg.split("=", 1)[0]
        if name in _NOT_RECORDED:
            skip = 0 if "=" in arg else _NOT_RECORDED[name]
            continue
        kept.append(arg)
    return "python -m bench " + shlex.join(kept)


# --------------------------------------------------------------------------- verbs
def _store(args: argparse.Namespace) -> "Store":  # noqa: F821

    return Store(args.db)


def cmd_run(args: argparse.Namespace, argv: Sequence[str]) -> int:
    suite = suites.get(args.suite)
    overrides: dict[str, list[str]] = {}
    for text in args.param or ():
        name, values = runner.parse_param(text)
        overrides.setdefault(name, []).extend(values)
    problems = runner.parse_names(args.problems)
    methods = runner.parse_names(args.methods)
    seeds = runner.parse_seeds(args.seeds) if args.seeds is not None else None
    cells = runner.plan(suite.entries, problems=problems, methods=methods, seeds=seeds, params=overrides,
                        suite=suite.name)
    if not cells:
        raise InvalidDataError("run", f"suite {suite.name!r} with these filters selects no cells")
    timeout = None if args.timeout == 0 else args.timeout
    executor_name = args.executor or ("serial" if args.jobs == 1 else "local")
    executor = make_executor(executor_name, jobs=args.jobs, timeout=timeout, address=args.address)
    with _store(args) as store:
        todo = runner.select(cells, store, force=args.force, retry_failed=args.retry_failed)
        progress = Progress(len(todo), enabled=not args.quiet)
        if not args.quiet:
            print(f"{len(cells)} cells selected, {len(cells) - len(todo)} already stored, {len(todo)} to run "
                  f"({executor.describe()}); results in {store.path}", file=sys.stderr)
        try:
            result = runner.run(cells, store, executor, force=args.force, retry_failed=args.retry_failed,
                                command=recorded_command(argv), on_row=progress.update)
        except KeyboardInterrupt:
            progress.close()
            print(f"\ninterrupted: {progress.done} cells of this run stored in {store.path}; "
                  f"rerun the same command to resume", file=sys.stderr)
            return 130
        progress.close()
        rows = store.rows(cell_ids=[c.id for c in cells])
    counts = ", ".join(f"{n} {s}" for s, n in sorted(result.counts.items())) or "nothing new"
    if not args.quiet:
        print(f"ran {result.ran} cells ({counts}); {result.already_stored} were already stored", file=sys.stderr)
    print(show(rows))
    return 0


def cmd_list(args: argparse.Namespace, argv: Sequence[str]) -> int:
    out = ["Problems (states/inputs/outputs):"]
    for name in problems.names():
        p = problems.get(name)
        out.append(f"  {name:<18} {p.n_states}/{p.n_inputs}/{p.n_outputs}  {p.title}  "
                   f"[{problems.registry().source(name)}]")
    out.append("")
    out.append("Methods:")
    for name in methods.names():
        m = methods.get(name)
        kind = "stochastic" if m.stochastic else "deterministic"
        out.append(f"  {name:<18} {m.access}, {kind}  {m.summary}  [{methods.registry().source(name)}]")
        declared = m.params()
        grid = ", ".join(f"{k} in {list(v)!r}" for k, v in m.grid.items()) or "(defaults only)"
        out.extend(f"      {p.describe(k)}" for k, p in declared.items())
        if not declared:
            out.append("      parameters: (none)")
        out.append(f"      grid: {grid}")
    broken = [("problem", b) for b in problems.broken()] + [("method", b) for b in methods.broken()]
    out.append("")
    out.append("Broken plugins:" if broken else "Broken plugins: none")
    for kind, b in broken:
        out.append(f"  BROKEN {kind} {b.name}  from {b.source}: {b.error}")
    out.append("")
    out.append("Suites:")
    for name in suites.names():
        out.append(f"  {name:<18} {suites.get(name).description}")
    out.append("")
    out.append(f"Executors: {', '.join(EXECUTORS)}")
    if Path(args.db).is_file():
        with _store(args) as store:
            out.append(f"Results: {store.count()} rows in {args.db}")
    print("\n".join(out))
    return 0


def cmd_show(args: argparse.Namespace, argv: Sequence[str]) -> int:
    _require_db(args)
    with _store(args) as store:
        rows = store.rows(problem=runner.parse_names(args.problems), method=runner.parse_names(args.methods))
    print(show(rows))
    return 0


def cmd_report(args: argparse.Namespace, argv: Sequence[str]) -> int:
    _require_db(args)
    with _store(args) as store:
        rows = store.rows()
    out = write_report(rows, args.out, args.figures)
    print(f"wrote {out} ({len(rows)} rows)", file=sys.stderr)
    return 0


def cmd_export(args: argparse.Namespace, argv: Sequence[str]) -> int:
    _require_db(args)
    with _store(args) as store:
        rows = store.rows(problem=runner.parse_names(args.problems), method=runner.parse_names(args.methods))
    if args.out in (None, "-"):
        export(rows, args.format, sys.stdout)
    else:
        with open(args.out, "w", encoding="utf-8", newline="") as fh:
            n = export(rows, args.format, fh)
        print(f"wrote {n} rows to {args.out}", file=sys.stderr)
    return 0


def _require_db(args: argparse.Namespace) -> None:
    if not Path(args.db).is_file():
        raise InvalidDataError("--db", f"no results file {args.db!r} (run `python -m bench run --db {args.db}` first)")


# --------------------------------------------------------------------------- parser
def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 (0 = no timeout), got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``python -m bench``."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", default=DEFAULT_PATH, metavar="PATH",
                        help=f"results database (SQLite; default ./{DEFAULT_PATH})")
    filters = argparse.ArgumentParser(add_help=False)
    filters.add_argument("--problems", metavar="A,B", help="only these problems")
    filters.add_argument("--methods", metavar="X,Y", help="only these methods")

    parser = argparse.ArgumentParser(prog="python -m bench", description="lqgbench: robustness of RL vs model-based "
                                     "controllers on LQG problems.")
    sub = parser.add_subparsers(dest="verb", required=True)

    run = sub.add_parser("run", parents=[common, filters], help="compute cells (resumes; default: the quick suite)")
    run.add_argument("--suite", default="quick", help="suite to run (see `list`; default quick)")
    run.add_argument("--seeds", metavar="0-4|0,2,5", help="seeds (replace the suite's seeds)")
    run.add_argument("--param", action="append", metavar="NAME=V1,V2",
                     help="sweep a parameter of the selected methods that have it (repeatable)")
    run.add_argument("--jobs", type=_positive_int, default=None, help="worker processes (default: all cores)")
    run.add_argument("--timeout", type=_seconds, default=DEFAULT_TIMEOUT_S,
                     help=f"per-cell timeout in seconds (default {DEFAULT_TIMEOUT_S:g}; 0 = none)")
    run.add_argument("--executor", choices=sorted(EXECUTORS), default=None,
                     help="where cells run (default: local, or serial with --jobs 1)")
    run.add_argument("--address", default=None, help="scheduler address for distributed executors")
    run.add_argument("--force", action="store_true", help="recompute cells already stored")
    run.add_argument("--retry-failed", action="store_true", help="recompute failed and timed-out cells")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    run.set_defaults(func=cmd_run)

    lst = sub.add_parser("list", parents=[common], help="problems, methods (plugins included), suites")
    lst.set_defaults(func=cmd_list)

    shw = sub.add_parser("show", parents=[common, filters], help="results tables in the terminal")
    shw.set_defaults(func=cmd_show)

    rep = sub.add_parser("report", parents=[common], help="regenerate the markdown report")
    rep.add_argument("--out", default=DEFAULT_REPORT, help=f"report file (default {DEFAULT_REPORT})")
    rep.add_argument("--figures", default=None, help="figures folder (default: figures/ next to --out)")
    rep.set_defaults(func=cmd_report)

    exp = sub.add_parser("export", parents=[common, filters], help="write rows as csv or jsonl")
    exp.add_argument("--format", choices=("csv", "jsonl"), default="jsonl", help="default jsonl")
    exp.add_argument("--out", default=None, help="file (default stdout)")
    exp.set_defaults(func=cmd_export)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m bench``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args, argv))
    except LqgBenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`, which stopped reading
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
