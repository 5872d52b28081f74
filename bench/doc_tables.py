"""Tables of the documentation pages, generated from stored rows.

The report (`bench.report`) is written for any set of methods and names none; these tables are this
project's documentation, about its own methods and experiments, so they sit above it, beside the
command line.

Each table in ``README.md`` and ``docs/*.md`` that shows results is a `DocTable`: a name, the rows it reads
(``select``) and a pure function of those rows to markdown (``render``). In a page the table sits
between two markers, and everything between them is generated::

    <!-- generated: hinf-lmi-weights -->
    ...
    <!-- end generated -->

`fill` rewrites the text between markers from rows; `stale_blocks` lists the blocks whose text differs
from what the rows give. The pages' rows are the committed store ``docs/data/results.sqlite``
(`DOCS_STORE`); ``python -m bench.doc_tables`` refreshes every page from it, and with
``--check`` only reports the stale blocks (a test runs that check); ``--from STORE`` first replaces
the committed store by a compact copy of ``STORE``. ``python -m bench report
--section NAME --db FILE`` prints one table from any store.

Every block ends with its provenance: how many rows it reads, the commands that computed them (as
stored with each row) and their git revisions.

The tables of docs/problems.md pair each problem's stored ``lqg`` row with its definition: sizes,
sample time and, for a COMPleib plant, its posing (`problems.compleib.posing`, about a minute for all
of them, once per process); a problem without a stored row, or whose row was computed for another
sample time or order, shows a marked cell and the command that computes it.
"""

from __future__ import annotations

import argparse
import functools
import math
import re
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

import problems
from bench.harness.store import Store
from bench.kernel.controller import Controller
from bench.kernel.errors import UnknownNameError
from bench.kernel.scoring import closed_loop
from bench.report.cross_problem import best_costs, compared
from bench.report.margin_tradeoff import (
    RELATIVE_MATCHED,
    matched_table,
    matched_targets,
)
from bench.report.series import is_point, reference_of
from bench.report.tables import markdown_table, short_revision
from problems import compleib
from problems.problem import Problem

Row = dict[str, Any]

#: The results store behind the documentation's tables, relative to the repository root.
DOCS_STORE = "docs/data/results.sqlite"
#: Pages (relative to the repository root) whose generated blocks `main` refreshes.
PAGES = ("README.md", "docs/baselines.md", "docs/problems.md", "docs/rl-search.md", "docs/rollouts.md")

_BEGIN = re.compile(r"^<!-- generated: (?P<name>[a-z0-9-]+) -->$", re.M)
_END = "<!-- end generated -->"


@dataclass(frozen=True)
class DocTable:
    """One generated table.

    Attributes
    ----------
    name : str
        Marker name (``<!-- generated: NAME -->``) and ``--section`` name.
    summary : str
        One line: what the table shows.
    select : callable
        ``row -> bool``: the rows the table reads.
    render : callable
        ``rows -> str``: the markdown table of the selected rows (a pure function).
    """

    name: str
    summary: str
    select: Callable[[Row], bool]
    render: Callable[[list[Row]], str]

    def block(self, rows: Iterable[Row]) -> str:
        """The table of the selected ``rows`` followed by its provenance line."""
        chosen = [r for r in rows if self.select(r)]
        if not chosen:
            return f"No stored rows for `{self.name}` ({self.summary})."
        return self.render(chosen).rstrip() + "\n\n" + provenance(chosen, self.name)


#: A table's provenance names at most this many commands.
_LISTED_COMMANDS = 4


def provenance(rows: Sequence[Row], name: str) -> str:
    """``Rows: N, from `command` (k), ...; git revision abc1234 ...`` for the rows of table ``name``."""
    counts: dict[str, int] = {}
    for r in rows:
        counts[str(r.get("command") or "unknown command")] = counts.get(str(r.get("command") or "unknown command"),
                                                                        0) + 1
    if len(counts) <= _LISTED_COMMANDS:
        commands = "; ".join(f"`{c}`" + (f" ({n})" if len(counts) > 1 else "") for c, n in sorted(counts.items()))
    else:  # the full list is one table of its own
        commands = (f"{len(counts)} commands (`python -m bench report --section store-commands` lists the "
                    f"commands of the whole file)")
    revs = sorted({short_revision(r.get("git_rev")) for r in rows})
    dates = sorted(str(r["date"])[:10] for r in rows if r.get("date"))
    when = f", computed {dates[0]}" + (f" to {dates[-1]}" if dates[-1] != dates[0] else "") if dates else ""
    return (f"*Rows: {len(rows)}, from {commands}; git revision {', '.join(revs)}{when} "
            f"(`python -m bench report --section {name} --db {DOCS_STORE}`).*")


# ---------------------------------------------------------------------------------------------- helpers
def _param(row: Row, name: str) -> Any:
    return (row.get("params") or {}).get(name)


def _info(row: Row, name: str) -> Any:
    return (row.get("info") or {}).get(name)


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _g(value: float, digits: int = 4) -> str:
    """``digits`` significant digits, exponents written short (4.3e7, 1.2e-5); "—" if not finite."""
    if not _finite(value):
        return "—"
    return re.sub(r"e([+-])0*(\d)", lambda m: "e" + ("-" if m[1] == "-" else "") + m[2], f"{value:.{digits}g}")


def _mean_std(values: Sequence[float], digits: int = 4) -> str:
    if not values:
        return "—"
    if len(values) == 1:
        return _g(values[0], digits)
    return f"{_g(statistics.fmean(values), digits)} ± {_g(statistics.stdev(values), 2)}"


def _median(values: Sequence[float], digits: int = 4) -> str:
    return _g(statistics.median(values), digits) if values else "—"


