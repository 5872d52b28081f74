"""Results tables, in the terminal (`show`) and in markdown (`results_section`), from stored rows.

One table per problem; one line per method id (method name plus its non-default parameters), the
problem's reference series (LQG) first. Where a configuration has several seeds, each number is
``mean ± std`` over the seeds whose status is ``ok`` (std with ``ddof=1``), ``n`` counts the rows
and ``failed`` the failed or timed-out ones (skipped rows are counted in ``n`` and listed as skipped).

Rows scored by simulation (stored ``estimated``) show every number with ``≈``, a single row's
cost and cost ratio with their 95% interval in brackets, and a stored bound (``bounds``: a margin
search that stopped at its cap) as ``≥ value`` or ``≤ value``; a mean over rows of which some are
lower (upper) bounds is a lower (upper) bound too. Where any row of a problem has a delay margin, its
table gains a ``delay margin (samples)`` column. `ESTIMATE_NOTE` says this under the tables. A plugin
method's id is marked ``†`` and a submitted controller's ``‡`` (`ORIGIN_MARK`, explained under the table).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

import problems
from bench.report.series import series_of

HEADERS = ("method", "n", "failed", "cost", "cost ratio", "alpha", "m_d", "disk gain range",
           "disk PM (deg)", "gain margins", "PM (deg)", "stable", "synthesis (s)")
#: The extra column of a problem with estimated delay margins.
DELAY_HEADER = "delay margin (samples)"
#: The extra column of a problem with several inputs: the all-channels-at-once disk margin's bounds.
MULTILOOP_HEADER = "multiloop alpha [low, high]"
#: What the marks of estimated numbers mean (printed under tables that have any).
ESTIMATE_NOTE = ("≈: estimated by simulation (for one row, the 95% interval of the cost in brackets); "
                 "≥ / ≤: a bound, where a margin search stopped at its cap; — : not estimated or no margin "
                 "(an unstable loop has none).")
_MARK = {">=": "≥ ", "<=": "≤ "}
#: How a method id is marked by the origin of its rows, and what the mark means (under the tables).
ORIGIN_MARK = {"plugin": " †", "external": " ‡"}
ORIGIN_NOTE = {"plugin": "†: a plugin method, installed through an entry point: its code is not part of lqgbench "
                         "(a model-free plugin runs isolated from the plant, docs/environment.md).",
               "external": "‡: a controller scored with `bench score` (trained elsewhere; the benchmark saw only "
                           "the result)."}


# --------------------------------------------------------------------------- numbers
def fmt(value: float, digits: int = 6) -> str:
    """A number with ``digits`` significant digits; ``inf`` as ``inf``, nan as an em dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}"


