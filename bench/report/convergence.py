"""Convergence in a discretisation parameter: cost against, for example, the size of a synthesis basis.

A series whose method declares ``Series.refines`` (stored with each row, `bench.report.series.refinement_of`)
has rows that differ only in that parameter: successive approximations of one result (the value of a
convex synthesis restricted to a growing nested basis is non-increasing in its size). For each
problem, one table per such series: a row per configuration (the other parameters), a column per
value of the parameter, entries ``J / J_LQG`` (``failed`` / ``skipped`` where the cell did not
produce a controller), and whether the scored costs are non-increasing (to a relative 1e-6: the conic
solver's tolerance). The trade-off figure, the matched-margin table and the cross-problem profiles
use the largest value only (`bench.report.series.finest`). Nothing here names a method.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from bench.report.series import configuration_of, is_point, refinement_of, series_of
from bench.report.tables import by_problem, markdown_table

#: Relative slack of the monotonicity check (the conic solver's feasibility tolerance is about 1e-7).
MONOTONE_RTOL = 1e-6


def convergence_tables(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``{series label: {"parameter", "values", "configurations": {config: {value: row}}}}`` for one problem."""
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        ref = refinement_of(r)
        if ref is None:
            continue
        name, value = ref
        entry = out.setdefault(series_of(r)["label"], {"parameter": name, "values": set(), "configurations": {}})
        entry["values"].add(value)
        entry["configurations"].setdefault(configuration_of(r, name), {})[value] = r
    for entry in out.values():
        entry["values"] = sorted(entry["values"])
    return out


def _cell(row: dict[str, Any] | None) -> str:
    if row is None:
        return ""
    if is_point(row):
        return f"{float(row['cost_ratio']):.6g}"
    return str(row.get("status") or "failed")


def _monotone(cells: list[dict[str, Any] | None]) -> str:
    costs = [float(r["cost_ratio"]) for r in cells if r is not None and is_point(r)]
    if len(costs) < 2:
        return "—"
    ok = all(b <= a * (1.0 + MONOTONE_RTOL) for a, b in zip(costs, costs[1:]))
    return "yes" if ok else "no"


def _configuration_labels(keys: list[str]) -> dict[str, str]:
    """Each configuration labelled by the parameters that differ between the table's configurations."""
    params = [json.loads(k)[3] for k in keys]
    varying = sorted({k for p in params for k in p if len({json.dumps(q.get(k), default=str) for q in params}) > 1})
    return {key: ", ".join(f"{k}={p.get(k)}" for k in varying) or "defaults" for key, p in zip(keys, params)}


def convergence_section(rows: list[dict[str, Any]], figures_dir: Path) -> str:
    """Report section: per problem and refined series, ``J / J_LQG`` against the discretisation parameter."""
    blocks = []
    for problem, prows in by_problem(rows).items():
        for label, entry in sorted(convergence_tables(prows).items()):
            values = entry["values"]
            body = []
            labels = _configuration_labels(sorted(entry["configurations"]))
            for key, cells in sorted(entry["configurations"].items()):
                ordered = [cells.get(v) for v in values]
                body.append([labels[key]] + [_cell(c) for c in ordered] + [_monotone(ordered)])
            head = ["configuration"] + [f"{entry['parameter']}={v}" for v in values] + ["non-increasing"]
            blocks += ["", f"### {problem}: `{label}`", "", markdown_table(head, body)]
    if not blocks:
        return ""
    return "\n".join(["## Convergence in the discretisation parameter", "",
                      "`J / J_LQG` of each configuration of a series whose method refines a discretisation "
                      "parameter (nested bases: the exact value can only decrease), against that parameter; "
                      "`non-increasing` checks the scored costs to a relative 1e-6. The sections above use "
                      "the largest value."] + blocks)
