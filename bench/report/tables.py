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

import csv
import io
import json
import math
import textwrap
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

import problems
from bench.kernel.errors import UnknownNameError
from bench.report.series import series_of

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
    """A number with ``digits`` significant digits; ``inf`` as ``inf``, nan as an em dash. With fewer than 6
    digits (the terminal's tables), a number from ``10**digits`` up to 1e9 is written whole, not as ``1.373e+05``.

    Examples
    --------
    >>> fmt(137316.26), fmt(137316.26, 4), fmt(1.65812, 4), fmt(float("inf"))
    ('137316', '137316', '1.658', 'inf')
    """
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if digits < 6 and 10**digits <= abs(value) < 1e9:
        return f"{value:.0f}"
    return f"{value:.{digits}g}"


def _values(rows: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    vals = [r.get(key) for r in rows]
    return np.array([np.nan if v is None else float(v) for v in vals], dtype=float)


def mean_std(rows: Sequence[dict[str, Any]], key: str, digits: int = 6, std_digits: int = 3) -> str:
    """``mean ± std`` of ``key`` over ``rows`` (the value alone for one row; inf if any is inf)."""
    v = _values(rows, key)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return "—"
    if np.isinf(v).any() or v.size == 1:
        return fmt(float(v.mean()), digits)  # an infinite value makes the mean infinite
    return f"{fmt(float(v.mean()), digits)} ± {fmt(float(v.std(ddof=1)), std_digits)}"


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


def _marked(rows: Sequence[dict[str, Any]], key: str, digits: int = 6, std_digits: int = 3) -> str:
    """`mean_std` with the bound mark, or ``≈`` for estimated rows."""
    text = mean_std(rows, key, digits, std_digits)
    if text == "—":
        return text
    bound = _bound(rows, key)
    return bound + text if bound else ("≈" + text if any(r.get("estimated") for r in rows) else text)


def _interval(rows: Sequence[dict[str, Any]], key: str, scale: float = 1.0, digits: int = 6,
              std_digits: int = 3) -> str:
    """`_marked`, plus the 95% interval ``[lo, hi]`` of the cost (divided by ``scale``) for one estimated row."""
    text = _marked(rows, key, digits, std_digits)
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


@dataclass(frozen=True)
class Group:
    """The rows of one method id in one problem's table, and how compactly to write numbers."""

    rows: list[dict[str, Any]]
    compact: bool = False

    @property
    def ok(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] == "ok"]

    @property
    def digits(self) -> tuple[int, int]:
        """Significant digits of a mean and of its std (4 and 1 in the terminal, 6 and 3 in the report)."""
        return (4, 1) if self.compact else (6, 3)

    def stat(self, key: str, digits: int | None = None, rows: Sequence[dict[str, Any]] | None = None) -> str:
        d, sd = self.digits
        return mean_std(self.ok if rows is None else rows, key, min(d, digits) if digits else d, sd)


def _failed_cell(g: Group) -> str:
    counts = Counter(r["status"] for r in g.rows)
    failed = counts["failed"] + counts["timeout"]
    if g.compact:
        return str(failed) + (f", {counts['skipped']} skip" if counts["skipped"] else "")
    text = str(failed) + (f" ({counts['timeout']} timeout)" if counts["timeout"] else "")
    return text + (f", {counts['skipped']} skipped" if counts["skipped"] else "")


def _range_cell(g: Group, low: str, high: str, bounded: bool) -> str:
    ok = g.ok
    if not ok:
        return "—"
    lo, hi = _mean(ok, low), _mean(ok, high)
    if math.isnan(lo) and math.isnan(hi):
        return "—"
    if not bounded:
        return f"[{fmt(lo, 5)}, {fmt(hi, 5)}]"
    approx = "≈" if any(r.get("estimated") for r in ok) else ""
    lo_txt = fmt(lo, 5) if math.isnan(lo) else (_bound(ok, low) or approx) + fmt(lo, 5)
    hi_txt = fmt(hi, 5) if math.isnan(hi) else (_bound(ok, high) or approx) + fmt(hi, 5)
    return f"[{lo_txt}, {hi_txt}]"


