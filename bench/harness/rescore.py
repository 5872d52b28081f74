"""Rescoring stored controllers with the current scorer: new scores without rerunning any method.

Every row that holds a controller scored exactly (``estimated`` not True) is scored again by
`bench.score` on the problem as registered now; its score columns, ``status``/``error`` (which the
scores decide), the problem's reference columns, ``score_time`` and ``scorer_version`` are replaced,
and everything the method produced (controller, synthesis facts, ``info``, provenance, ``command``) is
kept. Rows without a scored controller keep everything but the problem's reference columns, which are
brought up to the current scorer too. Every row's ``method_id`` becomes the one a run gives its cell
today (`bench.harness.runner.current_method_id`: rows stored before grid parameters labelled every
row get their full label). Rows are written back in transactions of `CHUNK` rows, so an interrupted rescore leaves every
row either as it was or fully rescored.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import methods as method_registry
import problems as problem_registry
from bench.harness.runner import (
    SUPPORT_COLUMNS,
    current_method_id,
    format_error,
    reference_columns,
    score_columns,
    trained_levels,
)
from bench.harness.store import Store, to_jsonable
from bench.harness.submit import external_score_columns
from bench.kernel.controller import Controller
from bench.kernel.scoring import Scores

#: Rows written back per transaction.
CHUNK = 100
#: The verdict and margin columns whose changes `rescore` lists row by row.
WATCHED_FIELDS: tuple[str, ...] = ("status", "stable", "stability_certified", "cost", "alpha", "m_d",
                                   "alpha_multiloop_low", "alpha_multiloop_high", "alpha_loop", "gain_margin_low",
                                   "gain_margin_high", "phase_margin_deg")
#: A watched number is listed as changed when it moves by more than this, relative (rounding moves
#: the exact scores by ~1e-15; the SISO disk margin is certified to 2e-10).
LISTED_CHANGE = 1e-10
#: The stored columns a rescore may change (besides ``score_time`` and ``scorer_version``).
SCORE_FIELDS: tuple[str, ...] = tuple(f for f in Scores.__dataclass_fields__ if f != "extra") + (
    "extra", "status", "error", "lqg_cost", "lqg_m_d", "problem_order", *SUPPORT_COLUMNS)


@dataclass(frozen=True)
class RowChange:
    """One rescored row whose verdict or a margin moved: ``(column, old, new)`` for each change."""

    problem: str
    method_id: str
    seed: int
    changes: tuple[tuple[str, Any, Any], ...]

    def describe(self) -> str:
        """One line: the cell, then each change as ``column old -> new``."""
        parts = [f"{name} {_short(old)} -> {_short(new)}" for name, old, new in self.changes]
        return f"{self.problem} {self.method_id} seed={self.seed}: " + "; ".join(parts)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.10g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    return str(value)


def _moved(old: Any, new: Any) -> bool:
    """A watched value changed: beyond `LISTED_CHANGE` relative for numbers, at all otherwise. A column
    the row did not have yet (stored before it existed) is filled, not changed."""
    if _missing(old):
        return False
    if isinstance(old, bool) or isinstance(new, bool) or not isinstance(old, (int, float, list, tuple)):
        return not _same(old, new)
    if isinstance(old, (list, tuple)) or isinstance(new, (list, tuple)):
        return (not isinstance(old, (list, tuple)) or not isinstance(new, (list, tuple)) or len(old) != len(new)
                or any(_moved(a, b) for a, b in zip(old, new)))
    if not isinstance(new, (int, float)) or _missing(new):
        return True
    if math.isinf(old) or math.isinf(new):
        return old != new
    return abs(new - old) > LISTED_CHANGE * max(abs(old), abs(new))


def row_change(old: Mapping[str, Any], new: Mapping[str, Any]) -> RowChange | None:
    """The watched columns (`WATCHED_FIELDS`) that moved between a stored row and its rescored row."""
    changes = tuple((k, old.get(k), new.get(k)) for k in WATCHED_FIELDS
                    if k in old and _moved(old.get(k), new.get(k)))
    if not changes:
        return None
    return RowChange(str(new.get("problem")), str(new.get("method_id")), int(new.get("seed") or 0), changes)


@dataclass
class RescoreResult:
    """What `rescore` did.

    Attributes
    ----------
    rescored : int
        Rows scored again and written back.
    changed : Counter
        For each column of `SCORE_FIELDS`, the number of rescored rows whose value changed.
    rows_changed : int
        Rescored rows with at least one changed column.
    skipped : Counter
        Rows not rescored, by reason (no controller, scored by simulation, problem not loadable).
    references_refreshed : int
        Of those, rows whose problem reference columns (``lqg_cost``, ``lqg_m_d``, ``problem_order``)
        were brought up to the current scorer.
    relabelled : int
        Rows (rescored or not) whose ``method_id`` was brought up to date.
    moved : list of RowChange
        Rescored rows whose verdict or a margin moved (`row_change`), in store order.
    """

    rescored: int = 0
    references_refreshed: int = 0
    relabelled: int = 0
    changed: Counter = field(default_factory=Counter)
    rows_changed: int = 0
    skipped: Counter = field(default_factory=Counter)
    moved: list[RowChange] = field(default_factory=list)


def _missing(value: Any) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def _same(a: Any, b: Any) -> bool:
    """Equal as stored: ``nan`` and None alike (the store keeps NaN as NULL)."""
    if _missing(a) or _missing(b):
        return _missing(a) and _missing(b)
    if isinstance(a, float) and isinstance(b, float):
        return a == b
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def row_levels(row: Mapping[str, Any]) -> Any:
    """The perturbation set a stored row is scored over: the level it was scored at before, else the
    level its method trained against (`bench.harness.runner.trained_levels`), else None."""
    if row.get("support_level"):
        return tuple(row["support_level"])
    if row.get("access") == "external" or row["method"] not in method_registry.names():
        return None
    return trained_levels(method_registry.get(row["method"]), row.get("params") or {})


def rescored_row(row: Mapping[str, Any], problem: Any, support_level: Any = None) -> dict[str, Any]:
    """``row`` with its scores recomputed on ``problem`` (the row's controller; nothing else changes),
    over ``support_level`` if given, else over `row_levels`."""
    controller = Controller.from_dict(row["controller"])
    columns = external_score_columns if row.get("access") == "external" else score_columns
    levels = row_levels(row) if support_level is None else support_level
    out = dict(row)
    out.update(columns(problem, controller, levels))
    out.update(reference_columns(problem))
    return to_jsonable(out)


def rescore(store: Store, *, problems: Iterable[str] | None = None, methods: Iterable[str] | None = None,
            support_level: Any = None,
            on_row: Callable[[dict[str, Any]], None] | None = None) -> RescoreResult:
    """Rescore the stored rows matching the filters with the current scorer.

    Parameters
    ----------
    store : Store
        The results file (written in place).
    problems, methods : iterable of str, optional
        Only these problems / methods (as in ``show``).
    support_level : float or tuple of float, optional
        Score every selected row over this input-perturbation set (`bench.kernel.support`) instead of
        the one it trained against (`row_levels`); a level with one entry per input needs problems
        with that many inputs.
    on_row : callable, optional
        Called with each rescored row (progress).

    Returns
    -------
    RescoreResult
    """
    result = RescoreResult()
    loaded: dict[str, Any] = {}
    pending: list[dict[str, Any]] = []
    for row in store.rows(problem=problems, method=methods):
        name = row["problem"]
        if name not in loaded:
            try:
                loaded[name] = problem_registry.get(name)
            except Exception as exc:  # noqa: BLE001 - e.g. a plugin problem no longer installed
                loaded[name] = exc
        problem = loaded[name]
        if isinstance(problem, Exception):
            result.skipped[f"problem {name!r} does not load ({format_error(problem, frames=0)})"] += 1
            continue
        label = current_method_id(row)
        relabel = label is not None and label != row.get("method_id")
        if relabel:
            row = {**row, "method_id": label}
            result.relabelled += 1
        unscored = ("no controller stored" if not row.get("controller") else
                    "scored by simulation (a policy), not by the exact scorer" if row.get("estimated") else None)
        if unscored is not None:
            # Nothing to score, but the problem's reference (LQG cost and margin) is the current scorer's.
            result.skipped[unscored] += 1
            reference = reference_columns(problem)
            stale = any(not _same(row.get(k), v) for k, v in reference.items())
            if stale or relabel:
                pending.append({**row, **reference})
                result.references_refreshed += stale
            if len(pending) >= CHUNK:
                store.write_many(pending)
                pending.clear()
            continue
        new = rescored_row(row, problem, support_level)
        diff = [k for k in SCORE_FIELDS if not _same(row.get(k), new.get(k))]
        result.changed.update(diff)
        result.rows_changed += bool(diff)
        change = row_change(row, new)
        if change is not None:
            result.moved.append(change)
        result.rescored += 1
        pending.append(new)
        if on_row is not None:
            on_row(new)
        if len(pending) >= CHUNK:
            store.write_many(pending)
            pending.clear()
    if pending:
        store.write_many(pending)
    return result
