"""Expand experiments into cells, run each cell, and store the rows (with resume).

A *cell* is ``(problem, method, params, seed)`` with ``params`` the method's full resolved
parameters; its id is the sha256 of the canonical JSON of those four (`cell_id`), the store's
primary key. `plan` expands suite entries (``problems x methods x parameter grid x seeds``),
`run_cell` runs one cell (a pure, picklable top-level function: it is what executors ship to
worker processes or machines), and `run` feeds the cells that are not stored yet to an executor
and writes each finished row at once.

Running a cell: ``problems.get``, ``methods.get``, `resolve` (the method's defaults, the problem's
settings, the cell's values); if ``method.supports(EnvSpec, params)`` gives a reason the row is
``"skipped"``; a model-based method's ``synthesize`` receives the `Problem`; a model-free one runs in a
separate process that receives only an environment served from here (`bench.harness.isolation`),
and the harness's counts of its oracle use are the row's ``oracle_*`` columns; ``synthesize`` is
timed; the harness (never the method) scores the controller with `bench.score`. Status ``"ok"``;
``"failed"`` if synthesis raised, returned no `Controller`, scoring raised, or the loop is
unstable (the scores row is kept, ``stable=False``); ``"timeout"`` is written by the executor.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import math
import os
import socket
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

import methods as method_registry
import problems as problem_registry
from bench.harness.capture import WarningLog, capture_warnings, convergence_note
from bench.harness.isolation import IsolatedMethodError, run_isolated
from bench.harness.provenance import collect
from bench.harness.store import (
    HEARTBEAT_S,
    STATUSES,
    Store,
    canonical_json,
    to_jsonable,
)
from bench.kernel.controller import Controller
from bench.kernel.errors import CANNOT, SOLVER_FAILED, InvalidDataError, LqgBenchError, UnknownNameError
from bench.kernel.scoring import SCORER_VERSION, lqg_reference, score
from bench.kernel.support import support_scores
from bench.toolkit.environment import env_spec, make_environment
from bench.toolkit.method import Series, Synthesis, method_id, support_reason
from bench.toolkit.targets import absolute_target


class CellTimeout(BaseException):
    """Raised inside a cell by an in-process executor's alarm (a BaseException, so that a
    method's ``except Exception`` cannot swallow it)."""


# --------------------------------------------------------------------------- cells
def cell_id(problem: str, method: str, params: Mapping[str, Any], seed: int) -> str:
    """Stable id: sha256 of the canonical JSON of ``(problem, method, params, seed)``.

    Examples
    --------
    >>> cell_id("doyle", "lqg", {}, 0) == cell_id("doyle", "lqg", {}, 0)
    True
    >>> cell_id("doyle", "x", {"b": 0.1}, 0) != cell_id("doyle", "x", {"b": 0.2}, 0)
    True
    """
    blob = canonical_json({"problem": problem, "method": method, "params": dict(params), "seed": int(seed)})
    return hashlib.sha256(blob.encode()).hexdigest()


@dataclass(frozen=True)
class Cell:
    """One unit of work: a method with resolved parameters and a seed on a problem."""

    problem: str
    method: str
    params: Mapping[str, Any]
    seed: int
    method_id: str = ""
    id: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", dict(sorted(self.params.items())))
        if not self.id:
            object.__setattr__(self, "id", cell_id(self.problem, self.method, self.params, self.seed))
        if not self.method_id:
            object.__setattr__(self, "method_id", self.method)


# --------------------------------------------------------------------------- CLI parsing
def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> ``[0, 1, 2, 3, 4]``; ``"0,2,5"``; mixtures such as ``"0-2,7"``. Order kept, duplicates dropped.

    Raises
    ------
    InvalidDataError
        Naming ``--seeds`` for anything else (negative numbers, reversed ranges, empty parts).
    """
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        lo_s, dash, hi_s = part.partition("-")
        if not lo_s.isdigit() or (dash and not hi_s.isdigit()):
            raise InvalidDataError("--seeds", f"cannot read {part!r}; use non-negative integers like 0-4 or 0,2,5")
        lo = int(lo_s)
        hi = int(hi_s) if dash else lo
        if hi < lo:
            raise InvalidDataError("--seeds", f"range {part!r} runs backwards")
        seeds.extend(range(lo, hi + 1))
    if not seeds:
        raise InvalidDataError("--seeds", "no seeds given")
    return list(dict.fromkeys(seeds))


def parse_param(text: str) -> tuple[str, list[str]]:
    """``"NAME=V1,V2"`` -> ``("NAME", ["V1", "V2"])`` (values are coerced per method later)."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise InvalidDataError("--param", f"expected NAME=V1,V2,..., got {text!r}")
    parts = [v.strip() for v in values.split(",")]
    if not values.strip() or any(not v for v in parts):
        raise InvalidDataError(f"--param {name}", f"empty value in {text!r}")
    return name, parts