def _value_key(value: Any) -> Any:
    return (0, value) if isinstance(value, (int, float)) else (1, str(value))


def _n3(value: float) -> str:
    """Three significant digits, whole numbers written out from 1000 up (7210, not 7.21e+03)."""
    return f"{value:.0f}" if 1e3 <= abs(value) < 1e9 else f"{value:.3g}"


def _ratio_md(rows: Sequence[Row]) -> str:
    """``J/J_LQG / m_d`` of one cell's row (3 significant digits), ``fail`` or ``unstable``."""
    if not rows:
        return "—"
    row = rows[0]
    if row.get("status") == "skipped":
        return "skipped"
    if row.get("status") != "ok":
        return "fail"
    if not is_point(row):
        return "unstable"
    return f"{_n3(row['cost_ratio'])}/{_n3(row['m_d'])}"


def grid_table(rows: Sequence[Row], parameter: str, problems_: Sequence[str],
               cell: Callable[[Sequence[Row]], str] = _ratio_md) -> str:
    """Problems down, the values of ``parameter`` across, one ``cell`` per (problem, value)."""
    values = sorted({_param(r, parameter) for r in rows}, key=_value_key)
    body = []
    for problem in problems_:
        mine = [r for r in rows if r["problem"] == problem]
        if mine:
            body.append([problem] + [cell([r for r in mine if _param(r, parameter) == v]) for v in values])
    return markdown_table(["problem"] + [f"{v:g}" if isinstance(v, float) else str(v) for v in values], body)


def _is(method: str, problems_: Sequence[str] | None = None, **params: Any) -> Callable[[Row], bool]:
    """A selector: rows of ``method`` (on ``problems_``) whose parameters equal ``params``."""
    def select(row: Row) -> bool:
        if row.get("method") != method or (problems_ is not None and row.get("problem") not in problems_):
            return False
        return all(_param(row, k) == v for k, v in params.items())
    return select


def _swept(method: str, problems_: Sequence[str], parameter: str, values: Sequence[Any],
           **params: Any) -> Callable[[Row], bool]:
    base = _is(method, problems_, **params)
    return lambda row: base(row) and _param(row, parameter) in values


# ------------------------------------------------------------------------------- model-based baselines
_BASELINE_PROBLEMS = ("doyle", "flexible", "two-mass-spring", "boeing747-lateral", "distillation",
                      "spinning-satellite")
_HINF_WEIGHTS = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
_H2HINF_TARGETS = (1.05, 1.1, 1.2, 1.4, 1.7, 2.0, 3.0)
_FRONTIER_TARGETS = (1.05, 1.1, 1.2, 1.3, 1.4, 1.7, 2.0, 3.0, 5.0)


def _youla_convergence(rows: Sequence[Row]) -> str:
    """Targets down; ``youla-frontier`` at each ``n_basis``, then ``structured-frontier`` at each order."""
    targets = sorted({_param(r, "m_d") for r in rows})
    youla = sorted({_param(r, "n_basis") for r in rows if r["method"] == "youla-frontier"})
    orders = sorted({_param(r, "order") for r in rows if r["method"] == "structured-frontier"})

    def cost(cell: Sequence[Row]) -> str:
        if not cell:
            return "—"
        r = cell[0]
        if r.get("status") != "ok" or not is_point(r):
            return "fail"
        miss = r["m_d"] < _param(r, "m_d") * (1 - 1e-4)
        return f"{r['cost_ratio']:.4g}" + (f" (m_d {r['m_d']:.3g})" if miss else "")

    body = []
    for t in targets:
        at = [r for r in rows if _param(r, "m_d") == t]
        body.append([f"m_d >= {t:g}"]
                    + [cost([r for r in at if r["method"] == "youla-frontier" and _param(r, "n_basis") == n])
                       for n in youla]
                    + [cost([r for r in at if r["method"] == "structured-frontier" and _param(r, "order") == o])
                       for o in orders])
    headers = (["target"] + [f"youla n_basis = {n}" for n in youla]
               + [f"structured-frontier order {o}" for o in orders])
    return markdown_table(headers, body)


def _ltr_table(rows: Sequence[Row]) -> str:
    """Problems down; ``J/J_LQG / m_d`` per (form, q) across."""
    keys = sorted({(str(_param(r, "form")), float(_param(r, "q"))) for r in rows})
    body = []
    for problem in ("flexible", "doyle"):
        mine = [r for r in rows if r["problem"] == problem]
        if mine:
            body.append([problem] + [_ratio_md([r for r in mine if (_param(r, "form"), float(_param(r, "q"))) == k])
                                     for k in keys])
    return markdown_table(["problem"] + [f"{form}, q = {q:g}" for form, q in keys], body)


def _matched(problem: str) -> Callable[[list[Row]], str]:
    def render(rows: list[Row]) -> str:
        targets = matched_targets(rows)
        headers = [problem] + [f"m_d >= {f:g} m_d_LQG" if f is not None else f"m_d >= {m:.4g}"
                               for f, m in zip(targets.factors or [None] * len(targets.levels), targets.levels)]
        return markdown_table(headers, matched_table(rows, targets.levels))
    return render


# ------------------------------------------------------------------------------------ model-free search
_PAPER_B = (0.0, 0.1, 0.2, 0.3, 0.4)


def _gain_margin_high(row: Row) -> float:
    value = row.get("gain_margin_high")
    return float(value) if isinstance(value, (int, float)) else math.nan


def _levels_of(rows: Sequence[Row]) -> list[tuple[tuple[str, str], float, list[Row]]]:
    groups: dict[tuple[tuple[str, str], float], list[Row]] = {}
    for r in rows:
        search = (str(_param(r, "perturbation")), str(_param(r, "step_rule")))
        groups.setdefault((search, float(_param(r, "b"))), []).append(r)
    order = {"episode": 0, "support": 1}
    return [(k[0], k[1], v) for k, v in sorted(groups.items(), key=lambda kv: (order.get(kv[0][0][0], 2),
                                                                               kv[0][0][1], kv[0][1]))]


