"""The command line: ``python -m bench {run,list,show,report,export,score,rescore,delete} [--db PATH] ...``.

Examples
--------
::

    python -m bench list
    python -m bench run                                   # the quick suite
    python -m bench run --problems doyle --methods lqg,rl-search --seeds 0-4 --param b=0,0.2
    python -m bench run --suite paper-doyle --jobs 2
    python -m bench run --suite paper --dry-run           # the cells it would compute
    python -m bench show --problems doyle
    python -m bench show --failed                         # failed, timed-out, skipped rows and why
    python -m bench show --columns method,n,cost_ratio,m_d,alpha --format md
    python -m bench report                                # lqgbench-report/results.md + figures/
    python -m bench delete --methods ltr --yes            # remove rows (without --yes: count only)
    python -m bench export --format jsonl --out results.jsonl
    python -m bench rescore                               # stored controllers, current scorer
    python -m bench score --problem doyle --name my-agent controller.json     # your own controller
    python -m bench score --problem doyle --name my-agent --policy agent.py:policy

Exit status: 0 on success (failed cells are results, not errors), 1 for ``delete`` without
``--yes``, 2 for a usage error (unknown name, bad value: the message names the option) or a results
file that cannot be used (damaged, not a results file: one line names it), 130 when interrupted
and 141 when the output was closed (``... | head``) during a run (finished cells are kept either
way; rerunning the same command resumes). Read-only verbs (``show``, ``export``, ``report``,
``list``) open the results file read-only.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import sys
import textwrap
from collections import Counter
from pathlib import Path
from typing import Any, Sequence

import methods
import problems
from bench import doc_tables
from bench.harness import runner, submit, suites
from bench.harness.executors import EXECUTORS, make_executor
from bench.harness.progress import Progress
from bench.harness.rescore import LISTED_CHANGE, rescore
from bench.harness.store import DEFAULT_PATH, STATUSES, Store
from bench.kernel.errors import InvalidDataError, LqgBenchError, UnknownNameError
from bench.kernel.scoring import SCORER_VERSION
from bench.report.document import write_report
from bench.report.export import export
from bench.report.tables import (
    COLUMNS,
    FORMATS,
    SHOW_COLUMNS,
    TERMINAL_WIDTH,
    failure_summary,
    show,
    show_failed,
    text_table,
)
from bench.toolkit.perturbation import PerturbationLevel
from bench.toolkit.scales import LIMIT, SPACE_MODES

DEFAULT_TIMEOUT_S = 1800.0
#: Where ``report`` writes by default: a folder of the user's, never the repository's docs/.
DEFAULT_REPORT = "lqgbench-report/results.md"
#: Options that do not change any result, left out of the recorded ``command``.
_NOT_RECORDED = {"--db": 1, "--jobs": 1, "--executor": 1, "--address": 1, "--quiet": 0, "--force": 0,
                 "--retry-failed": 0, "--columns": 1, "--format": 1, "--dry-run": 0}
#: Exit status of a run whose output was closed (128 + SIGPIPE, as a shell reports it).
EXIT_PIPE = 141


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
def _store(args: argparse.Namespace, *, readonly: bool = False) -> Store:
    """``--db`` opened (read-only for the verbs that only read) and checked for damage."""
    store = Store(args.db, readonly=readonly)
    try:
        store.check()
    except BaseException:
        store.close()
        raise
    return store


def _plan(args: argparse.Namespace) -> list[runner.Cell]:
    suite = suites.get(args.suite or suites.default_for(bool(args.problems or args.methods)))
    overrides: dict[str, list[str]] = {}
    for text in args.param or ():
        name, values = runner.parse_param(text)
        overrides.setdefault(name, []).extend(values)
    seeds = runner.parse_seeds(args.seeds) if args.seeds is not None else None
    notes: list[str] = []
    cells = runner.plan(suite.entries, problems=runner.parse_names(args.problems),
                        methods=runner.parse_names(args.methods), seeds=seeds, params=overrides, suite=suite.name,
                        notes=notes)
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    if not cells:
        raise InvalidDataError("run", f"suite {suite.name!r} with these filters selects no cells")
    return cells


def _stored_statuses(store: Store) -> dict[str, str]:
    """cell id -> status of the rows in ``store``."""
    return {cid: status for status in STATUSES for cid in store.cell_ids((status,))}


def _dry_run(args: argparse.Namespace, cells: Sequence[runner.Cell]) -> int:
    stored: dict[str, str] = {}
    claimed: dict[str, str] = {}
    todo = list(cells)
    if Path(args.db).is_file():
        with _store(args, readonly=True) as store:
            stored, claimed = _stored_statuses(store), store.claims()
            todo = runner.select(cells, store, force=args.force, retry_failed=args.retry_failed)
    print(f"{len(cells)} cells selected, {len(cells) - len(todo)} already stored, {len(todo)} would run"
          f" (dry run: nothing computed; results file {args.db})", file=sys.stderr)
    body = [[c.problem, c.method_id, str(c.seed),
             ("claimed by a running run" if c.id in claimed else
              f"recompute ({stored[c.id]})" if c.id in stored else "new")] for c in todo]
    if body:
        print(text_table(("problem", "method", "seed", "would"), body, TERMINAL_WIDTH))
    return 0


def _skipped_failures_note(cells: Sequence[runner.Cell], stored: dict[str, str], args: argparse.Namespace) -> str:
    if args.force or args.retry_failed:
        return ""
    n = sum(1 for c in cells if stored.get(c.id) in ("failed", "timeout"))
    return (f"; {n} of the stored cells failed or timed out and are not rerun (add --retry-failed to recompute them)"
            if n else "")


def cmd_run(args: argparse.Namespace, argv: Sequence[str]) -> int:
    cells = _plan(args)
    if args.dry_run:
        return _dry_run(args, cells)
    timeout = None if args.timeout == 0 else args.timeout
    executor_name = args.executor or ("serial" if args.jobs == 1 else "local")
    executor = make_executor(executor_name, jobs=args.jobs, timeout=timeout, address=args.address)
    progress = Progress(0, enabled=False)
    with _store(args) as store:
        stored = _stored_statuses(store)

        def claimed(todo: list[runner.Cell], so_far: runner.RunResult) -> None:
            nonlocal progress
            workers = 1 if executor_name == "serial" else executor.jobs
            progress = Progress(todo, enabled=not args.quiet, workers=workers)
            if args.quiet:
                return
            print(f"{len(cells)} cells selected, {so_far.already_stored} already stored, {len(todo)} to run "
                  f"({executor.describe()}); results in {store.path}" + _skipped_failures_note(cells, stored, args),
                  file=sys.stderr)
            for owner, n in so_far.held.items():
                print(f"note: {n} cells are being computed by another run ({owner}) on this file; not run here "
                      f"(rerun once it has ended to fill in any it leaves)", file=sys.stderr)

        try:
            result = runner.run(cells, store, executor, force=args.force, retry_failed=args.retry_failed,
                                command=recorded_command(argv), on_row=lambda row: progress.update(row),
                                on_start=lambda cell: progress.started(cell), on_claimed=claimed)
        except KeyboardInterrupt:
            progress.close()
            print(f"\ninterrupted: {progress.done} cells of this run stored in {store.path}; "
                  f"rerun the same command to resume", file=sys.stderr)
            return 130
        except BrokenPipeError:
            with contextlib.suppress(OSError, ValueError):
                progress.close()
            _output_closed(f"output closed: the run stopped; {progress.done} cells of this run stored in "
                           f"{store.path}; rerun the same command to resume")
            return EXIT_PIPE
        progress.close()
        rows = store.rows(cell_ids=[c.id for c in cells])
    counts = ", ".join(f"{n} {s}" for s, n in sorted(result.counts.items())) or "nothing new"
    try:
        if not args.quiet:
            print(f"ran {result.ran} cells ({counts}); {result.already_stored} were already stored", file=sys.stderr)
        print(show(rows, runner.parse_names(args.columns), args.format))
        summary = failure_summary(rows)
        if summary and not args.quiet:
            n = sum(1 for r in rows if r["status"] in ("failed", "timeout"))
            print(f"\n{n} of these {len(rows)} rows failed or timed out, per method (first line of each error):",
                  file=sys.stderr)
            print("\n".join(summary), file=sys.stderr)
            print(f"details: python -m bench show --failed --db {args.db}; to recompute them: rerun with "
                  f"--retry-failed", file=sys.stderr)
    except BrokenPipeError:
        _output_closed(f"output closed before the tables were written; every row is stored in {args.db} "
                       f"(`python -m bench show --db {args.db}`)")
        return EXIT_PIPE
    return 0


def _output_closed(message: str) -> None:
    """Say ``message`` on stderr if it is still open, and point stdout at /dev/null so that the interpreter's
    final flush does not fail again."""
    if message:
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.write(message + "\n")
            sys.stderr.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            os.dup2(devnull, stream.fileno())


def cmd_list(args: argparse.Namespace, argv: Sequence[str]) -> int:
    stored = None
    if Path(args.db).is_file():  # first: a damaged file is reported before the problems are posed
        with _store(args, readonly=True) as store:
            stored = store.count()
    out = ["Problems (states/inputs/outputs):"]
    for name in problems.names():
        n, m, p, title = problems.describe(name)  # the COMPleib plants are described without posing them
        out.append(f"  {name:<18} {n}/{m}/{p}  {title}  [{problems.registry().source(name)}]")
        for scope, values in problems.settings(name).items():  # what it sets for the methods (Problem.settings)
            where = "every method declaring it" if scope == "*" else scope
            out.extend(f"      sets {key} = {value!r}  [{where}]" for key, value in values.items())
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
    out.append("Suites (cells as planned now; cost as measured on an AMD EPYC virtual machine with 2 cores):")
    for name in suites.names():
        suite = suites.get(name)
        try:
            cells = f"{len(runner.plan(suite.entries, suite=name))} cells"
        except LqgBenchError as exc:  # a suite naming a method or parameter that is not installed
            cells = f"not runnable here ({exc})"
        out += textwrap.wrap(suite.description, width=TERMINAL_WIDTH, initial_indent=f"  {name:<19} ",
                             subsequent_indent=" " * 22, break_on_hyphens=False)
        out += textwrap.wrap(f"{cells}; {suite.cost}", width=TERMINAL_WIDTH, initial_indent=" " * 6,
                             subsequent_indent=" " * 8, break_on_hyphens=False)
    out.append("")
    out.append(f"Executors: {', '.join(EXECUTORS)}")
    if stored is not None:
        out.append(f"Results: {stored} rows in {args.db}")
    print("\n".join(out))
    return 0


def _filters(args: argparse.Namespace, store: Store) -> dict[str, Any]:
    """The row filters of ``--problems``, ``--methods`` (names or method ids), ``--status`` and ``--seeds``,
    each name checked against the registered and the stored names (an unknown one is an error listing them)."""
    problem_names, method_names = runner.parse_names(args.problems), runner.parse_names(args.methods)
    if problem_names or method_names:
        stored = store.distinct("problem", "method", "method_id")
    for name in problem_names or ():
        known = sorted(set(problems.names()) | stored["problem"])
        if name not in known:
            raise UnknownNameError("problem (--problems)", name, known)
    for i, name in enumerate(method_names or ()):
        known = sorted(set(methods.names()) | stored["method"])
        if name in known or name in stored["method_id"]:
            continue
        found = runner.matching_method_ids(name, stored["method_id"]) if "[" in name else []
        if len(found) > 1:
            raise InvalidDataError("--methods", f"{name!r} names {len(found)} stored method ids ({', '.join(found)}); "
                                                f"give more of the parameters")
        if not found:
            same = sorted(mid for mid in stored["method_id"] if runner.split_method_id(mid)[0] == name.partition("[")[0])
            raise UnknownNameError("method (--methods)", name, same or known)
        method_names[i] = found[0]
    statuses = runner.parse_names(getattr(args, "status", None))
    for status in statuses or ():
        if status not in STATUSES:
            raise UnknownNameError("status (--status)", status, STATUSES)
    seeds = getattr(args, "seeds", None)
    return {"problem": problem_names, "method": method_names, "statuses": statuses,
            "seeds": runner.parse_seeds(seeds) if seeds is not None else None}


def _no_match(args: argparse.Namespace, store: Store) -> str:
    return f"no stored rows match these filters ({store.count()} rows in {args.db}; `python -m bench show` lists them)"


def cmd_show(args: argparse.Namespace, argv: Sequence[str]) -> int:
    _require_db(args)
    with _store(args, readonly=True) as store:
        filters = _filters(args, store)
        rows = store.rows(**filters)
        if not rows and any(v is not None for v in filters.values()):
            print(_no_match(args, store), file=sys.stderr)
            return 0
    if args.failed:
        print(show_failed(rows, args.format))
    else:
        print(show(rows, runner.parse_names(args.columns), args.format))
    return 0


def cmd_delete(args: argparse.Namespace, argv: Sequence[str]) -> int:
    _require_db(args)
    with _store(args, readonly=not args.yes) as store:
        filters = _filters(args, store)
        if not any(v is not None for v in filters.values()) and not args.all:
            raise InvalidDataError("delete", "give filters (--problems, --methods, --status, --seeds) or --all")
        rows = store.rows(**filters)
        counts = Counter(r["status"] for r in rows)
        what = ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) or "none"
        if not args.yes:
            per_method = Counter(r.get("method_id") or r["method"] for r in rows)
            print(f"would delete {len(rows)} of {store.count()} rows in {args.db} ({what}); add --yes to delete them",
                  file=sys.stderr)
            for mid, n in per_method.most_common():
                print(f"  {n:>5}  {mid}", file=sys.stderr)
            return 1 if rows else 0
        n = store.delete(**filters)
        print(f"deleted {n} rows ({what}) from {args.db}; {store.count()} remain", file=sys.stderr)
    return 0


def cmd_report(args: argparse.Namespace, argv: Sequence[str]) -> int:
    _require_db(args)
    if args.section is not None:
        table = doc_tables.get(args.section)  # an unknown name fails before the store is read
    with _store(args, readonly=True) as store:
        rows = store.rows()
    if args.section is not None:
        print(table.block(rows))
        return 0
    try:
        out = write_report(rows, args.out, args.figures)
    except OSError as exc:
        raise InvalidDataError("--out", f"cannot write the report ({exc.strerror or exc}: {exc.filename})") from None
    print(f"wrote {out} ({len(rows)} rows)", file=sys.stderr)
    return 0


def cmd_rescore(args: argparse.Namespace, argv: Sequence[str]) -> int:
    _require_db(args)
    with _store(args) as store:
        result = rescore(store, problems=runner.parse_names(args.problems), methods=runner.parse_names(args.methods),
                         support_level=args.support_level)
    changed = ", ".join(f"{name} {n}" for name, n in result.changed.most_common()) or "none"
    print(f"rescored {result.rescored} rows with scorer version {SCORER_VERSION} in {args.db}: "
          f"{result.rows_changed} changed (per column: {changed})", file=sys.stderr)
    if result.moved:
        print(f"{len(result.moved)} rows whose verdict or a margin moved (beyond {LISTED_CHANGE:g} relative):")
        for change in result.moved:
            print(f"  {change.describe()}")
    for reason, n in sorted(result.skipped.items()):
        print(f"  not rescored: {n} rows, {reason}", file=sys.stderr)
    if result.relabelled:
        print(f"  {result.relabelled} rows were given their full method id (grid parameters at their defaults "
              f"included)", file=sys.stderr)
    if result.references_refreshed:
        print(f"  of those, {result.references_refreshed} had their problem's LQG reference brought up to date",
              file=sys.stderr)
    return 0


def cmd_export(args: argparse.Namespace, argv: Sequence[str]) -> int:
    _require_db(args)
    with _store(args, readonly=True) as store:
        rows = store.rows(**_filters(args, store))
    if args.out in (None, "-"):
        export(rows, args.format, sys.stdout)
    else:
        try:
            with open(args.out, "w", encoding="utf-8", newline="") as fh:
                n = export(rows, args.format, fh)
        except OSError as exc:
            raise InvalidDataError("--out", f"cannot write {args.out} ({exc.strerror or exc})") from None
        print(f"wrote {n} rows to {args.out}", file=sys.stderr)
    return 0


def _score_params(texts: Sequence[str] | None) -> dict[str, object]:
    """``--param k=v`` of ``score``: one value each, read as JSON where it parses (``0.2``, ``true``), else text."""
    out: dict[str, object] = {}
    for text in texts or ():
        key, sep, value = text.partition("=")
        key = key.strip()
        if not sep or not key or not value.strip():
            raise InvalidDataError("--param", f"expected NAME=VALUE, got {text!r}")
        if key in out:
            raise InvalidDataError(f"--param {key}", "given twice")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value.strip()
    return out


def cmd_score(args: argparse.Namespace, argv: Sequence[str]) -> int:
    if bool(args.files) == bool(args.policy):
        raise InvalidDataError("score", "give controller FILEs or --policy MODULE:CALLABLE (one of the two)")
    params = _score_params(args.param)
    split = runner.parse_names(args.split_by) or ()
    command = recorded_command(argv)
    if args.policy and args.support_level is not None:
        raise InvalidDataError("--support-level", "applies to controller files (scored exactly), not to --policy")
    if args.policy:
        simulation = {"episodes": args.episodes, "steps": args.steps, "burn_in": args.burn_in,
                      "max_gain": args.max_gain, "max_delay": args.max_delay}
        rows = [submit.submit(args.problem, policy=args.policy, name=args.name, db=args.db, params=params,
                              seed=args.seed, spaces=args.spaces, limit=args.limit, simulation=simulation,
                              split_by=split, command=command)]
    else:
        rows = submit.score_files(args.problem, args.files, name=args.name, db=args.db, params=params,
                                  seed=args.seed, split_by=split, command=command, support_level=args.support_level)
    counts = ", ".join(f"{n} {st}" for st, n in sorted(Counter(r["status"] for r in rows).items()))
    print(f"stored {len(rows)} rows for {args.name!r} on {rows[0]['problem']!r} ({counts}) in {args.db}",
          file=sys.stderr)
    with _store(args, readonly=True) as store:
        print(show(store.rows(problem=rows[0]["problem"], method=args.name)))
    return 0


def _require_db(args: argparse.Namespace) -> None:
    if not Path(args.db).is_file():
        raise InvalidDataError("--db", f"no results file {args.db!r} (run `python -m bench run --db {args.db}` first)")


# --------------------------------------------------------------------------- parser
def _int_at_least(minimum: int, what: str):
    """An argparse type: an integer ``>= minimum`` (``what`` names it in the message)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value
    return parse