def parse_names(text: str | None) -> list[str] | None:
    """``"a,b"`` -> ``["a", "b"]``; None stays None. Commas inside brackets belong to a method id.

    Examples
    --------
    >>> parse_names("lqg, ltr[form=delayed,q=10]")
    ['lqg', 'ltr[form=delayed,q=10]']
    """
    if text is None:
        return None
    names, depth, current = [], 0, ""
    for char in text:
        depth += (char == "[") - (char == "]")
        if char == "," and depth <= 0:
            names.append(current.strip())
            current = ""
        else:
            current += char
    names.append(current.strip())
    return list(dict.fromkeys(n for n in names if n))


# --------------------------------------------------------------------------- planning
def _normalise(method: Any, key: str, value: Any) -> Any:
    """Give a suite value the type of the parameter's default (0 -> 0.0 for a float parameter).

    Text for a parameter whose default is not text is read by ``method.coerce``. Nothing else is
    changed (the values, and so the cell ids, stay as written); `plan` checks them afterwards.
    """
    default = method.params()[key].default
    if isinstance(value, str) and not isinstance(default, str):
        return method.coerce(key, value)
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if (isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float)
            and value.is_integer()):
        return int(value)
    return value


def _check_names(wanted: Sequence[str] | None, registry_mod: Any) -> None:
    for name in wanted or ():
        registry_mod.get(name)  # UnknownNameError / BrokenEntryError with the known names