def trials_table(rows: Sequence[Row]) -> str:
    """Per search configuration and level ``b``: the trials' cost and margins, how the search went, and
    how the trials do over the whole perturbation set they trained against."""
    body = []
    for (mode, rule), b, group in _levels_of(rows):
        good = [r for r in group if is_point(r)]
        ratios = [float(r["cost_ratio"]) for r in good]
        m_d = [float(r["m_d"]) for r in good]
        failed = len(group) - len(good)
        trials = f"{len(group)}" + (f" ({failed} failed or unstable)" if failed else "")
        spread = f"{_mean_std(m_d)} ({_g(min(m_d))} .. {_g(max(m_d))})" if m_d else "—"
        pm_small = sum(1 for r in good if _finite(r.get("phase_margin_deg")) and r["phase_margin_deg"] < 3)
        starts = sum(1 for r in good if _info(r, "best_is_start"))
        finite = [_info(r, "chains_finite_at_end") for r in good if _info(r, "chains_started") is not None]
        started = [_info(r, "chains_started") for r in good if _info(r, "chains_started") is not None]
        chains = f"{_median(finite, 6)} / {_median(started, 6)}" if started else "—"
        support = "—"
        expected = "—"
        if b > 0:
            stable = [r for r in good if r.get("stable_over_support") is True]
            support = f"{len(stable)}/{len(group)}"
            e = [float(r["cost_expected"]) / float(r["lqg_cost"]) for r in stable
                 if _finite(r.get("cost_expected")) and _finite(r.get("lqg_cost"))]
            expected = f"{_median(e)}; {_g(min(e))}" if e else "—"
        seconds = [float(r["synthesis_time"]) + float(r.get("score_time") or 0.0) for r in group
                   if _finite(r.get("synthesis_time"))]
        body.append([mode, rule, f"{b:g}", trials, _mean_std(ratios), spread,
                     _median([_gain_margin_high(r) for r in good]), str(pm_small), str(starts), chains, support,
                     expected, _median(seconds, 2)])
    headers = ["perturbation", "step rule", "b", "trials", "cost / J_LQG", "m_d mean ± std (min .. max)",
               "upper GM (median)", "PM < 3 deg", "best is a starting draw",
               "chains finite at end / started (median)", "stable over support",
               "E[J]/J_LQG over support (median of stable; best)", "s per trial (median)"]
    return markdown_table(headers, body)


def paper_summary(rows: Sequence[Row]) -> str:
    """The seed's sweep at a glance: per ``b``, the sampled search's cost and margin, how many trials
    are stable over the whole support, and the knob's exact optimum (``perturbation=support``)."""
    ref = reference_of(rows)
    body = [["LQG (optimal)", "1", _g(ref.m_d, 5) if ref else "—", "—", "—", "—"]]
    for b in sorted({float(_param(r, "b")) for r in rows if r["method"] == "rl-search"}):
        at = [r for r in rows if r["method"] == "rl-search" and float(_param(r, "b")) == b]
        sampled = [r for r in at if _param(r, "perturbation") == "episode" and is_point(r)]
        support = [r for r in at if _param(r, "perturbation") == "support" and is_point(r)]
        n_sampled = sum(1 for r in at if _param(r, "perturbation") == "episode")
        stable = [r for r in sampled if r.get("stable_over_support") is True]
        e = [float(r["cost_expected"]) / float(r["lqg_cost"]) for r in stable if _finite(r.get("cost_expected"))]
        e_opt = [float(r["cost_expected"]) / float(r["lqg_cost"]) for r in support if _finite(r.get("cost_expected"))]
        optimum = (f"{_median(e_opt)}, {_median([float(r['m_d']) for r in support])}" if b > 0 and e_opt else
                   (f"{_median([float(r['cost_ratio']) for r in support])}, "
                    f"{_median([float(r['m_d']) for r in support])}" if support else "—"))
        body.append([f"{b:g}", _mean_std([float(r["cost_ratio"]) for r in sampled]),
                     _mean_std([float(r["m_d"]) for r in sampled]),
                     f"{len(stable)} / {n_sampled}" if b > 0 else "—", _median(e) if b > 0 else "—", optimum])
    headers = ["b", "cost / J_LQG (mean ± std)", "disk gain margin m_d (mean ± std)",
               "stable for every gain in [1-b, 1+b]", "E[J] / J_LQG over [1-b, 1+b] (median of those)",
               "the knob's optimum: E[J] / J_LQG, m_d (`perturbation=support`, median)"]
    return markdown_table(headers, body)


def _paper(problem: str, **params: Any) -> Callable[[Row], bool]:
    search = _is("rl-search", (problem,), **params)
    return lambda row: search(row) or (row.get("method") == "lqg" and row.get("problem") == problem)


def _search_rows(select: Callable[[Row], bool]) -> Callable[[Row], bool]:
    return lambda row: select(row) and row.get("method") == "rl-search"


def annealed_table(rows: Sequence[Row]) -> str:
    """``rl-search`` from annealed chains (problems without a seed box) at each ``b``."""
    body = []
    for problem in sorted({r["problem"] for r in rows}):
        for r in sorted((r for r in rows if r["problem"] == problem), key=lambda r: (float(_param(r, "b")),
                                                                                     r["seed"])):
            ok = is_point(r)
            steps = _info(r, "annealing_steps")
            body.append([problem, str(_info(r, "parametrisation") or "—"), f"{float(_param(r, 'b')):g}",
                         str(r["seed"]), _g(r["cost_ratio"]) if ok else str(r["status"]),
                         _g(r["m_d"]) if ok else "—", str(steps) if steps is not None else "—",
                         _g(float(r.get("synthesis_time") or math.nan), 2)])
    return markdown_table(["problem", "policy form", "b", "seed", "cost / J_LQG", "m_d", "annealing steps",
                           "synthesis (s)"], body)