def _stable_cell(g: Group, key: str = "stable") -> str:
    """``stable/scored``; for the nominal verdict also how many of them no Stein certificate proves
    (``stability_certified`` False: taken from the eigenvalues alone)."""
    scored = [r for r in g.rows if r.get(key) is not None]
    if not scored:
        return "—"
    text = f"{sum(1 for r in scored if r[key])}/{len(scored)}"
    unproved = sum(1 for r in scored if r.get("stability_certified") is False) if key == "stable" else 0
    return text + (f" ({unproved} not certified)" if unproved else "")


def _warnings_cell(g: Group) -> str:
    n = sum(1 for r in g.rows if r.get("warnings"))
    return f"{n}/{len(g.rows)}" if n else "0"


def _expected_ratio(g: Group) -> str:
    ratios = [dict(r, _ratio=r["cost_expected"] / r["lqg_cost"]) for r in g.ok
              if isinstance(r.get("cost_expected"), float) and isinstance(r.get("lqg_cost"), float)
              and not math.isnan(r["cost_expected"]) and r["lqg_cost"] > 0]
    return g.stat("_ratio", rows=ratios) if ratios else "—"


def _order_cell(g: Group) -> str:
    """The controller's order and, in parentheses, that of its minimal realisation (its range over the
    rows' seeds); the order alone where the rows predate ``minimal_order``; ``—`` without a controller."""
    orders, minimal = set(), set()
    for r in g.ok:
        AK = (r.get("controller") or {}).get("AK")
        if AK is None:
            continue
        orders.add(len(AK))
        if isinstance(r.get("minimal_order"), int) and not isinstance(r.get("minimal_order"), bool):
            minimal.add(r["minimal_order"])
    if not orders:
        return "—"
    order = "–".join(str(k) for k in sorted({min(orders), max(orders)}))
    if not minimal:
        return order
    return f"{order} ({'–'.join(str(k) for k in sorted({min(minimal), max(minimal)}))})"


@dataclass(frozen=True)
class Column:
    """One column of the results tables: its name (``--columns``), its header in the report and in the
    terminal, how a method id's rows give its cell, and which tables have it (``applies``)."""

    name: str
    header: str
    short: str
    cell: Callable[[Group], str]
    applies: Callable[[Sequence[dict[str, Any]]], bool] = lambda rows: True
    help: str = ""


def _method_cell(g: Group) -> str:
    first = g.rows[0]
    return (first.get("method_id") or first["method"]) + ORIGIN_MARK.get(str(first.get("origin")), "")