def plan(entries: Iterable["SuiteEntry"], *, problems: Sequence[str] | None = None,  # noqa: F821
         methods: Sequence[str] | None = None, seeds: Sequence[int] | None = None,
         params: Mapping[str, Sequence[str]] | None = None, suite: str = "",
         notes: list[str] | None = None) -> list[Cell]:
    """Expand suite entries into cells; every name is checked before anything runs.

    Parameters
    ----------
    entries : iterable of bench.harness.suites.SuiteEntry
        What to run.
    problems, methods : sequence of str, optional
        Keep only these (each must be a registered name).
    seeds : sequence of int, optional
        Replace every entry's seeds.
    params : mapping of str to sequence of str, optional
        ``--param`` values (text, coerced by each method's ``coerce``); they replace the grid of
        that parameter for every selected method that has it, and drop the grid of the parameters
        it supersedes (`bench.toolkit.parameters.Param`). A name no selected method has is an error.
        A name ``PROBLEM:NAME`` sets ``NAME`` on that problem's cells only, over everything else.
    suite : str
        Suite name, for error messages.
    notes : list of str, optional
        Receives a line for every plain ``--param`` that replaces a value a problem sets for itself
        (`problems.Problem`'s ``settings``).

    Returns
    -------
    list of Cell
        In a stable order, duplicates removed.

    Every resolved cell's parameters (suite values, ``--param`` values and problem settings)
    are checked against the method's declarations (`bench.toolkit.method.Method.validate`); the
    cells keep the values as resolved, so their ids do not depend on the check.

    Raises
    ------
    UnknownNameError
        For an unknown problem, method or parameter (also one named by a suite entry).
    InvalidDataError
        For a parameter value the method cannot read or that is outside the parameter's valid
        range or choices; the message names the method, the parameter and the range.
    """
    _check_names(problems, problem_registry)
    _check_names(methods, method_registry)
    where = f" (named by suite {suite!r})" if suite else ""
    blocks = []
    for entry in entries:
        # An entry's exclusions narrow "every problem"; problems named on the command line are run.
        probs = list(entry.problems) if entry.problems is not None else \
            [name for name in problem_registry.names() if problems is not None or name not in entry.exclude]
        meths = list(entry.methods) if entry.methods is not None else method_registry.names()
        probs = [p for p in probs if problems is None or p in problems]
        meths = [m for m in meths if methods is None or m in methods]
        for name in probs:
            if name not in problem_registry.names():
                raise UnknownNameError(f"problem{where}", name, problem_registry.names())
        objs = []
        for name in meths:
            if name not in method_registry.names():
                raise UnknownNameError(f"method{where}", name, method_registry.names())
            method = method_registry.get(name)
            if entry.methods is not None:
                for key in entry.params:
                    if key not in method.parameters:
                        raise UnknownNameError(f"parameter of method {name!r}{where}", key, list(method.parameters))
            objs.append(method)
        for name, values in entry.method_params.items():
            if name not in method_registry.names():
                raise UnknownNameError(f"method{where}", name, method_registry.names())
            for key in values:
                if key not in method_registry.get(name).parameters:
                    raise UnknownNameError(f"parameter of method {name!r}{where}", key,
                                           list(method_registry.get(name).parameters))
        blocks.append((entry, probs, objs))

    overrides, per_problem = _split_overrides(params or {}, blocks)

    cells: dict[str, Cell] = {}
    overridden: dict[tuple[str, str], list[str]] = {}
    for entry, probs, objs in blocks:
        entry_seeds = list(seeds) if seeds is not None else list(entry.seeds)
        for method in objs:
            grid: dict[str, list[Any]] = {}
            if entry.use_grid:
                grid.update({k: list(v) for k, v in method.grid.items()})
            try:
                grid.update({k: [_normalise(method, k, v) for v in vals]
                             for k, vals in entry.params.items() if k in method.parameters})
                own_values = entry.method_params.get(method.name, {})
                grid.update({k: [_normalise(method, k, v) for v in vals] for k, vals in own_values.items()})
                grid.update({k: [method.coerce(k, v) for v in vals]
                             for k, vals in overrides.items() if k in method.parameters})
            except InvalidDataError as exc:
                raise type(exc)(f"{exc.field} of method {method.name!r}", exc.reason) from None
            given = {k for k in (*entry.params, *own_values, *overrides) if k in method.parameters}
            method_seeds = entry_seeds if method.stochastic else entry_seeds[:1]
            for problem in probs:
                settings = problem_settings(problem, method)
                for key in settings:
                    if key in overrides and key not in per_problem.get(problem, {}):
                        overridden.setdefault((key, problem), []).append(method.name)
                own = {k: v for k, v in per_problem.get(problem, {}).items() if k in method.parameters}
                try:
                    problem_grid = {**grid, **{k: [method.coerce(k, v) for v in vals] for k, vals in own.items()}}
                except InvalidDataError as exc:
                    raise type(exc)(f"{exc.field} of method {method.name!r} on problem {problem!r}",
                                    exc.reason) from None
                _drop_superseded(method, problem_grid, given | set(own))
                defaults = method.resolve(settings)
                keys = sorted(problem_grid)
                for combo in itertools.product(*(problem_grid[k] for k in keys)):
                    resolved = method.resolve(settings, dict(zip(keys, combo)))
                    try:  # suite values, --param values and problem settings alike
                        method.validate(resolved)
                    except InvalidDataError as exc:
                        raise type(exc)(f"parameter {exc.field} of method {method.name!r} on problem "
                                        f"{problem!r}" + (f" in suite {suite!r}" if suite else ""),
                                        exc.reason) from None
                    mid = labelled_id(method, resolved, defaults)
                    for seed in method_seeds:
                        cell = Cell(problem, method.name, resolved, int(seed), mid)
                        cells.setdefault(cell.id, cell)
    if notes is not None:
        for (key, problem), names in overridden.items():
            notes.append(f"--param {key} replaces the {key} that problem {problem!r} sets for "
                         f"{', '.join(dict.fromkeys(names))}; --param OTHER:{key}=... sets it for one problem only")
    return list(cells.values())