def _compleib_search(rows: Sequence[Row]) -> str:
    body = []
    for b in sorted({float(_param(r, "b")) for r in rows}):
        at = [r for r in rows if float(_param(r, "b")) == b]
        good = [r for r in at if is_point(r)]
        missing = sorted(r["problem"] for r in at if not is_point(r))
        seconds = sum(float(r["synthesis_time"]) for r in at if _finite(r.get("synthesis_time")))
        body.append([f"{b:g}", f"{len(good)} of {len(at)}" + (f" (not {', '.join(missing)})" if missing else ""),
                     _median([float(r["cost_ratio"]) for r in good]), _median([float(r["m_d"]) for r in good]),
                     f"{seconds:.0f}"])
    return markdown_table(["b", "stabilising controllers", "cost / J_LQG (median)", "m_d (median)",
                           "synthesis time, all plants (s)"], body)


def _is_compleib(row: Row) -> bool:
    return row.get("problem") in compleib.NAMES


@functools.lru_cache(maxsize=1)
def _small_compleib() -> frozenset[str]:
    return frozenset(compleib.small_names())


def _is_small_compleib(row: Row) -> bool:
    """A row of a COMPleib plant of order <= 20 (the ``compleib-small`` suite; the larger plants hold only
    their ``lqg`` rows, which the catalog of docs/problems.md reads)."""
    return row.get("problem") in _small_compleib()


def target_comparison(rows: Sequence[Row]) -> str:
    """Per problem and absolute target ``m_d``: ``rl-robust`` (mean ± std over seeds) beside
    ``structured-frontier`` at the same target and the cheapest ``rl-search`` trial with that margin."""
    body = []
    targets = sorted({_param(r, "m_d") for r in rows if r["method"] == "rl-robust"})
    for problem in sorted({r["problem"] for r in rows}):
        mine = [r for r in rows if r["problem"] == problem]
        for t in targets:
            robust = [r for r in mine if r["method"] == "rl-robust" and _param(r, "m_d") == t]
            met = [r for r in robust if is_point(r) and r["m_d"] >= t * (1 - 1e-9)]
            frontier = [float(r["cost_ratio"]) for r in mine if r["method"] == "structured-frontier"
                        and _param(r, "m_d") == t and is_point(r)]
            search = [float(r["cost_ratio"]) for r in mine if r["method"] == "rl-search" and is_point(r)
                      and r["m_d"] >= t]
            body.append([problem, f"{t:g}", f"{len(met)}/{len(robust)}",
                         _mean_std([float(r["cost_ratio"]) for r in met]), _g(min(frontier)) if frontier else "—",
                         _g(min(search)) if search else "—"])
    return markdown_table(["problem", "target m_d", "rl-robust trials meeting it", "rl-robust J/J_LQG",
                           "structured-frontier J/J_LQG", "cheapest rl-search trial with m_d >= target"], body)


def _target_rows(row: Row) -> bool:
    if row.get("problem") not in ("doyle", "flexible"):
        return False
    if row.get("method") == "rl-robust":
        return _param(row, "m_d") in (1.2, 1.4) and _param(row, "oracle") == "exact"
    if row.get("method") == "structured-frontier":
        return _param(row, "m_d") in (1.2, 1.4)
    return row.get("method") == "rl-search"


def reach_table(rows: Sequence[Row]) -> str:
    """Per series: on how many of the compared plants it reaches each relative target."""
    comp = compared(rows)
    counts = {t: best_costs(rows, t) for t in RELATIVE_MATCHED}
    body = []
    for series in sorted(comp.series):
        cells = [series]
        for t in RELATIVE_MATCHED:
            reached = [p for p, best in counts[t].items() if math.isfinite(best.get(series, math.inf))]
            cells.append(str(len(reached)))
        body.append(cells)
    return (f"Plants compared: {len(comp.problems)}.\n\n"
            + markdown_table(["series"] + [f"reaches m_d >= {t:g} m_d_LQG" for t in RELATIVE_MATCHED], body))


# The knob's own objective: gradient search, pure random search at equal oracle use, and the gradient search
# on the exact expectation over the support (benchmarks/knob_search.py plans the random-search cells).
PAPER_BUDGETS: Mapping[str, Mapping[str, int]] = {"doyle": {"n_init": 30000, "n_steps": 100},
                                                  "flexible": {"n_init": 10000, "n_steps": 1000}}
KNOB_SEARCHES = ("gradient", "random", "support")


def knob_search(row: Row) -> str | None:
    """Which of `KNOB_SEARCHES` a stored ``rl-search`` row is (None for other configurations): the paper
    suite's sampled search, pure random search (``n_steps=0``, sampled), or the paper suite's support mode."""
    params, paper = row.get("params") or {}, PAPER_BUDGETS.get(row.get("problem"))
    if row.get("method") != "rl-search" or paper is None or params.get("step_rule") != "backtracking":
        return None
    if params.get("perturbation") == "episode" and params.get("n_steps") == 0:
        return "random"
    if params.get("n_init") != paper["n_init"] or params.get("n_steps") != paper["n_steps"]:
        return None
    return {"episode": "gradient", "support": "support"}.get(params.get("perturbation"))


def level_of(row: Row) -> float:
    """The row's perturbation level ``b`` (the largest channel's for per-channel levels)."""
    b = _param(row, "b")
    return float(max(b)) if isinstance(b, (list, tuple)) else float(b)