#: Every column `show --columns` and the report can use, by name.
COLUMNS: dict[str, Column] = {c.name: c for c in (
    Column("method", "method", "method", _method_cell, help="method id: name[parameters] (plugins †, submitted ‡)"),
    Column("n", "n", "n", lambda g: str(len(g.rows)), help="rows"),
    Column("failed", "failed", "failed", _failed_cell, help="failed or timed-out rows (and skipped ones)"),
    Column("cost", "cost", "cost", lambda g: _interval(g.ok, "cost", 1.0, *g.digits), help="exact LQG cost J"),
    Column("cost_ratio", "cost ratio", "J/J_LQG",
           lambda g: _interval(g.ok, "cost_ratio", _mean(g.rows, "lqg_cost"), *g.digits), help="J / J_LQG"),
    Column("alpha", "alpha", "alpha", lambda g: g.stat("alpha", 4), help="disk margin alpha at the plant input"),
    Column("m_d", "m_d", "m_d", lambda g: g.stat("m_d"), help="m_d = (2 + alpha) / (2 - alpha)"),
    Column("disk_gains", "disk gain range", "disk gains",
           lambda g: _range_cell(g, "disk_gain_low", "disk_gain_high", False), help="gain range the disk guarantees"),
    Column("disk_pm", "disk PM (deg)", "disk PM°", lambda g: g.stat("disk_phase_margin_deg", 4),
           help="phase margin the disk guarantees (degrees)"),
    Column("gain_margins", "gain margins", "GM", lambda g: _range_cell(g, "gain_margin_low", "gain_margin_high", True),
           help="classical gain margins [low, high] of the worst input loop"),
    Column("pm", "PM (deg)", "PM°", lambda g: g.stat("phase_margin_deg", 4), help="classical phase margin (degrees)"),
    Column("stable", "stable", "stable", _stable_cell, help="stable loops / scored controllers"),
    Column("time", "synthesis (s)", "time (s)", lambda g: g.stat("synthesis_time", 3, g.rows),
           help="synthesis wall time (s)"),
    Column("multiloop", MULTILOOP_HEADER, "multiloop alpha", lambda g: _multiloop_cell(g.ok),
           lambda rows: _has_multiloop(rows), help="bounds of the all-channels-at-once disk margin (several inputs)"),
    Column("delay", DELAY_HEADER, "delay (samples)", lambda g: _marked(g.ok, "delay_margin_steps", 4),
           lambda rows: _has_delay(rows), help="estimated delay margin (simulation-scored rows)"),
    Column("stable_over_support", "stable over support", "support stable",
           lambda g: _stable_cell(g, "stable_over_support"), help="stable for every input gain in [1-b, 1+b]"),
    Column("expected_ratio", "E[J] / J_LQG", "E[J]/J_LQG", _expected_ratio,
           help="exact expected cost over the input gains [1-b, 1+b], over J_LQG"),
    Column("order", "order (minimal)", "order", _order_cell,
           lambda rows: any((r.get("controller") or {}).get("AK") is not None for r in rows),
           help="controller order (order of its minimal realisation, where smaller it is a finding)"),
    Column("warnings", "rows with warnings", "warned", _warnings_cell, help="rows whose cell raised warnings"),
    Column("evaluations", "evaluations", "evals", lambda g: g.stat("evaluations", 4),
           help="cost or gradient evaluations, as the method reports them"),
)}
#: The report's columns (those that do not apply to a problem's rows are left out).
REPORT_COLUMNS = ("method", "n", "failed", "cost", "cost_ratio", "alpha", "m_d", "disk_gains", "disk_pm",
                  "gain_margins", "pm", "stable", "time", "multiloop", "delay", "order")
#: The terminal's default columns: they fit 100 characters (`TERMINAL_WIDTH`).
SHOW_COLUMNS = ("method", "n", "failed", "cost_ratio", "m_d", "disk_pm", "stable", "time")
TERMINAL_WIDTH = 100
HEADERS = tuple(COLUMNS[name].header for name in REPORT_COLUMNS[:13])


def columns_of(names: Sequence[str] | None, rows: Sequence[dict[str, Any]], default: Sequence[str] = REPORT_COLUMNS
               ) -> list[Column]:
    """The columns ``names`` (default ``default``) that apply to ``rows``; ``method`` is always first.

    Raises
    ------
    UnknownNameError
        For a name not in `COLUMNS`.
    """
    chosen = list(names) if names else list(default)
    for name in chosen:
        if name not in COLUMNS:
            raise UnknownNameError("column (--columns)", name, list(COLUMNS))
    chosen = ["method"] + [n for n in dict.fromkeys(chosen) if n != "method"]
    return [COLUMNS[n] for n in chosen if COLUMNS[n].applies(rows) or (names and n in names)]


def table_headers(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None, *,
                  short: bool = False) -> tuple[str, ...]:
    """The headers of ``rows``' table: `REPORT_COLUMNS` (the multiloop column only for a plant with several
    inputs, the delay column only where a row has a delay margin), or ``columns``."""
    return tuple(c.short if short else c.header for c in columns_of(columns, rows))