def _values(rows: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    vals = [r.get(key) for r in rows]
    return np.array([np.nan if v is None else float(v) for v in vals], dtype=float)


def mean_std(rows: Sequence[dict[str, Any]], key: str, digits: int = 6) -> str:
    """``mean ± std`` of ``key`` over ``rows`` (the value alone for one row; inf if any is inf)."""
    v = _values(rows, key)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return "—"
    if np.isinf(v).any() or v.size == 1:
        return fmt(float(v.mean()), digits)  # an infinite value makes the mean infinite
    return f"{fmt(float(v.mean()), digits)} ± {fmt(float(v.std(ddof=1)), 3)}"


def _mean(rows: Sequence[dict[str, Any]], key: str) -> float:
    v = _values(rows, key)
    v = v[~np.isnan(v)]
    return float(v.mean()) if v.size else math.nan


# --------------------------------------------------------------------------- tables
def _sortable(value: Any) -> tuple[int, Any]:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return (1, json.dumps(value, sort_keys=True))
    return (0, float(value))


def _group_sort_key(group: Sequence[dict[str, Any]]) -> tuple[Any, ...]:
    """The reference series (LQG) first, then by method name and numerically by parameter values."""
    first = group[0]
    params = first.get("params") or {}
    return (0 if series_of(first)["reference"] else 1, first["method"],
            tuple((k, _sortable(v)) for k, v in sorted(params.items())), first.get("method_id") or "")


def _bound(rows: Sequence[dict[str, Any]], key: str) -> str:
    """``"≥ "`` / ``"≤ "`` if some of ``rows`` store ``key`` as a lower / upper bound, else ``""``."""
    kinds = {(r.get("bounds") or {}).get(key) for r in rows} - {None}
    return _MARK[kinds.pop()] if len(kinds) == 1 else ""


def _marked(rows: Sequence[dict[str, Any]], key: str, digits: int = 6) -> str:
    """`mean_std` with the bound mark, or ``≈`` for estimated rows."""
    text = mean_std(rows, key, digits)
    if text == "—":
        return text
    bound = _bound(rows, key)
    return bound + text if bound else ("≈" + text if any(r.get("estimated") for r in rows) else text)


def _interval(rows: Sequence[dict[str, Any]], key: str, scale: float = 1.0) -> str:
    """`_marked`, plus the 95% interval ``[lo, hi]`` of the cost (divided by ``scale``) for one estimated row."""
    text = _marked(rows, key)
    if len(rows) == 1 and rows[0].get("estimated"):
        lo, hi = rows[0].get("cost_ci_low"), rows[0].get("cost_ci_high")
        if isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and math.isfinite(lo) and math.isfinite(hi) \
                and math.isfinite(scale) and scale > 0:
            text += f" [{fmt(lo / scale, 4)}, {fmt(hi / scale, 4)}]"
    return text


def _has_delay(rows: Sequence[dict[str, Any]]) -> bool:
    return any(isinstance(r.get("delay_margin_steps"), (int, float)) and not isinstance(r.get("delay_margin_steps"), bool)
               for r in rows)


def _has_multiloop(rows: Sequence[dict[str, Any]]) -> bool:
    """True where any row scores a plant with several inputs (one ``alpha_loop`` per input)."""
    return any(isinstance(r.get("alpha_loop"), (list, tuple)) and len(r["alpha_loop"]) > 1 for r in rows)


def _multiloop_cell(rows: Sequence[dict[str, Any]]) -> str:
    """``[low, high]`` of the multiloop disk margin (means over ``rows``); ``—`` where not stored
    (rows written before the bounds existed, estimated rows)."""
    lo, hi = _mean(rows, "alpha_multiloop_low"), _mean(rows, "alpha_multiloop_high")
    if math.isnan(lo) and math.isnan(hi):
        return "—"
    return f"[{fmt(lo, 7)}, {fmt(hi, 7)}]"


def table_headers(rows: Sequence[dict[str, Any]]) -> tuple[str, ...]:
    """The columns of ``rows``' table: `HEADERS`, plus `MULTILOOP_HEADER` for a plant with several
    inputs and `DELAY_HEADER` where any row has a delay margin."""
    return (HEADERS + ((MULTILOOP_HEADER,) if _has_multiloop(rows) else ())
            + ((DELAY_HEADER,) if _has_delay(rows) else ()))


def problem_table(rows: Sequence[dict[str, Any]]) -> list[list[str]]:
    """The body of one problem's table: one list of cells per method id (see `table_headers`)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r.get("method_id") or r["method"], []).append(r)
    delay = _has_delay(rows)
    multiloop = _has_multiloop(rows)
    body = []
    for mid in sorted(groups, key=lambda m: _group_sort_key(groups[m])):
        group = groups[mid]
        ok = [r for r in group if r["status"] == "ok"]
        counts = Counter(r["status"] for r in group)
        failed = counts["failed"] + counts["timeout"]
        failed_txt = str(failed) + (f" ({counts['timeout']} timeout)" if counts["timeout"] else "")
        if counts["skipped"]:
            failed_txt += f", {counts['skipped']} skipped"
        scored = [r for r in group if r.get("stable") is not None]
        stable = f"{sum(1 for r in scored if r['stable'])}/{len(scored)}" if scored else "—"
        estimated = any(r.get("estimated") for r in ok)
        if ok:
            gain_range = f"[{fmt(_mean(ok, 'disk_gain_low'), 5)}, {fmt(_mean(ok, 'disk_gain_high'), 5)}]"
            lo, hi = _mean(ok, "gain_margin_low"), _mean(ok, "gain_margin_high")
            approx = "≈" if estimated else ""
            lo_txt = fmt(lo, 5) if math.isnan(lo) else (_bound(ok, "gain_margin_low") or approx) + fmt(lo, 5)
            hi_txt = fmt(hi, 5) if math.isnan(hi) else (_bound(ok, "gain_margin_high") or approx) + fmt(hi, 5)
            margins = f"[{lo_txt}, {hi_txt}]"
            if gain_range == "[—, —]":
                gain_range = "—"
            if margins == "[—, —]":
                margins = "—"
        else:
            gain_range = margins = "—"
        lqg = _mean(group, "lqg_cost")
        line = [mid + ORIGIN_MARK.get(str(group[0].get("origin")), ""), str(len(group)), failed_txt, _interval(ok, "cost"), _interval(ok, "cost_ratio", lqg),
                mean_std(ok, "alpha", 4), mean_std(ok, "m_d"), gain_range,
                mean_std(ok, "disk_phase_margin_deg", 4), margins, mean_std(ok, "phase_margin_deg", 4),
                stable, mean_std(group, "synthesis_time", 3)]
        if multiloop:
            line.append(_multiloop_cell(ok))
        if delay:
            line.append(_marked(ok, "delay_margin_steps", 4))
        body.append(line)
    return body


def estimated_note(rows: Iterable[dict[str, Any]]) -> str:
    """The notes under a table: `ESTIMATE_NOTE` if any of ``rows`` was scored by simulation, and the
    meaning of each origin mark (`ORIGIN_NOTE`) that appears; ``""`` if none applies."""
    rows = list(rows)
    notes = [ESTIMATE_NOTE] if any(r.get("estimated") for r in rows) else []
    origins = {str(r.get("origin")) for r in rows}
    notes += [text for origin, text in ORIGIN_NOTE.items() if origin in origins]
    return " ".join(notes)


def by_problem(rows: Iterable[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Rows grouped by problem name, in sorted order."""
    out: dict[str, list[dict[str, Any]]] = {}
    for r in sorted(rows, key=lambda r: r["problem"]):
        out.setdefault(r["problem"], []).append(r)
    return out


def markdown_table(headers: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    """A GitHub-flavoured markdown table."""
    def esc(text: str) -> str:
        return str(text).replace("|", "\\|")

    lines = ["| " + " | ".join(esc(h) for h in headers) + " |",
             "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in body]
    return "\n".join(lines)


def text_table(headers: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    """A plain aligned table for the terminal."""
    widths = [max(len(str(h)), *(len(str(r[i])) for r in body)) if body else len(str(h))
              for i, h in enumerate(headers)]
    def line(cells: Sequence[str]) -> str:
        return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()
    return "\n".join([line(headers), line(["-" * w for w in widths])] + [line(r) for r in body])


def _problem_title(name: str) -> str:
    try:
        return problems.get(name).title
    except Exception:  # noqa: BLE001 - a plugin problem that is no longer installed
        return ""


def _commands(rows: Sequence[dict[str, Any]], limit: int = 4) -> list[str]:
    seen = list(dict.fromkeys(r["command"] for r in rows if r.get("command")))
    return seen[:limit] + ([f"... and {len(seen) - limit} more"] if len(seen) > limit else [])


def show(rows: Sequence[dict[str, Any]]) -> str:
    """The terminal results tables, one per problem."""
    if not rows:
        return "no results stored (run `python -m bench run` first)"
    parts = []
    for problem, prows in by_problem(rows).items():
        title = _problem_title(problem)
        parts.append(f"== {problem}" + (f": {title}" if title else "") + f" ({len(prows)} rows)")
        parts.append(text_table(table_headers(prows), problem_table(prows)))
    note = estimated_note(rows)
    return "\n\n".join(parts + ([note] if note else []))


def results_section(rows: list[dict[str, Any]], figures_dir: Path) -> str:
    """One markdown table per problem, with the command that produced it."""
    if not rows:
        return "No results stored yet: run `python -m bench run`."
    parts = ["## Results by problem", "",
             "Columns: exact average LQG cost and its ratio to the optimal LQG cost; symmetric disk margin "
             "`alpha` at the plant input and `m_d = (2+alpha)/(2-alpha)`; the gain range and phase margin "
             "(deg) that disk guarantees; classical gain margins `[low, high]` and phase margin (deg) of the "
             "worst input loop; stable = stable loops / scored controllers; synthesis wall time. With several "
             "seeds: mean ± std over the seeds with status ok; n = rows, failed = failed or timed out. For "
             "plants with several inputs `alpha` is the all-channels-at-once margin's certified lower bound, "
             "and `multiloop alpha [low, high]` brackets the exact margin (high: a destabilising perturbation "
             "of that size exists; — where the row was stored before the bounds were)."]
    for problem, prows in by_problem(rows).items():
        title = _problem_title(problem)
        parts += ["", f"### {problem}" + (f" — {title}" if title else ""), ""]
        cmds = _commands(prows)
        if cmds:
            parts.append("Reproduce: " + "; ".join(f"`{c}`" if not c.startswith("...") else c for c in cmds))
            parts.append("")
        parts.append(markdown_table(table_headers(prows), problem_table(prows)))
        note = estimated_note(prows)
        if note:
            parts += ["", note]
        errors = [r for r in prows if r["status"] in ("failed", "timeout") and r.get("error")]
        if errors:
            parts += ["", "Failures (first line of each distinct error):", ""]
            firsts = Counter(f"{r.get('method_id')}: {str(r['error']).splitlines()[0]}" for r in errors)
            parts += [f"- {msg} ({n}x)" for msg, n in sorted(firsts.items())]
    return "\n".join(parts)