def knob_objective(row: Row) -> float:
    """``E[J]/J_LQG`` over the support (the nominal ratio at ``b = 0``), infinite unless stable on all of it."""
    if row.get("status") != "ok" or not row.get("stable"):
        return math.inf
    if level_of(row) == 0.0:
        return float(row["cost_ratio"])
    if row.get("stable_over_support") is not True:
        return math.inf
    return float(row["cost_expected"]) / float(row["lqg_cost"])


def knob_groups(rows: Iterable[Row]) -> dict[tuple[str, float], dict[str, list[Row]]]:
    """``{(problem, b): {search: rows}}`` of the rows `knob_search` recognises (skipped rows left out)."""
    out: dict[tuple[str, float], dict[str, list[Row]]] = {}
    for r in rows:
        kind = knob_search(r)
        if kind is not None and r.get("status") != "skipped":
            out.setdefault((r["problem"], level_of(r)), {}).setdefault(kind, []).append(r)
    return out


def knob_table(rows: Sequence[Row]) -> str:
    """Per problem and ``b``: each search's evaluations, trials stable over the support, and the median
    and best knob objective (`knob_objective`)."""
    body = []
    for (problem, b), kinds in sorted(knob_groups(rows).items()):
        cells: dict[str, list[str]] = {"evals": [], "stable": [], "median": [], "best": []}
        for kind in KNOB_SEARCHES:
            group = kinds.get(kind, [])
            values = [knob_objective(r) for r in group]
            finite = [v for v in values if math.isfinite(v)]
            evals = [float(r["oracle_evaluations"]) for r in group if _finite(r.get("oracle_evaluations"))]
            cells["evals"].append(_median(evals, 2) if evals else "—")
            cells["stable"].append(f"{len(finite)}/{len(group)}" if group else "—")
            cells["median"].append(("inf" if values and not math.isfinite(statistics.median(values))
                                    else _median(values)) if values else "—")
            cells["best"].append(_g(min(finite)) if finite else "—")
        body.append([problem, f"{b:g}"] + [" / ".join(cells[k]) for k in ("evals", "stable", "median", "best")])
    names = " / ".join(KNOB_SEARCHES)
    return markdown_table(["problem", "b", f"evaluations ({names})", f"stable over support ({names})",
                           f"median E[J]/J_LQG ({names})", f"best E[J]/J_LQG ({names})"], body)


# -------------------------------------------------------------------------------------------- rollouts
def rollout_table(rows: Sequence[Row]) -> str:
    """Exact-gradient search against rollout-based search on the same problem, per budget and ``b``."""
    groups: dict[tuple[str, float], list[Row]] = {}
    for r in rows:
        budget = (f"{r['method']}" if r["method"] == "rl-search"
                  else f"{r['method']}, {_param(r, 'n_init')} inits x {_param(r, 'n_steps')} steps")
        groups.setdefault((budget, float(_param(r, "b"))), []).append(r)
    body = []
    for (budget, b), group in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        good = [r for r in group if is_point(r)]
        ratios = [float(r["cost_ratio"]) for r in good]
        # a rollout method uses environment steps; an exact-oracle method, policy-cost evaluations
        steps = [float(r["oracle_steps"]) for r in group if _finite(r.get("oracle_steps")) and r["oracle_steps"] > 0]
        evals = [float(r["evaluations"]) for r in group if _finite(r.get("evaluations"))]
        used = (f"{_median(steps, 2)} steps" if steps else
                f"{_median(evals, 2)} exact cost evaluations" if evals else "—")
        seconds = [float(r["synthesis_time"]) for r in group if _finite(r.get("synthesis_time"))]
        body.append([budget, f"{b:g}", f"{len(good)}/{len(group)}",
                     f"{_mean_std(ratios)} ({_median(ratios)})", _mean_std([float(r['m_d']) for r in good]),
                     used, _median(seconds, 2)])
    return markdown_table(["method, budget", "b", "stable trials", "cost / J_LQG mean ± std (median)",
                           "m_d mean ± std", "environment use per trial (median)", "s per trial (median)"], body)


def _rollout_rows(row: Row) -> bool:
    if row.get("problem") != "doyle" or row.get("seed") not in range(5):
        return False
    b = _param(row, "b")
    if row.get("method") == "rl-search":
        return b in (0.0, 0.4) and _param(row, "n_init") == 10000 and _param(row, "perturbation") == "episode" \
            and _param(row, "step_rule") == "backtracking"
    return row.get("method") == "rl-rollout" and b in (0.0, 0.4)


def commands_table(rows: Sequence[Row]) -> str:
    """The commands behind the rows, in the order they were first run, with their row counts."""
    first: dict[str, str] = {}
    counts: dict[str, dict[str, int]] = {}
    for r in rows:
        command = str(r.get("command") or "unknown command")
        first[command] = min(first.get(command, str(r.get("date") or "")), str(r.get("date") or ""))
        status = counts.setdefault(command, {})
        status[str(r.get("status"))] = status.get(str(r.get("status")), 0) + 1
    body = [[f"`{c}`", str(sum(counts[c].values())),
             ", ".join(f"{n} {k}" for k, n in sorted(counts[c].items()))] for c in sorted(first, key=first.get)]
    return markdown_table(["command", "rows", "statuses"], body)


# ------------------------------------------------------------------------------------------- problems
#: The problems that are not COMPleib plants, in the order docs/problems.md describes them.
_TEXTBOOK = ("doyle", "flexible", "two-mass-spring", "distillation", "spinning-satellite", "boeing747-lateral")
#: The problems whose ``Ts`` was chosen from the LQG loop's fastest pole (the seed's two have the seed's).
_SAMPLED = _TEXTBOOK[2:]
#: Time unit of each problem that does not count in seconds.
_TIME_UNIT: Mapping[str, str] = {"distillation": "min"}
#: Cell of a problem without a stored LQG row, and of one whose row was computed for another posing.
NO_ROW, STALE_ROW = "no row", "stale row"