def groups_of(rows: Sequence[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """Rows grouped by method id, the reference series (LQG) first, then by name and parameter values."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r.get("method_id") or r["method"], []).append(r)
    return [groups[m] for m in sorted(groups, key=lambda m: _group_sort_key(groups[m]))]


def problem_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None, *,
                  compact: bool = False) -> list[list[str]]:
    """The body of one problem's table: one list of cells per method id (see `table_headers`).

    ``compact`` writes means with 4 significant digits and stds with 1 (the terminal)."""
    cols = columns_of(columns, rows)
    return [[c.cell(Group(group, compact)) for c in cols] for group in groups_of(rows)]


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


def _wrap(text: str, width: int) -> list[str]:
    """``text`` cut into lines of at most ``width`` characters, after a comma or bracket where it can be
    (continuation lines indented by two spaces)."""
    lines, rest = [], str(text)
    while len(rest) > width:
        cut = max(rest.rfind(",", 0, width), rest.rfind("[", 0, width))
        cut = cut + 1 if cut > 0 else width
        lines.append(rest[:cut])
        rest = "  " + rest[cut:]
        width = max(width, 3)
    return lines + [rest]


def text_table(headers: Sequence[str], body: Sequence[Sequence[str]], width: int | None = None) -> str:
    """A plain aligned table for the terminal.

    ``width``: the widest line wanted; where the table is wider, the first column (the method ids) wraps
    onto continuation lines, down to 12 characters (a table whose other columns alone are too wide keeps
    its width)."""
    widths = [max(len(str(h)), *(len(str(r[i])) for r in body)) if body else len(str(h))
              for i, h in enumerate(headers)]
    if width is not None and body and sum(widths) + 2 * (len(widths) - 1) > width:
        rest = sum(widths[1:]) + 2 * (len(widths) - 1)
        widths[0] = max(12, len(str(headers[0])), width - rest)

    def line(cells: Sequence[str]) -> str:
        return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()

    out = [line(headers), line(["-" * w for w in widths])]
    for row in body:
        first, *more = _wrap(str(row[0]), widths[0]) if row else [""]
        out.append(line([first, *row[1:]]))
        out += [line([part]) for part in more]
    return "\n".join(out)


def _problem_title(name: str) -> str:
    try:
        return problems.get(name).title
    except Exception:  # noqa: BLE001 - a plugin problem that is no longer installed
        return ""


def _commands(rows: Sequence[dict[str, Any]], limit: int = 4) -> list[str]:
    seen = list(dict.fromkeys(r["command"] for r in rows if r.get("command")))
    return seen[:limit] + ([f"... and {len(seen) - limit} more"] if len(seen) > limit else [])


FORMATS = ("text", "md", "csv")


def show(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None, output: str = "text",
         width: int | None = TERMINAL_WIDTH) -> str:
    """The results tables, one per problem: aligned text (fitting ``width``, numbers to 4 digits),
    markdown (``md``) or one CSV table with a ``problem`` column (``csv``).

    Parameters
    ----------
    rows : sequence of dict
        Stored rows.
    columns : sequence of str, optional
        Names of `COLUMNS` (default `SHOW_COLUMNS`).
    output : {"text", "md", "csv"}
    width : int, optional
        The widest text line wanted (None: no limit).
    """
    if output not in FORMATS:
        raise UnknownNameError("format", output, FORMATS)
    if not rows:
        return "" if output == "csv" else "no results stored (run `python -m bench run` first)"
    chosen = list(columns) if columns else list(SHOW_COLUMNS)
    if output == "csv":
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        names = [c.name for c in columns_of(chosen, rows, SHOW_COLUMNS)]
        writer.writerow(["problem", *names])
        for problem, prows in by_problem(rows).items():
            cols = columns_of(names, prows)  # every listed column, applicable or not, in the same order
            writer.writerows([problem, *line] for line in problem_table(prows, [c.name for c in cols]))
        return out.getvalue().rstrip("\n")
    parts = []
    for problem, prows in by_problem(rows).items():
        title = _problem_title(problem)
        cols = [c.name for c in columns_of(chosen, prows, SHOW_COLUMNS)]
        if output == "md":
            parts.append(f"### {problem}" + (f" — {title}" if title else "") + f" ({len(prows)} rows)")
            parts.append(markdown_table(table_headers(prows, cols), problem_table(prows, cols)))
        else:
            heading = f"== {problem}" + (f": {title}" if title else "") + f" ({len(prows)} rows)"
            parts.append(textwrap.fill(heading, width, subsequent_indent="   ") if width else heading)
            parts.append(text_table(table_headers(prows, cols, short=True), problem_table(prows, cols, compact=True),
                                    width))
    note = estimated_note(rows)
    if note and output == "text" and width:
        note = textwrap.fill(note, width)
    return "\n\n".join(parts + ([note] if note else []))


def first_line(text: Any) -> str:
    """The first non-empty line of an error or warning text."""
    for line in str(text or "").splitlines():
        if line.strip():
            return line.strip()
    return ""


def warning_lines(row: dict[str, Any]) -> list[str]:
    """``Category: message (k x)`` for each warning stored with ``row``."""
    return [f"{w.get('category')}: {w.get('message')}" + (f" ({w.get('count')}x)" if w.get("count", 1) > 1 else "")
            for w in row.get("warnings") or ()]


#: Statuses `show_failed` lists.
NOT_OK = ("failed", "timeout", "skipped")


def show_failed(rows: Sequence[dict[str, Any]], output: str = "text", width: int | None = TERMINAL_WIDTH) -> str:
    """The failed, timed-out and skipped rows of ``rows``, each with its error (first line), its seed and
    time, and the warnings raised while it ran: text blocks per problem, a markdown table or CSV."""
    if output not in FORMATS:
        raise UnknownNameError("format", output, FORMATS)
    bad = [r for r in rows if r.get("status") in NOT_OK]
    if output == "csv":
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(["problem", "method_id", "seed", "status", "error", "warnings", "synthesis_time", "cell_id"])
        writer.writerows([r["problem"], r.get("method_id"), r.get("seed"), r["status"], first_line(r.get("error")),
                          " | ".join(warning_lines(r)), fmt(r.get("synthesis_time"), 4), r["cell_id"]] for r in bad)
        return out.getvalue().rstrip("\n")
    if not bad:
        return f"no failed, timed-out or skipped rows among {len(rows)}"
    if output == "md":
        body = [[r["problem"], r.get("method_id") or r["method"], str(r.get("seed")), _status_and_verdict(r),
                 first_line(r.get("error")), "; ".join(warning_lines(r)) or "—"] for r in bad]
        return markdown_table(("problem", "method", "seed", "status", "error", "warnings"), body)
    limit = (width or 10**6) - 4
    parts = []
    for problem, prows in by_problem(bad).items():
        counts = Counter(r["status"] for r in prows)
        lines = [f"== {problem} (" + ", ".join(f"{n} {st}" for st, n in sorted(counts.items())) + ")"]
        for r in prows:
            lines.append(f"{r.get('method_id') or r['method']}  seed={r.get('seed')}  {_status_and_verdict(r)}"
                         + (f"  after {fmt(r.get('synthesis_time'), 3)} s"
                            if isinstance(r.get("synthesis_time"), float) and not math.isnan(r["synthesis_time"])
                            else ""))
            error = first_line(r.get("error")) or "(no message)"
            lines.append("    " + (error if len(error) <= limit else error[:limit - 1] + "…"))
            for w in warning_lines(r):
                text = "warning: " + w
                lines.append("    " + (text if len(text) <= limit else text[:limit - 1] + "…"))
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


#: What a row that is not ok means (`failure_verdict`), in the order the failure summary lists them.
FAILURE_VERDICTS = ("infeasible", "cannot", "solver failed", "timed out")


def failure_verdict(row: dict[str, Any]) -> str:
    """Which of `FAILURE_VERDICTS` a failed or timed-out row is: the verdict at the head of its
    ``solver_status`` (`bench.kernel.errors.VERDICTS`); a timeout is ``"timed out"``; anything else (an
    unclassified exception, rows stored before verdicts) counts as ``"solver failed"``."""
    if row.get("status") == "timeout":
        return "timed out"
    status = str(row.get("solver_status") or "")
    return next((v for v in FAILURE_VERDICTS[:3] if status.startswith(v)), "solver failed")


def _status_and_verdict(row: dict[str, Any]) -> str:
    """``"failed (infeasible)"``, ``"skipped (cannot)"``, ``"timeout"``: the status with its verdict."""
    status = row.get("status")
    if status == "failed":
        return f"failed ({failure_verdict(row)})"
    return "skipped (cannot)" if status == "skipped" else str(status)


def failure_summary(rows: Sequence[dict[str, Any]], limit: int = 5, width: int = TERMINAL_WIDTH) -> list[str]:
    """Lines summarising the failed and timed-out rows per method: how many, by verdict (infeasible, cannot,
    solver failed, timed out: `failure_verdict`), and the first line of each distinct error (the ``limit``
    most frequent, with their counts). Empty if none failed."""
    bad = [r for r in rows if r.get("status") in ("failed", "timeout")]
    by_method: dict[str, Counter[str]] = {}
    verdicts: dict[str, Counter[str]] = {}
    for r in bad:
        by_method.setdefault(r["method"], Counter())[first_line(r.get("error")) or "(no message)"] += 1
        verdicts.setdefault(r["method"], Counter())[failure_verdict(r)] += 1
    lines = []
    for method in sorted(by_method, key=lambda m: -sum(by_method[m].values())):
        errors = by_method[method]
        split = ", ".join(f"{verdicts[method][v]} {v}" for v in FAILURE_VERDICTS if verdicts[method][v])
        lines.append(f"  {method}: {sum(errors.values())} rows ({split})")
        for text, n in errors.most_common(limit):
            line = f"    {n:>3}x  {text}"
            lines.append(line if len(line) <= width else line[:width - 1] + "…")
        if len(errors) > limit:
            lines.append(f"    ... and {len(errors) - limit} other errors")
    return lines


def short_revision(rev: Any) -> str:
    """A git revision as its first 7 characters (``+dirty`` kept), or ``unknown``."""
    if not rev:
        return "unknown"
    text = str(rev)
    return text[:7] + ("+dirty" if text.endswith("+dirty") else "")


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
        revisions = ", ".join(sorted({short_revision(r.get("git_rev")) for r in prows}))
        if cmds:
            parts.append("Reproduce: " + "; ".join(f"`{c}`" if not c.startswith("...") else c for c in cmds)
                         + f" (rows computed at git revision {revisions})")
            parts.append("")
        parts.append(markdown_table(table_headers(prows), problem_table(prows)))
        note = estimated_note(prows)
        if note:
            parts += ["", note]
        errors = [r for r in prows if r["status"] in ("failed", "timeout") and r.get("error")]
        if errors:
            parts += ["", "Failures (first line of each distinct error):", ""]
            firsts = Counter(f"{r.get('method_id')}: {first_line(r['error'])}" for r in errors)
            parts += [f"- {msg} ({n}x)" for msg, n in sorted(firsts.items())]
        warned = Counter(f"{r.get('method_id')}: {w.get('category')}: {w.get('message')}"
                         for r in prows for w in r.get("warnings") or ())
        if warned:
            parts += ["", "Warnings raised while cells ran (rows that raised each):", ""]
            parts += [f"- {msg} ({n} rows)" for msg, n in sorted(warned.items())]
    return "\n".join(parts)