_positive_int = _int_at_least(1, "positive")
_non_negative_int = _int_at_least(0, "non-negative")


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 (0 = no timeout), got {value}")
    return value


def _level(text: str) -> float | tuple[float, ...]:
    """An argparse type: a perturbation level ``b`` or one per channel (``0.1;0.3``)."""
    try:
        return PerturbationLevel.parse(text, "--support-level")
    except InvalidDataError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``python -m bench``."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--db", default=DEFAULT_PATH, metavar="PATH",
                        help=f"results database (SQLite; default ./{DEFAULT_PATH})")
    filters = argparse.ArgumentParser(add_help=False)
    filters.add_argument("--problems", metavar="A,B", help="only these problems")
    filters.add_argument("--methods", metavar="X,Y", help="only these methods (names, or ids as `show` "
                                                          "lists them; 'ltr[q=10]' names the one stored ltr id with q=10)")
    row_filters = argparse.ArgumentParser(add_help=False)
    row_filters.add_argument("--status", metavar="S,T", help=f"only rows with these statuses ({', '.join(STATUSES)})")
    row_filters.add_argument("--seeds", metavar="0-4|0,2,5", help="only these seeds")
    tables = argparse.ArgumentParser(add_help=False)
    tables.add_argument("--columns", metavar="A,B", help=f"table columns (default {','.join(SHOW_COLUMNS)}; "
                                                         f"any of {', '.join(COLUMNS)})")
    tables.add_argument("--format", choices=FORMATS, default="text",
                        help="text (aligned, fits 100 columns; default), md (markdown) or csv")

    parser = argparse.ArgumentParser(prog="python -m bench", description="lqgbench: robustness of RL vs model-based "
                                     "controllers on LQG problems.")
    sub = parser.add_subparsers(dest="verb", required=True)

    run = sub.add_parser("run", parents=[common, filters, tables],
                         help="compute cells (resumes; default: the quick suite)")
    run.add_argument("--suite", help="suite to run (see `list`; default: quick, or defaults where --problems or "
                                     "--methods select the cells)")
    run.add_argument("--seeds", metavar="0-4|0,2,5", help="seeds (replace the suite's seeds)")
    run.add_argument("--param", action="append", metavar="[PROBLEM:]NAME=V1,V2",
                     help="sweep a parameter of the selected methods that have it; PROBLEM:NAME on that "
                          "problem only (repeatable)")
    run.add_argument("--jobs", type=_positive_int, default=None, help="worker processes (default: all cores)")
    run.add_argument("--timeout", type=_seconds, default=DEFAULT_TIMEOUT_S,
                     help=f"per-cell timeout in seconds (default {DEFAULT_TIMEOUT_S:g}; 0 = none)")
    run.add_argument("--executor", choices=sorted(EXECUTORS), default=None,
                     help="where cells run (default: local, or serial with --jobs 1)")
    run.add_argument("--address", default=None, help="scheduler address for distributed executors")
    run.add_argument("--force", action="store_true", help="recompute cells already stored")
    run.add_argument("--retry-failed", action="store_true", help="recompute failed and timed-out cells")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    run.add_argument("--dry-run", action="store_true", help="list the cells the run would compute; compute none")
    run.set_defaults(func=cmd_run)

    lst = sub.add_parser("list", parents=[common], help="problems, methods (plugins included), suites")
    lst.set_defaults(func=cmd_list)

    shw = sub.add_parser("show", parents=[common, filters, row_filters, tables], help="results tables in the terminal")
    shw.add_argument("--failed", action="store_true", help="list failed, timed-out and skipped rows with their errors "
                                                           "and warnings")
    shw.set_defaults(func=cmd_show)

    dlt = sub.add_parser("delete", parents=[common, filters, row_filters], help="remove stored rows matching filters",
                         description="Remove the rows matching every given filter, in one transaction. Without "
                                     "--yes nothing is removed: the count per method id is printed (exit 1).")
    dlt.add_argument("--yes", action="store_true", help="delete (without it: only say what would be deleted)")
    dlt.add_argument("--all", action="store_true", help="select every row (needed when no filter is given)")
    dlt.set_defaults(func=cmd_delete)

    rep = sub.add_parser("report", parents=[common], help="regenerate the markdown report")
    rep.add_argument("--out", default=DEFAULT_REPORT, help=f"report file (default {DEFAULT_REPORT})")
    rep.add_argument("--figures", default=None, help="figures folder (default: figures/ next to --out)")
    rep.add_argument("--section", default=None, metavar="NAME",
                     help="print one of the documentation's tables to stdout instead (NAME: "
                          + ", ".join(doc_tables.TABLES) + ")")
    rep.set_defaults(func=cmd_report)

    rsc = sub.add_parser("rescore", parents=[common, filters], help="score stored controllers again (current scorer)",
                         description="Recompute every score of the stored controllers with the current scorer "
                                     "(new score columns filled, scorer_version recorded); the methods are not run.")
    rsc.add_argument("--support-level", type=_level, default=None, metavar="B|B1;B2",
                     help="also score every selected row over the input gains 1 + U[-b, b] (default: the level "
                          "each row trained against, if any)")
    rsc.set_defaults(func=cmd_rescore)

    exp = sub.add_parser("export", parents=[common, filters, row_filters], help="write rows as csv or jsonl")
    exp.add_argument("--format", choices=("csv", "jsonl"), default="jsonl", help="default jsonl")
    exp.add_argument("--out", default=None, help="file (default stdout)")
    exp.set_defaults(func=cmd_export)

    sc = sub.add_parser("score", parents=[common], help="score and store your own controllers (files) or policy",
                        description="Score controllers from files (exactly, .json/.jsonl/.npz/.mat with AK, BK, CK, "
                                    "DK, dt) or a policy (by simulation, --policy) on a problem and store each as a "
                                    "row labelled --name, listed by show, report and export like a method's rows.")
    sc.add_argument("files", nargs="*", metavar="FILE", help="controller files; the k-th controller gets seed SEED+k")
    sc.add_argument("--problem", required=True, help="problem name (see `list`)")
    sc.add_argument("--name", required=True, metavar="LABEL", help="label of the rows (their method column)")
    sc.add_argument("--param", action="append", metavar="NAME=VALUE",
                    help="recorded as a parameter of the rows (repeatable)")
    sc.add_argument("--seed", type=_non_negative_int, default=0, help="seed of the (first) row (default 0)")
    sc.add_argument("--split-by", metavar="A,B", help="parameters whose values make separate series")
    sc.add_argument("--policy", metavar="MODULE:CALLABLE",
                    help="a policy obs -> action (or path/to/file.py:CALLABLE), scored by simulation")
    sc.add_argument("--spaces", choices=SPACE_MODES[::-1], default="raw",
                    help="units of the policy's observations and actions: raw (plant y and u; default) or the "
                         "Gymnasium environments' bounded or normalised spaces")
    sc.add_argument("--limit", type=float, default=LIMIT,
                    help=f"bound of those spaces in LQG standard deviations (default {LIMIT:g})")
    defaults = submit.SIMULATION_DEFAULTS
    sc.add_argument("--episodes", type=_positive_int, default=None,
                    help=f"simulated episodes per experiment (default {defaults['episodes']})")
    sc.add_argument("--steps", type=_positive_int, default=None,
                    help=f"averaged steps per episode, a multiple of 4 (default {defaults['steps']})")
    sc.add_argument("--burn-in", type=_non_negative_int, default=None,
                    help=f"steps simulated before averaging (default {defaults['burn_in']})")
    sc.add_argument("--max-gain", type=float, default=None,
                    help=f"cap of the gain-margin search (default {defaults['max_gain']:g})")
    sc.add_argument("--max-delay", type=_non_negative_int, default=None,
                    help=f"cap of the delay-margin search in samples (default {defaults['max_delay']})")
    sc.add_argument("--support-level", type=_level, default=None, metavar="B|B1;B2",
                    help="also score the controllers over the input gains 1 + U[-b, b] per channel (stability over "
                         "the whole set, exact expected and worst cost)")
    sc.set_defaults(func=cmd_score)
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
    except BrokenPipeError:  # output piped into e.g. `head`, which stopped reading: it has what it wanted
        _output_closed("")
        return 0