def is_lqg_reference(row: Row) -> bool:
    """Whether ``row`` is a problem's reference: method ``lqg``, status ok, seed 0."""
    return row.get("method") == "lqg" and row.get("status") == "ok" and row.get("seed") == 0


def lqg_rows(rows: Iterable[Row]) -> dict[str, Row]:
    """``{problem: row}`` of the `is_lqg_reference` rows (the latest, where a problem has several)."""
    chosen = sorted((r for r in rows if is_lqg_reference(r)), key=lambda r: str(r.get("date") or ""))
    return {r["problem"]: r for r in chosen}


def fits(row: Row, problem: Problem) -> bool:
    """Whether ``row`` was computed on ``problem`` as it is posed now (same order and sample time).

    Parameters
    ----------
    row : dict
        A stored row with its ``controller`` record.
    problem : problems.Problem
        The problem the row names.

    Returns
    -------
    bool
        False where the row's plant order or its controller's sample time differ from the problem's.
    """
    controller = row.get("controller") or {}
    order = row.get("problem_order")
    return ((order is None or order == problem.n_states)
            and math.isclose(float(controller.get("dt", problem.Ts)), problem.Ts, rel_tol=1e-9))


def _reference_or_mark(found: Mapping[str, Row], name: str, problem: Problem) -> Row | str:
    row = found.get(name)
    if row is None:
        return NO_ROW
    return row if fits(row, problem) else STALE_ROW


def missing_note(missing: Sequence[str], stale: Sequence[str] = ()) -> str:
    """The line under a table naming the problems without a usable ``lqg`` row and the command that adds
    them ("" where there are none)."""
    if not missing and not stale:
        return ""
    parts = []
    if missing:
        parts.append(f"no stored `lqg` row (status ok, seed 0) for {', '.join(f'`{n}`' for n in missing)}")
    if stale:
        parts.append(f"the `lqg` rows of {', '.join(f'`{n}`' for n in stale)} were computed for another "
                     f"sample time or order (`{STALE_ROW}`; add `--force` to recompute them)")
    text, names = "; ".join(parts), ",".join([*missing, *stale])
    return (f"*{text[0].upper() + text[1:]}: `python -m bench run --db {DOCS_STORE} --problems {names} "
            f"--methods lqg` computes them.*")


def _marked(found: Mapping[str, Row | str]) -> tuple[list[str], list[str]]:
    return ([n for n, r in found.items() if r == NO_ROW], [n for n, r in found.items() if r == STALE_ROW])


def catalog_row(name: str, reference: Row | str) -> list[str]:
    """The catalog line of problem ``name``: sizes, ``Ts`` and why, noise and weights, cross terms and
    regularisations from its definition (a COMPleib plant's `problems.compleib.posing`), then ``J_LQG``
    and ``m_d`` of its stored ``reference`` row (or the mark `NO_ROW` / `STALE_ROW` in their place)."""
    p = problems.get(name)
    cross = ", ".join(k for k, v in (("N", p.N), ("S", p.S)) if np.any(v)) or "—"
    if name in compleib.NAMES:
        posing = compleib.posing(name)
        why = f"{compleib.STEP:g}/omega, omega = {_g(posing.omega, 3)} rad/s ({posing.omega_from})"
        noise, regularised = "rule (problems.compleib)", posing.regularisations()
    else:
        why, noise, regularised = "see the problem's notes", "per problem (notes)", "—"
    scores = ([reference] * 2 if isinstance(reference, str)
              else [_g(reference["cost"]), _g(reference["m_d"])])
    return [f"`{name}`", f"{p.n_states} / {p.n_inputs} / {p.n_outputs}", f"{p.Ts:g} {_TIME_UNIT.get(name, 's')}",
            why, noise, cross, regularised, *scores]


def not_posed_list() -> str:
    """The COMPleib plants that are not posed (`problems.compleib.NOT_POSED`), one bullet each, with why."""
    return "COMPleib plants not posed:\n\n" + "\n".join(
        f"- `{name}` ({compleib.load(name).n_states} states): {why}." for name, why in compleib.NOT_POSED.items())


def catalog_table(rows: Sequence[Row], names: Sequence[str]) -> str:
    """One `catalog_row` per problem of ``names``, the problems without a usable ``lqg`` row, then the
    COMPleib plants that are not posed.

    Parameters
    ----------
    rows : sequence of dict
        Stored rows; the `is_lqg_reference` ones give ``J_LQG`` and ``m_d``.
    names : sequence of str
        The problems, in table order (the page's table: ``problems.names()``).

    Returns
    -------
    str
        Markdown. The descriptive columns are computed from the problem definitions, which poses every
        COMPleib plant named (about a minute for all of them, once per process).
    """
    found = lqg_rows(rows)
    marks = {n: _reference_or_mark(found, n, problems.get(n)) for n in names}
    headers = ["name", "n / m / p", "Ts", "why this Ts", "noise and weights", "cross terms", "regularisations",
               "J_lqg", "m_d (LQG)"]
    parts = [markdown_table(headers, [catalog_row(n, marks[n]) for n in names]),
             missing_note(*_marked(marks)), not_posed_list()]
    return "\n\n".join(part for part in parts if part)


def _g_inf(value: float, digits: int) -> str:
    """`_g`, with an infinite margin written ``inf`` (no gain or phase change reaches the limit)."""
    return "inf" if value == math.inf else _g(value, digits)