def _split_overrides(params: Mapping[str, Sequence[str]], blocks: Sequence[tuple[Any, list[str], list[Any]]]
                     ) -> tuple[dict[str, Sequence[str]], dict[str, dict[str, Sequence[str]]]]:
    """``--param`` values split into those for every problem and those for one (``PROBLEM:NAME``), each
    name checked against the selected problems and methods."""
    overrides: dict[str, Sequence[str]] = {}
    per_problem: dict[str, dict[str, Sequence[str]]] = {}
    for key, values in params.items():
        problem, sep, name = key.rpartition(":")
        if not sep:
            selected = [m for _, probs, objs in blocks if probs for m in objs]
            if not any(key in m.parameters for m in selected):
                known = sorted({k for m in selected for k in m.parameters})
                raise UnknownNameError("parameter (of every selected method)", key, known)
            overrides[key] = values
            continue
        if not problem or not name:
            raise InvalidDataError(f"--param {key}", "expected PROBLEM:NAME=V1,V2,... or NAME=V1,V2,...")
        if problem not in problem_registry.names():
            raise UnknownNameError(f"problem of --param {key}", problem, problem_registry.names())
        selected = [m for _, probs, objs in blocks if problem in probs for m in objs]
        if not selected:
            raise InvalidDataError(f"--param {key}", f"problem {problem!r} is not part of this run")
        if not any(name in m.parameters for m in selected):
            known = sorted({k for m in selected for k in m.parameters})
            raise UnknownNameError(f"parameter (of the methods run on {problem!r})", name, known)
        per_problem.setdefault(problem, {})[name] = values
    return overrides, per_problem


def _drop_superseded(method: Any, grid: dict[str, list[Any]], given: set[str]) -> None:
    """A given parameter drops the default grid of the parameters it supersedes (`Param.supersedes`)."""
    declared = method.params()
    for key in given:
        for other in declared[key].supersedes:
            if other not in given:
                grid.pop(other, None)


def problem_settings(problem: "str | Problem", method: Any) -> dict[str, Any]:  # noqa: F821
    """The settings ``problem`` carries for ``method`` (`problems.Problem`'s ``settings``): its ``"*"``
    values for the parameters the method declares, then those scoped to the method by name.

    Raises
    ------
    UnknownNameError
        For a setting scoped to the method that names a parameter the method does not declare.
    """
    name = problem if isinstance(problem, str) else problem.name
    scoped = problem_registry.settings(problem) if isinstance(problem, str) else problem.settings
    out = {k: v for k, v in scoped.get("*", {}).items() if k in method.parameters}
    for key, value in scoped.get(method.name, {}).items():
        if key not in method.parameters:
            raise UnknownNameError(f"setting of problem {name!r} for method {method.name!r}", key,
                                   list(method.parameters))
        out[key] = value
    return out


def resolve(method: Any, problem: "str | Problem", overrides: Mapping[str, Any] | None = None  # noqa: F821
            ) -> dict[str, Any]:
    """``method``'s full parameters on ``problem``: declared defaults, the problem's settings, ``overrides``."""
    return method.resolve(problem_settings(problem, method), overrides)


def current_method_id(row: Mapping[str, Any]) -> str | None:
    """The method id `plan` gives a stored row's cell today (`labelled_id` against the method's defaults on
    the row's problem), or None for a row whose method is not registered or is a submitted controller."""
    if row.get("access") == "external" or row.get("method") not in method_registry.names():
        return None
    try:
        method = method_registry.get(row["method"])
        return labelled_id(method, row.get("params") or {}, method.resolve(problem_settings(row["problem"], method)))
    except Exception:  # noqa: BLE001 - a row of a problem or parameter that no longer exists keeps its id
        return None


def labelled_id(method: Any, params: Mapping[str, Any], defaults: Mapping[str, Any]) -> str:
    """A row's method id: ``name[k=v,...]`` with every parameter that differs from ``defaults``, and the
    parameters of the method's grid and series split at any value, so that no row of a sweep is unlabelled
    (``ltr[q=10]``, ``h2hinf-lmi[m_d_factor=1.25]``, ``rl-search[b=0]``)."""
    always = set(method.grid) | set(method.series.split_by)
    return method_id(method.name, params, {k: v for k, v in defaults.items() if k not in always})


def split_method_id(text: str) -> tuple[str, dict[str, str]]:
    """``"ltr[form=delayed,q=10]"`` -> ``("ltr", {"form": "delayed", "q": "10"})``; a bare name has no parameters.

    Raises
    ------
    InvalidDataError
        For brackets that do not close or a parameter without ``=``.
    """
    name, bracket, rest = text.strip().partition("[")
    if not bracket:
        return name, {}
    if not rest.endswith("]"):
        raise InvalidDataError("method id", f"{text!r} has no closing ']'")
    params = {}
    for part in parse_names(rest[:-1]) or ():
        key, sep, value = part.partition("=")
        if not sep or not key.strip():
            raise InvalidDataError("method id", f"expected NAME=VALUE inside the brackets of {text!r}, got {part!r}")
        params[key.strip()] = value.strip()
    return name.strip(), params


