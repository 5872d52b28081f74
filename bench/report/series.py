"""How stored rows form series, and the problem reference they carry: the report's only view of a row.

Every row stores ``series`` (declared by its method through `bench.toolkit.method.Series`), the
problem's reference ``lqg_cost`` / ``lqg_m_d`` and the plant's order ``problem_order``; the report
groups and draws from these columns and never from a method's name. Rows written before these
columns existed fall back to one series per method name, and to an unknown order.
"""

from __future__ import annotations

import json
import math
from typing import Any, Iterable

from bench.kernel.scoring import Reference


def series_of(row: dict[str, Any]) -> dict[str, Any]:
    """The row's ``series`` record: ``label``, ``style`` (``"pareto"``/``"points"``), ``split``, ``reference``."""
    stored = row.get("series") or {}
    return {"label": str(stored.get("label") or row.get("method")), "style": stored.get("style") or "pareto",
            "split": dict(stored.get("split") or {}), "reference": bool(stored.get("reference", False))}


def _finite(row: dict[str, Any], key: str) -> bool:
    v = row.get(key)
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def is_point(row: dict[str, Any]) -> bool:
    """A scored, stable row with a finite cost ratio and a disk margin: a point of the trade-off."""
    m_d = row.get("m_d")
    return (row.get("status") == "ok" and bool(row.get("stable")) and _finite(row, "cost_ratio")
            and isinstance(m_d, (int, float)) and not math.isnan(m_d))


def reference_of(rows: Iterable[dict[str, Any]]) -> Reference | None:
    """The problem's LQG reference (`bench.kernel.scoring.Reference`) as stored with its rows (the first
    row that has one), or None."""
    for r in rows:
        if _finite(r, "lqg_cost") and isinstance(r.get("lqg_m_d"), (int, float)) and not math.isnan(r["lqg_m_d"]):
            return Reference(cost=float(r["lqg_cost"]), m_d=float(r["lqg_m_d"]))
    return None


def order_of(rows: Iterable[dict[str, Any]]) -> int | None:
    """The plant's order (number of states) as stored with its rows (the first row that has one), or None.

    Rows written before the ``problem_order`` column existed store None.
    """
    for r in rows:
        v = r.get("problem_order")
        if isinstance(v, int) and not isinstance(v, bool):
            return v
    return None


def refinement_of(row: dict[str, Any]) -> tuple[str, Any] | None:
    """``(name, value)`` of the row's discretisation parameter (`bench.toolkit.method.Series.refines`), or None."""
    stored = (row.get("series") or {}).get("refines")
    if isinstance(stored, dict) and "name" in stored:
        return str(stored["name"]), stored.get("value")
    return None


def configuration_of(row: dict[str, Any], without: str) -> str:
    """The row's problem, method, seed and parameters except ``without``, as one key (sorted JSON)."""
    params = {k: v for k, v in sorted((row.get("params") or {}).items()) if k != without}
    return json.dumps([row.get("problem"), row.get("method"), row.get("seed"), params], sort_keys=True, default=str)


def finest(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows with, for a series that declares a discretisation parameter, only the scored rows
    (`is_point`) at the largest value that produced one within each configuration (`configuration_of`):
    a finer cell that was skipped or failed leaves the coarser result in view. Other rows unchanged,
    order kept."""
    rows = list(rows)
    top: dict[str, Any] = {}
    for r in rows:
        ref = refinement_of(r)
        if ref is not None and isinstance(ref[1], (int, float)) and is_point(r):
            key = configuration_of(r, ref[0])
            top[key] = max(top.get(key, ref[1]), ref[1])
    out = []
    for r in rows:
        ref = refinement_of(r)
        if ref is None or not isinstance(ref[1], (int, float)):
            out.append(r)
        elif is_point(r) and ref[1] == top.get(configuration_of(r, ref[0])):
            out.append(r)
    return out