def reference_table(rows: Sequence[Row]) -> str:
    """Per problem that is not a COMPleib plant: its optimal LQG loop's cost, disk margins (all channels
    and loop at a time), classical margins and closed-loop spectral radius, from its ``lqg`` row."""
    found = lqg_rows(rows)
    body = []
    marks = {n: _reference_or_mark(found, n, problems.get(n)) for n in _TEXTBOOK}
    for name, r in marks.items():
        if isinstance(r, str):
            body.append([f"`{name}`"] + [r] * 7)
            continue
        body.append([f"`{name}`", _g(r["cost"], 6), _g(r["alpha"], 6), _g(r["m_d"], 6),
                     ", ".join(_g(a, 6) for a in r["alpha_loop"]),
                     f"[{_g(r['gain_margin_low'], 4)}, {_g_inf(r['gain_margin_high'], 6)}]",
                     _g_inf(r["phase_margin_deg"], 4), f"{r['spectral_radius']:.6f}"])
    headers = ["name", "J_lqg", "alpha (all channels)", "m_d", "loop-at-a-time alpha", "classical GM",
               "classical PM (deg)", "closed-loop spectral radius"]
    return "\n\n".join(part for part in (markdown_table(headers, body), missing_note(*_marked(marks))) if part)


def fastest_pole(problem: Problem, controller: Controller) -> complex:
    """The closed-loop pole of ``problem`` under ``controller`` with the largest ``-Re s``.

    Parameters
    ----------
    problem : problems.Problem
        The plant, sampled at ``problem.Ts``.
    controller : Controller
        A controller at the same sample time.

    Returns
    -------
    complex
        ``s = log(z) / Ts`` of the closed-loop eigenvalue ``z`` whose ``s`` has the largest ``-Re s``
        (of a complex pair, the one with ``Im s > 0``), in rad per time unit of ``Ts``.
    """
    z = np.linalg.eigvals(closed_loop(problem, controller).Acl).astype(complex)
    s = np.log(z) / problem.Ts
    fastest = float(np.max(-s.real))
    return complex(max(s[-s.real >= fastest * (1 - 1e-9)], key=lambda v: v.imag))


def _pole_text(s: complex, unit: str) -> str:
    imag = f" {'+' if s.imag > 0 else '-'} {abs(s.imag):.3f}j" if abs(s.imag) >= 5e-4 else ""
    return f"{s.real:.3f}{imag} rad/{unit}"


def sample_time_table(rows: Sequence[Row]) -> str:
    """Per problem whose ``Ts`` was chosen from its LQG loop (`_SAMPLED`): the fastest closed-loop pole of
    the stored LQG controller (`fastest_pole`), its time constant ``tau = 1/max(-Re s)`` and ``Ts / tau``."""
    found = lqg_rows(rows)
    body = []
    marks = {}
    for name in _SAMPLED:
        p, unit = problems.get(name), _TIME_UNIT.get(name, "s")
        marks[name] = r = _reference_or_mark(found, name, p)
        if isinstance(r, str):
            body.append([f"`{name}`", r, r, f"{p.Ts:g} {unit}", r])
            continue
        s = fastest_pole(p, Controller.from_dict(r["controller"]))
        tau = -1.0 / s.real
        body.append([f"`{name}`", _pole_text(s, unit), f"{tau:.3f} {unit}", f"{p.Ts:g} {unit}",
                     f"{p.Ts / tau:.3f}"])
    table = markdown_table(["name", "fastest closed-loop s", "tau", "Ts", "Ts / tau"], body)
    return "\n\n".join(part for part in (table, missing_note(*_marked(marks))) if part)