def _same_text_value(a: str, b: str) -> bool:
    """Two parameter values of method ids: equal as text, or as numbers (``10`` and ``10.0``)."""
    if a == b:
        return True
    try:
        return [float(x) for x in a.split(";")] == [float(x) for x in b.split(";")]
    except ValueError:
        return False


def matching_method_ids(text: str, method_ids: Iterable[str]) -> list[str]:
    """The ids among ``method_ids`` that ``text`` names: itself if present, else every id of the same method
    whose parameters include each ``k=v`` that ``text`` gives (``ltr[q=10]`` names ``ltr[form=delayed,q=10]``).

    Examples
    --------
    >>> matching_method_ids("ltr[q=10]", ["ltr[form=delayed,q=10]", "ltr[form=delayed,q=100]", "lqg"])
    ['ltr[form=delayed,q=10]']
    """
    ids = sorted(set(method_ids))
    if text in ids:
        return [text]
    name, given = split_method_id(text)
    found = []
    for candidate in ids:
        other, params = split_method_id(candidate)
        if other == name and all(k in params and _same_text_value(v, params[k]) for k, v in given.items()):
            found.append(candidate)
    return found


# --------------------------------------------------------------------------- one cell
def method_facts(method_name: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """The row columns a method declares about itself: ``access``, ``series`` (how the report groups it) and
    ``origin`` (``"built-in"``, or ``"plugin"`` for a method installed through an entry point, which result
    tables mark).

    A method that cannot be loaded (a plugin uninstalled since) gives ``access="unknown"``, a series
    of its own name and ``origin="unknown"``.
    """
    try:
        method = method_registry.get(method_name)
        source = method_registry.registry().source(method_name)
    except Exception:  # noqa: BLE001 - the row records the failure; these columns are descriptive
        return {"access": "unknown", "series": Series().describe(method_name, params), "origin": "unknown"}
    return {"access": method.access, "series": method.series.describe(method_name, params),
            "origin": "plugin" if source.startswith("plugin ") else "built-in"}


def base_row(cell: Cell) -> dict[str, Any]:
    """The identity columns of a row for ``cell`` (executors use it for timeout rows)."""
    row = {"cell_id": cell.id, "problem": cell.problem, "method": cell.method, "method_id": cell.method_id,
           "params": dict(cell.params), "seed": cell.seed}
    row.update(to_jsonable(method_facts(cell.method, cell.params)))
    return row


def reference_columns(problem: Any) -> dict[str, float | int]:
    """``lqg_cost`` and ``lqg_m_d`` of the problem's optimal LQG controller (nan if it has none), and
    ``problem_order``, the plant's number of states."""
    order = {"problem_order": int(problem.n_states)}
    try:
        ref = lqg_reference(problem)
    except Exception:  # noqa: BLE001 - e.g. a plant the LQG solution does not cover; the row says more
        return {"lqg_cost": math.nan, "lqg_m_d": math.nan, **order}
    return {"lqg_cost": ref.cost, "lqg_m_d": ref.m_d, **order}


#: The columns of `support_columns`, empty (None) when a row has no perturbation set.
SUPPORT_COLUMNS = ("support_level", "stable_over_support", "cost_expected", "cost_worst", "support_certificate",
                   "support_tolerance")


def support_columns(problem: Any, controller: Controller, levels: Any, nominal: Any = None) -> dict[str, Any]:
    """``support_level`` (one ``b_i`` per input), ``stable_over_support``, ``cost_expected``, ``cost_worst``,
    ``support_certificate`` and ``support_tolerance`` of `bench.kernel.support.support_scores`; all None
    when ``levels`` is None or zero. ``nominal``: the controller's `Scores`, when already computed."""
    if levels is None or not np.any(np.asarray(levels, dtype=float)):
        return dict.fromkeys(SUPPORT_COLUMNS)
    s = support_scores(problem, controller, tuple(np.atleast_1d(np.asarray(levels, dtype=float)).tolist()), nominal)
    return {"support_level": list(s.levels), "stable_over_support": s.stable, "cost_expected": s.cost_expected,
            "cost_worst": s.cost_worst, "support_certificate": s.certificate, "support_tolerance": s.tolerance}


def trained_levels(method: Any, params: Mapping[str, Any]) -> Any:
    """The perturbation level a method's row trained against (its `perturbation_parameter`), or None."""
    name = getattr(method, "perturbation_parameter", None)
    return params.get(name) if name else None


def _usage_columns(env: Any) -> dict[str, int]:
    """The row's ``oracle_*`` columns: what the harness's environment answered (none for a model-based cell)."""
    if env is None:
        return {}
    return {f"oracle_{key}": value for key, value in env.usage().to_dict().items()}


def format_error(exc: BaseException, frames: int = 4) -> str:
    """``Type: message`` followed by the last ``frames`` traceback entries."""
    head = f"{type(exc).__name__}: {exc}"
    tail = "".join(traceback.format_tb(exc.__traceback__)[-frames:]).rstrip()
    return f"{head}\n{tail}" if tail else head


def failure_status(exc: BaseException, raised: str) -> str:
    """The ``solver_status`` of a row whose method raised ``exc``: the method's verdict
    (`bench.kernel.errors.VERDICTS`) when it gave one, e.g. ``"infeasible (raised MethodError)"``;
    otherwise ``"solver failed (raised ...)"``: an unclassified failure is counted as the solver's."""
    verdict = getattr(exc, "verdict", None) or SOLVER_FAILED
    return f"{verdict} (raised {raised})"


def timeout_row(cell: Cell, seconds: float | None, elapsed: float | None = None) -> dict[str, Any]:
    """The row of a cell stopped by the per-cell timeout."""

    row = base_row(cell)
    row.update(status="timeout", error=f"timed out after {seconds:g} s (per-cell --timeout)"
               if seconds else "timed out", solver_status="timed out", synthesis_time=elapsed, **collect())
    return row


def failed_row(cell: Cell, error: str) -> dict[str, Any]:
    """A failed row with no scores (e.g. a worker process that died)."""

    row = base_row(cell)
    row.update(status="failed", error=error, solver_status="not run: the cell's worker failed", **collect())
    return row


def warm_up() -> None:
    """Import what every cell needs (registries, python-control) so that a per-cell timeout
    measures the cell, not the first imports. Errors are left for `run_cell` to report per cell."""
    try:
        import control  # noqa: F401 - the scorer's first call imports it
        problem_registry.names()
        method_registry.names()
    except Exception:  # noqa: BLE001
        pass


def run_cell(cell: Cell, isolate: bool = True) -> dict[str, Any]:
    """Run one cell and return its row (never raises for a method's failure).

    Parameters
    ----------
    cell : Cell
    isolate : bool
        Run a model-free method in its own process (`bench.harness.isolation`, the default). False runs
        it here with the environment itself: the baseline of ``benchmarks/isolation_overhead.py`` and a
        way to debug a method; rows are the same for the same seed.

    Returns
    -------
    dict
        A row in the `bench.harness.store` format (without ``command``). The warnings raised while the
        cell ran (in this process and in a model-free method's own) are its ``warnings`` column, not
        printed; a library's convergence warning is also appended to ``solver_status``.
    """
    with capture_warnings() as log:
        row = _compute(cell, isolate, log)
    row["warnings"] = log.to_list()
    note = convergence_note(row["warnings"])
    if note:
        row["solver_status"] = f"{row['solver_status']}; {note}" if row.get("solver_status") else note
    return row


def _compute(cell: Cell, isolate: bool, log: WarningLog) -> dict[str, Any]:
    """`run_cell` without the warnings capture; an isolated method's warnings are added to ``log``."""
    row = base_row(cell)
    try:
        problem = problem_registry.get(cell.problem)
        method = method_registry.get(cell.method)
        params = resolve(method, problem, cell.params)
        spec = env_spec(problem)
        reason = support_reason(method, spec, params)
    except Exception as exc:  # noqa: BLE001 - becomes the row's error
        row.update(status="failed", error=format_error(exc), solver_status=f"not run: {type(exc).__name__}",
                   **collect())
        return row
    row.update(reference_columns(problem))
    if reason is not None:
        row.update(status="skipped", error=str(reason), solver_status=f"{CANNOT}: not run (the method does not apply "
                   f"here)", **collect())
        return row

    t0 = time.perf_counter()
    env = None
    try:
        if method.access == "model-based":
            synthesis = method.synthesize(problem, params, cell.seed)
        else:  # in a separate process that never sees the problem (bench.harness.isolation)
            env = make_environment(problem, spec)
            told = absolute_target(method, problem, params)  # a relative target, stated as a number
            if isolate:
                isolated = run_isolated(method, env, told, cell.seed)
                log.extend(isolated.warnings)
                synthesis = isolated.synthesis
            else:
                synthesis = method.synthesize(env, told, cell.seed)
    except Exception as exc:  # noqa: BLE001 - a failing method is a failed row, not a crashed run
        report = exc.report if isinstance(exc, IsolatedMethodError) else None
        if isinstance(exc, IsolatedMethodError):
            log.extend(exc.warnings)
        row.update(status="failed", error=report.describe() if report else format_error(exc),
                   solver_status=failure_status(exc, report.name if report else type(exc).__name__),
                   synthesis_time=time.perf_counter() - t0, **_usage_columns(env), **collect())
        return row
    row.update(_usage_columns(env))
    row["synthesis_time"] = time.perf_counter() - t0
    if not isinstance(synthesis, Synthesis) or not isinstance(synthesis.controller, Controller):
        got = type(synthesis.controller if isinstance(synthesis, Synthesis) else synthesis).__name__
        row.update(status="failed", error=f"synthesize returned {got}; expected a bench.toolkit.method.Synthesis "
                                          f"holding a bench.Controller", solver_status="not reported", **collect())
        return row
    row.update(controller=synthesis.controller.to_dict(), iterations=synthesis.iterations,
               evaluations=synthesis.evaluations, converged=synthesis.converged,
               solver_status=str(synthesis.solver_status or "not reported"), info=to_jsonable(synthesis.info))
    row.update(score_columns(problem, synthesis.controller, trained_levels(method, params)))
    row.update(collect())
    return row


def score_columns(problem: Any, controller: Controller, support_levels: Any = None) -> dict[str, Any]:
    """The columns the scorer fills in a row: every `Scores` field, ``estimated``, ``scorer_version``,
    ``score_time``, and the ``status`` and ``error`` they imply (``ok``; ``failed`` for an unstable loop
    or a scorer error). With ``support_levels`` (a level ``b`` or one per input) not all zero, also the
    scores over that perturbation set (`support_columns`). Shared by `run_cell`, `bench.harness.submit`
    and `bench.harness.rescore`."""
    t1 = time.perf_counter()
    try:
        scores = score(problem, controller)
    except Exception as exc:  # noqa: BLE001
        return {"status": "failed", "error": f"scoring failed: {format_error(exc)}",
                "score_time": time.perf_counter() - t1, "scorer_version": SCORER_VERSION}
    try:
        support = support_columns(problem, controller, support_levels, scores)
    except Exception as exc:  # noqa: BLE001 - the nominal scores stand; the row says what failed
        support = {**dict.fromkeys(SUPPORT_COLUMNS), "support_certificate": f"failed: {format_error(exc, frames=0)}"}
    out: dict[str, Any] = {"score_time": time.perf_counter() - t1, **to_jsonable(scores.to_dict()), **support,
                           "estimated": False, "scorer_version": SCORER_VERSION}
    if scores.stable:
        out.update(status="ok", error=None)
    else:
        rho = scores.spectral_radius
        how = ("certified by the Stein equation's inertia" if scores.stability_certified
               else "not certified: the Stein equation proves neither verdict")
        if not math.isfinite(rho):
            error = "closed loop unstable: spectral radius not finite"
        elif rho >= 1.0:
            error = f"closed loop unstable: spectral radius {rho:.6g} >= 1 ({how})"
        else:  # the eigenvalues' rounding hides what the certificate proves
            error = f"closed loop unstable ({how}), although the computed spectral radius is {rho:.6g}"
        out.update(status="failed", error=error)
    return out


# --------------------------------------------------------------------------- a run
@dataclass
class RunResult:
    """What `run` did: the selected cells, how many were already stored, how many another run was computing
    (``held``: owner description -> cells, `bench.harness.store.Claimed`), and status counts."""

    cells: list[Cell]
    already_stored: int = 0
    ran: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    interrupted: bool = False
    held: dict[str, int] = field(default_factory=dict)


def select(cells: Sequence[Cell], store: "Store", *, force: bool = False,  # noqa: F821
           retry_failed: bool = False) -> list[Cell]:
    """The cells to compute: not yet stored (any status), plus failed/timeout ones with
    ``retry_failed``, or all with ``force``."""
    if force:
        return list(cells)
    stored = store.cell_ids()
    redo = store.cell_ids(("failed", "timeout")) if retry_failed else set()
    return [c for c in cells if c.id not in stored or c.id in redo]


def replaced_statuses(force: bool, retry_failed: bool) -> tuple[str, ...]:
    """The stored statuses a run recomputes: all with ``force``, failed and timed out with ``retry_failed``."""
    return STATUSES if force else ("failed", "timeout") if retry_failed else ()


def new_owner() -> str:
    """A claim owner token unique to this run: ``HOST:PID:RANDOM``."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:12]}"


@contextlib.contextmanager
def _heartbeat(path: Any, owner: str) -> Iterator[None]:
    """Renew ``owner``'s claims every `HEARTBEAT_S` seconds from a thread with its own connection."""
    stop = threading.Event()

    def beat() -> None:
        try:
            with Store(path) as store:
                while not stop.wait(HEARTBEAT_S):
                    store.touch(owner)
        except Exception:  # noqa: BLE001 - a claim that is not renewed only goes stale
            pass

    thread = threading.Thread(target=beat, name="lqgbench-heartbeat", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5)


def run(cells: Sequence[Cell], store: "Store", executor: "Executor", *, force: bool = False,  # noqa: F821
        retry_failed: bool = False, command: str | None = None,
        on_row: Callable[[dict[str, Any]], None] | None = None,
        on_start: Callable[[Cell], None] | None = None,
        on_claimed: Callable[[list[Cell], RunResult], None] | None = None,
        cell_fn: Callable[[Cell], dict[str, Any]] = run_cell) -> RunResult:
    """Compute the cells not stored yet and write each row as soon as it finishes.

    The cells to compute are claimed in the store first (`bench.harness.store.Store.claim`), so that
    a second run on the same file computes none of them; each row is written together with the
    release of its claim, and the remaining claims are released when the run ends, however it ends.

    Parameters
    ----------
    cells : sequence of Cell
        From `plan`.
    store : bench.harness.store.Store
        Written by this (the parent) process only.
    executor : bench.harness.executors.Executor
        Where cells run.
    force, retry_failed : bool
        Recompute everything / recompute failed and timed-out rows.
    command : str, optional
        Recorded in each row's ``command`` column.
    on_row : callable, optional
        Called with each stored row (progress display).
    on_start : callable, optional
        Called with each cell as it starts, where the executor can tell.
    on_claimed : callable, optional
        Called once with the cells this run will compute and the `RunResult` so far (``already_stored``,
        ``held``), before any cell runs.
    cell_fn : callable
        The per-cell function (tests substitute their own; must be picklable for process executors).

    Returns
    -------
    RunResult
    """
    owner = new_owner()  # the claim selects the cells as `select` does, in the same transaction
    claimed = store.claim([c.id for c in cells], owner, replace=replaced_statuses(force, retry_failed))
    mine = set(claimed.cell_ids)
    todo = [c for c in cells if c.id in mine]
    unique = len({c.id for c in cells})
    result = RunResult(cells=list(cells), already_stored=unique - len(todo) - sum(claimed.held.values()),
                       held=dict(claimed.held))
    try:
        if on_claimed is not None:
            on_claimed(todo, result)
        with _heartbeat(store.path, owner):
            rows: Iterator[dict[str, Any]] = executor.run(todo, cell_fn, on_start=on_start)
            try:
                for row in rows:
                    if command is not None:
                        row["command"] = command
                    store.write(row, release=owner)
                    result.ran += 1
                    result.counts[row["status"]] = result.counts.get(row["status"], 0) + 1
                    if on_row is not None:
                        on_row(row)
            finally:
                close = getattr(rows, "close", None)
                if close is not None:
                    close()  # stop the executor's workers, also on KeyboardInterrupt
    finally:
        with contextlib.suppress(LqgBenchError):  # unreleased claims go stale on their own
            store.release(owner)
    return result