# ------------------------------------------------------------------------------------------- registry
def _tables() -> dict[str, DocTable]:
    paper_doyle = dict(n_init=30000, n_steps=100)
    paper_flexible = dict(n_init=10000, n_steps=1000)
    tables = [
        DocTable("paper-doyle-summary", "Doyle, the seed's sweep at its budget, and the knob's exact optimum",
                 _paper("doyle", step_rule="backtracking", **paper_doyle), paper_summary),
        DocTable("paper-flexible-summary", "the flexible system, the seed's sweep and the knob's exact optimum",
                 _paper("flexible", step_rule="backtracking", **paper_flexible), paper_summary),
        DocTable("paper-doyle-trials", "Doyle, the paper suite's trials per level",
                 _search_rows(_is("rl-search", ("doyle",), step_rule="backtracking", **paper_doyle)), trials_table),
        DocTable("paper-flexible-trials", "the flexible system, the paper suite's trials per level",
                 _search_rows(_is("rl-search", ("flexible",), step_rule="backtracking", **paper_flexible)),
                 trials_table),
        DocTable("paper-seed-doyle-trials", "Doyle, Algorithm 1 as printed beside the default search",
                 lambda r: _is("rl-search", ("doyle",), perturbation="episode", **paper_doyle)(r),
                 trials_table),
        DocTable("rl-search-annealed", "rl-search from annealed chains on the problems without a search box",
                 lambda r: (_is("rl-search", ("two-mass-spring", "boeing747-lateral", "distillation",
                                               "spinning-satellite"), n_init=8, n_steps=500,
                                step_rule="backtracking", perturbation="episode")(r)
                            and _param(r, "b") in (0.0, 0.4)), annealed_table),
        DocTable("rl-search-compleib", "rl-search on the COMPleib plants of order <= 20, per b",
                 lambda r: r.get("method") == "rl-search" and _is_compleib(r) and r.get("status") != "skipped",
                 _compleib_search),
        DocTable("rollout-budgets", "exact gradients against rollouts on Doyle, seeds 0-4", _rollout_rows,
                 rollout_table),
        DocTable("ltr-limits", "ltr near the recovery limit and at q = 1000, delayed and current form",
                 _swept("ltr", ("flexible", "doyle"), "q", (1000.0, 100000.0)),
                 lambda rows: _ltr_table(rows)),
        DocTable("hinf-lmi-weights", "hinf-lmi J/J_LQG / m_d against the weight, delayed form",
                 _swept("hinf-lmi", _BASELINE_PROBLEMS[:4], "weight", _HINF_WEIGHTS, form="delayed"),
                 lambda rows: grid_table(rows, "weight", _BASELINE_PROBLEMS)),
        DocTable("h2hinf-lmi-targets", "h2hinf-lmi J/J_LQG / m_d against the absolute target m_d, delayed form",
                 _swept("h2hinf-lmi", _BASELINE_PROBLEMS, "m_d", _H2HINF_TARGETS, form="delayed"),
                 lambda rows: grid_table(rows, "m_d", _BASELINE_PROBLEMS)),
        DocTable("structured-frontier-targets", "structured-frontier J/J_LQG / m_d against the target m_d",
                 _swept("structured-frontier", ("doyle", "flexible"), "m_d", _FRONTIER_TARGETS),
                 lambda rows: grid_table(rows, "m_d", ("doyle", "flexible"))),
        DocTable("youla-convergence-doyle", "Doyle, J/J_LQG at m_d >= 1.2 and 1.4 against the discretisation",
                 lambda r: (_swept("youla-frontier", ("doyle",), "m_d", (1.2, 1.4))(r)
                            or _swept("structured-frontier", ("doyle",), "m_d", (1.2, 1.4))(r)),
                 _youla_convergence),
    ]
    tables += [
        DocTable("store-commands", "the commands behind the documentation's results file", lambda r: True,
                 commands_table),
        DocTable("knob-search", "gradient search, random search at equal evaluations, and the support mode",
                 lambda r: knob_search(r) is not None, knob_table),
        DocTable("rl-robust-targets", "rl-robust at absolute targets beside structured-frontier and rl-search",
                 _target_rows, target_comparison),
        DocTable("compleib-reach", "COMPleib plants of order <= 20: how often each series reaches each target",
                 _is_small_compleib, reach_table),
    ]
    tables += [
        DocTable("problem-catalog", "every registered problem: sizes, Ts, posing, and the LQG loop's cost and m_d",
                 is_lqg_reference, lambda rows: catalog_table(rows, problems.names())),
        DocTable("lqg-reference", "the LQG loop's cost and margins on the problems that are not COMPleib plants",
                 lambda r: is_lqg_reference(r) and r.get("problem") in _TEXTBOOK, reference_table),
        DocTable("sample-times", "the LQG loop's fastest pole against Ts, where Ts was chosen from it",
                 lambda r: is_lqg_reference(r) and r.get("problem") in _SAMPLED, sample_time_table),
    ]
    for problem in ("doyle", "flexible"):
        tables.append(DocTable(f"matched-{problem}", f"{problem}: lowest J/J_LQG at matched disk gain margin",
                               lambda r, p=problem: r.get("problem") == p,
                               _matched(problem)))
    return {t.name: t for t in tables}


#: Every generated table, by name.
TABLES: Mapping[str, DocTable] = _tables()


def get(name: str) -> DocTable:
    """The table called ``name`` (`UnknownNameError` lists the known ones)."""
    if name not in TABLES:
        raise UnknownNameError("section", name, list(TABLES))
    return TABLES[name]


def blocks(text: str) -> list[tuple[str, int, int]]:
    """``(name, start, end)`` of each generated block of ``text``: the span between its two markers."""
    found = []
    for match in _BEGIN.finditer(text):
        end = text.find(_END, match.end())
        if end < 0:
            raise ValueError(f"generated block {match['name']!r} has no {_END!r}")
        found.append((match["name"], match.end(), end))
    return found


def fill(text: str, rows: Sequence[Row]) -> str:
    """``text`` with every generated block rewritten from ``rows``."""
    out, last = [], 0
    for name, start, end in blocks(text):
        out += [text[last:start], "\n", get(name).block(rows), "\n"]
        last = end
    return "".join(out) + text[last:]


def stale_blocks(text: str, rows: Sequence[Row]) -> list[str]:
    """Names of the blocks of ``text`` that differ from what ``rows`` generate."""
    return [name for name, start, end in blocks(text)
            if text[start:end].strip() != get(name).block(rows).strip()]


def main(argv: Sequence[str] | None = None) -> int:
    """Refresh (or, with ``--check``, verify) the generated blocks of the pages in `PAGES`."""
    # The store is opened here, at the edge; the functions above are pure.
    ap = argparse.ArgumentParser(prog="python -m bench.doc_tables", description=main.__doc__)
    ap.add_argument("--root", default=".", help="repository root (default: the current folder)")
    ap.add_argument("--db", default=None, help=f"results store (default ROOT/{DOCS_STORE})")
    ap.add_argument("--check", action="store_true", help="only list stale blocks; exit 1 if any")
    ap.add_argument("--from", dest="source", default=None, metavar="STORE",
                    help=f"first replace ROOT/{DOCS_STORE} by a compact copy of STORE")
    args = ap.parse_args(argv)
    root = Path(args.root)
    if args.source is not None:
        with Store(args.source, readonly=True) as source:
            print(f"wrote {source.copy_to(root / DOCS_STORE)}")
    with Store(args.db or root / DOCS_STORE, readonly=True) as store:
        store.check()
        rows = store.rows()
    stale = []
    for page in PAGES:
        path = root / page
        text = path.read_text(encoding="utf-8")
        if args.check:
            stale += [f"{page}: {name}" for name in stale_blocks(text, rows)]
        else:
            new = fill(text, rows)
            if new != text:
                path.write_text(new, encoding="utf-8")
                print(f"updated {page}")
    for line in stale:
        print(f"stale: {line}", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
