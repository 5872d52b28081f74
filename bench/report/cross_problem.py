"""Across problems: best cost at margins relative to each plant's LQG margin, and performance profiles.

Targets. A plant's LQG controller can have ``m_d`` anywhere from about 1.001 to above 30, so a
fixed margin level says little across plants. Every problem is compared at its own targets
``m_d >= m_d_LQG x t`` for ``t`` in `bench.report.margin_tradeoff.RELATIVE_MATCHED`, with
``m_d_LQG`` the ``lqg_m_d`` stored with its rows. Only problems whose rows store that reference
are compared (the others are listed); with fewer than two, the section says so in one line.

Series. Series are formed as everywhere in the report (`bench.report.series.series_of`). The
reference series (``series.reference``: the LQG controller, whose margin *is* ``m_d_LQG``) is left
out: it never meets a target above 1. A series with no scored controller at the target on a problem
(none with that margin, all failed, skipped, or not run there) fails that problem.

Layout. A table with one column per (series, target) would be far too wide for many series, so:

1. one table of the problems, a row each: plant order (``problem_order``, ``—`` where the rows
   predate that column), ``m_d_LQG``, the largest ``m_d`` of any scored controller (also as a
   multiple of ``m_d_LQG``) and the series that reached it;
2. one table per relative target, rows problems, columns series: the lowest ``J / J_LQG`` of the
   series with at least that margin (``—`` where none), the lowest of the row in bold. Where the
   series columns do not fit in `WIDTH` characters of markdown, they are split over several tables
   that repeat the problem column, so each stays readable in the source and rendered;
3. the performance profiles (below): one figure with a panel per target, and one table of
   ``P_s(tau)`` at `TAUS`, a row per (target, series).

Performance profiles (Dolan & Moré, "Benchmarking optimization software with performance
profiles", Math. Programming 91:201-213, 2002). For target ``t``, problem ``p`` and series ``s``:
the cost ``r_{p,s}`` is the lowest ``J / J_LQG`` of ``s`` on ``p`` with ``m_d >= m_d_LQG(p) x t``
(``inf`` where ``s`` has none: a failure); the performance ratio is
``rho_{p,s} = r_{p,s} / min_s' r_{p,s'}``; the profile is ``P_s(tau)`` = the fraction of problems
with ``rho_{p,s} <= tau``. As in Dolan & Moré the denominator is every problem of the set (all
compared problems), so ``P_s(inf)`` ("ever") is the fraction of problems where ``s`` meets the
target at all. A problem where no series meets the target has no best: ``rho = inf`` for every
series there (it counts in the denominator as a failure of all), and the section lists it.
``P_s(1)`` is the fraction of problems where ``s`` is the cheapest (ties count for each).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from bench.report.margin_tradeoff import (
    RELATIVE_MATCHED,
    LargestMargin,
    best_at_margin,
    largest_margin,
    points,
    series_colours,
)
from bench.report.series import finest, order_of, reference_of, series_of
from bench.report.tables import by_problem, markdown_table

#: Values of tau at which the profile table gives ``P_s(tau)`` (``inf``: "ever", the target met at all).
TAUS: tuple[float, ...] = (1.0, 1.1, 1.5, 2.0, 4.0, math.inf)
#: Widest markdown line the per-target tables aim for (series columns are split over tables beyond it).
WIDTH = 120
#: File name of the profiles figure in the figures folder.
FIGURE = "performance_profiles.png"

Profile = dict[str, tuple[np.ndarray, np.ndarray]]


# --------------------------------------------------------------------------- the comparison's data
@dataclass(frozen=True)
class Compared:
    """The problems and series the cross-problem comparison covers.

    Attributes
    ----------
    problems : dict
        ``{problem: rows}`` of the problems whose rows store an LQG reference, by name.
    lqg_m_d : dict
        ``{problem: m_d_LQG}``.
    series : tuple of str
        Labels of the non-reference series with a row on any of these problems, sorted.
    left_out : tuple of str
        Problems with rows but no stored reference.
    reference_only : tuple of str
        Problems whose only rows are the reference's (nothing to compare with it).
    """

    problems: dict[str, list[dict[str, Any]]]
    lqg_m_d: dict[str, float]
    series: tuple[str, ...]
    left_out: tuple[str, ...]
    reference_only: tuple[str, ...] = ()


def compared(rows: Iterable[dict[str, Any]]) -> Compared:
    """The problems (those with a stored LQG reference and a row of another series) and series
    (non-reference) of the comparison.

    Parameters
    ----------
    rows : iterable of dict
        Stored rows of any number of problems.

    Returns
    -------
    Compared
    """
    kept: dict[str, list[dict[str, Any]]] = {}
    lqg_m_d: dict[str, float] = {}
    left_out, reference_only = [], []
    for problem, prows in by_problem(rows).items():
        ref = reference_of(prows)
        if ref is None:
            left_out.append(problem)
        elif all(series_of(r)["reference"] for r in prows):
            reference_only.append(problem)
        else:
            kept[problem], lqg_m_d[problem] = prows, ref.m_d
    series = sorted({s["label"] for prows in kept.values() for s in map(series_of, prows) if not s["reference"]})
    return Compared(kept, lqg_m_d, tuple(series), tuple(left_out), tuple(reference_only))


def best_costs(rows: Iterable[dict[str, Any]], relative_target: float) -> dict[str, dict[str, float]]:
    """``r_{p,s}``: the lowest cost ratio of each series on each compared problem at ``m_d >= m_d_LQG x t``.

    Parameters
    ----------
    rows : iterable of dict
        Stored rows.
    relative_target : float
        ``t``: the margin target as a multiple of each problem's LQG margin.

    Returns
    -------
    dict
        ``{problem: {series: r}}`` over the problems and series of `compared`; ``r = inf`` where
        the series has no scored, stable controller with that margin on the problem.
    """
    comp = compared(rows)
    out: dict[str, dict[str, float]] = {}
    for problem, prows in comp.problems.items():
        pts = points(prows)
        level = comp.lqg_m_d[problem] * relative_target
        best = {s: best_at_margin(pts.get(s, []), level) for s in comp.series}
        out[problem] = {s: math.inf if math.isnan(v) else v for s, v in best.items()}
    return out


def performance_ratios(costs: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """``rho_{p,s} = r_{p,s} / min_s' r_{p,s'}`` (Dolan & Moré 2002), ``inf`` where ``r`` is.

    Parameters
    ----------
    costs : dict
        ``{problem: {series: r}}`` as from `best_costs`.

    Returns
    -------
    dict
        ``{problem: {series: rho}}``; every ``rho`` of a problem where no series has a finite ``r``
        is ``inf``.
    """
    out = {}
    for problem, by_series in costs.items():
        best = min(by_series.values(), default=math.inf)
        out[problem] = {s: (r / best if math.isfinite(r) and math.isfinite(best) else math.inf)
                        for s, r in by_series.items()}
    return out


def unsolved(rows: Iterable[dict[str, Any]], relative_target: float) -> list[str]:
    """Compared problems where no series meets ``m_d >= m_d_LQG x relative_target`` (no best, sorted)."""
    return [p for p, by_series in best_costs(rows, relative_target).items()
            if not any(math.isfinite(r) for r in by_series.values())]


def performance_profile(rows: Iterable[dict[str, Any]], relative_target: float) -> Profile:
    """The performance profile of every series at one relative margin target (Dolan & Moré 2002).

    Parameters
    ----------
    rows : iterable of dict
        Stored rows of several problems (see `compared` for which problems and series count).
    relative_target : float
        ``t``: a controller meets the target on problem ``p`` if ``m_d >= m_d_LQG(p) x t``.

    Returns
    -------
    dict
        ``{series: (taus, fractions)}``: ``taus`` the sorted distinct finite performance ratios
        ``rho_{p,s}`` of the series (see `performance_ratios`), ``fractions[i] = P_s(taus[i])``, the
        fraction of all compared problems with ``rho_{p,s} <= taus[i]``. ``P_s`` is a right-continuous
        step function: 0 below ``taus[0]``, ``fractions[-1]`` from ``taus[-1]`` on (`profile_at`).
        Both arrays are empty for a series that meets the target on no problem.

    Examples
    --------
    >>> def row(problem, label, m_d, ratio):
    ...     return {"problem": problem, "series": {"label": label}, "status": "ok", "stable": True,
    ...             "m_d": m_d, "cost_ratio": ratio, "lqg_cost": 1.0, "lqg_m_d": 1.0}
    >>> rows = [row("p", "a", 2.0, 2.0), row("p", "b", 2.0, 3.0), row("q", "a", 2.0, 4.0), row("q", "b", 1.0, 1.0)]
    >>> {s: (t.tolist(), f.tolist()) for s, (t, f) in performance_profile(rows, 1.5).items()}
    {'a': ([1.0], [1.0]), 'b': ([1.5], [0.5])}
    """
    ratios = performance_ratios(best_costs(rows, relative_target))
    n = len(ratios)
    series = sorted({s for by_series in ratios.values() for s in by_series})
    out: Profile = {}
    for s in series:
        finite = np.sort(np.array([by_series[s] for by_series in ratios.values() if math.isfinite(by_series[s])],
                                  dtype=float))
        taus = np.unique(finite)
        fractions = np.searchsorted(finite, taus, side="right") / n if n else np.zeros(0)
        out[s] = (taus, np.asarray(fractions, dtype=float))
    return out


def profile_at(profile: tuple[np.ndarray, np.ndarray], tau: float) -> float:
    """``P_s(tau)`` of one series' ``(taus, fractions)`` (`performance_profile`); ``tau = inf`` gives "ever".

    Examples
    --------
    >>> p = (np.array([1.0, 2.0]), np.array([0.25, 0.5]))
    >>> [profile_at(p, t) for t in (0.5, 1.0, 1.9, 2.0, float("inf"))]
    [0.0, 0.25, 0.25, 0.5, 0.5]
    """
    taus, fractions = profile
    i = int(np.searchsorted(taus, tau, side="right")) - 1
    return float(fractions[i]) if i >= 0 else 0.0


# --------------------------------------------------------------------------- tables
def _num(value: float, digits: int = 4) -> str:
    if value is None or math.isnan(value):
        return "—"
    return "inf" if math.isinf(value) else f"{value:.{digits}g}"


def problems_table(rows: Iterable[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Headers and body of the problems table: order, LQG margin, largest margin found and who reached it.

    Returns
    -------
    headers, body : list of str, list of list of str
        One row per compared problem (see `compared`); ``—`` for an unknown order or where no
        controller was scored.
    """
    rows = list(rows)
    comp = compared(rows)
    headers = ["problem", "order", "LQG m_d", "largest m_d", "x LQG", "reached by"]
    body = []
    for problem, prows in comp.problems.items():
        order = order_of(prows)
        top: LargestMargin | None = largest_margin(prows)
        lqg = comp.lqg_m_d[problem]
        if top is None:
            found, times, who = "—", "—", "—"
        else:
            found = _num(top.m_d)
            times = _num(top.m_d / lqg, 3) if math.isfinite(top.m_d) and math.isfinite(lqg) and lqg > 0 else "—"
            who = ", ".join(top.series)
        body.append([problem, "—" if order is None else str(order), _num(lqg), found, times, who])
    return headers, body


def target_table(rows: Iterable[dict[str, Any]], relative_target: float) -> tuple[list[str], list[list[str]]]:
    """Headers and body of one relative target's table: rows problems, columns series.

    Returns
    -------
    headers, body : list of str, list of list of str
        ``["problem", "m_d >=", *series]``; each row the problem, its absolute target
        ``m_d_LQG x t`` and the lowest cost ratio of each series with at least that margin (``—``
        where none), the lowest of the row in bold.
    """
    rows = list(rows)
    comp = compared(rows)
    costs = best_costs(rows, relative_target)
    body = []
    for problem, by_series in costs.items():
        best = min(by_series.values(), default=math.inf)
        cells = [problem, _num(comp.lqg_m_d[problem] * relative_target)]
        for s in comp.series:
            r = by_series[s]
            cells.append("—" if math.isinf(r) else (f"**{_num(r)}**" if r == best else _num(r)))
        body.append(cells)
    return ["problem", "m_d >=", *comp.series], body


def split_columns(headers: Sequence[str], body: Sequence[Sequence[str]], keep: int = 1,
                  width: int = WIDTH) -> list[tuple[list[str], list[list[str]]]]:
    """Split a table's columns over several tables whose markdown lines fit in ``width`` characters.

    Parameters
    ----------
    headers, body : sequence
        The table.
    keep : int
        The first ``keep`` columns are repeated in every part.
    width : int
        Widest markdown line wanted (`bench.report.tables.markdown_table`); a column wider than
        that on its own still gets a part.

    Returns
    -------
    list of (headers, body)
        The parts, columns in their order; one part (the table itself) where it fits.
    """
    widths = [max([len(str(headers[j]))] + [len(str(r[j])) for r in body]) for j in range(len(headers))]
    base = 1 + sum(widths[j] + 3 for j in range(keep))  # "| a | b |": each cell costs its text + 3
    groups: list[list[int]] = []
    used = base
    for j in range(keep, len(headers)):
        if not groups or used + widths[j] + 3 > width:
            groups.append([])
            used = base
        groups[-1].append(j)
        used += widths[j] + 3
    if not groups:
        return [(list(headers), [list(r) for r in body])]
    cols = [list(range(keep)) + g for g in groups]
    return [([headers[j] for j in c], [[r[j] for j in c] for r in body]) for c in cols]


def profile_table(rows: Iterable[dict[str, Any]], targets: Sequence[float] = RELATIVE_MATCHED,
                  taus: Sequence[float] = TAUS) -> tuple[list[str], list[list[str]]]:
    """Headers and body of the table of ``P_s(tau)``: a row per (relative target, series).

    Returns
    -------
    headers, body : list of str, list of list of str
        ``["target", "series", "τ = 1", ..., "ever"]`` (``ever``: ``tau = inf``), fractions to two decimals.
    """
    rows = list(rows)
    headers = ["target", "series"] + ["ever" if math.isinf(t) else f"τ = {t:g}" for t in taus]
    body = []
    for t in targets:
        for s, prof in performance_profile(rows, t).items():
            body.append([f"x{t:g}", s] + [f"{profile_at(prof, tau):.2f}" for tau in taus])
    return headers, body


# --------------------------------------------------------------------------- figure
def profile_figure(rows: Sequence[dict[str, Any]], path: Path,
                   targets: Sequence[float] = RELATIVE_MATCHED) -> Path | None:
    """Save the performance profiles, one panel per relative target (log2 tau axis, steps), to ``path``.

    Returns None (and saves nothing) where the rows have no series to compare.
    """
    comp = compared(rows)
    if not comp.series or not comp.problems:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    colours = dict(zip(comp.series, series_colours(len(comp.series))))
    ncols = 2 if len(targets) > 1 else 1
    nrows = math.ceil(len(targets) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.8 * nrows), squeeze=False, sharey=True)
    for ax, t in zip(axes.flat, targets):
        prof = performance_profile(rows, t)
        finite = [float(v) for taus, _ in prof.values() for v in taus]
        top = max(2.0, 1.1 * max(finite)) if finite else 2.0
        for s, (taus, fractions) in prof.items():
            xs = np.concatenate(([1.0], taus, [top]))
            ys = np.concatenate(([0.0], fractions, [fractions[-1] if len(fractions) else 0.0]))
            ax.step(xs, ys, where="post", color=colours[s], label=s, lw=1.6, alpha=0.9)
        ax.set_xscale("log", base=2)
        ax.set_xlim(1.0, top)
        ax.set_ylim(-0.02, 1.02)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.set_title(f"$m_d \\geq m_{{d,LQG}} \\times {t:g}$ ({len(comp.problems)} problems)", fontsize=10)
        ax.set_xlabel(r"$\tau$ (log$_2$ scale)")
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel(r"$P_s(\tau)$: fraction of problems")
    for ax in list(axes.flat)[len(targets):]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), fontsize=8, frameon=False)
    legend_rows = math.ceil(len(labels) / 4)
    fig.tight_layout(rect=(0, 0.03 + 0.028 * legend_rows, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- section
def _names(problems_: Iterable[str]) -> str:
    return ", ".join(f"`{p}`" for p in problems_)


def cross_problem_section(rows: list[dict[str, Any]], figures_dir: Path) -> str:
    """Report section: the problems table, one table per relative target, and the performance profiles."""
    if not rows:
        return ""
    rows = finest(rows)  # a refined series at its finest discretisation (bench.report.convergence)
    comp = compared(rows)
    parts = ["## Across problems", ""]
    if len(comp.problems) < 2:
        have = f" ({_names(comp.problems)})" if comp.problems else ""
        return "\n".join(parts + [f"The cross-problem comparison needs at least two problems with a stored LQG "
                                  f"reference; these rows have {len(comp.problems)}{have}."])
    factors = ", ".join(f"{t:g}" for t in RELATIVE_MATCHED)
    parts += [f"{len(comp.problems)} problems, each at its own margin targets `m_d >= m_d_LQG x t` for "
              f"t = {factors} (`m_d_LQG`: the problem's LQG controller's disk margin). The reference series "
              "is left out (its margin is `m_d_LQG`)."]
    if comp.left_out:
        parts += ["", f"Left out (no LQG reference stored): {_names(comp.left_out)}."]
    if comp.reference_only:
        parts += ["", f"Left out (only the LQG reference stored, no other method's row): "
                      f"{_names(comp.reference_only)}."]
    headers, body = problems_table(rows)
    parts += ["", "### Problems", "",
              "Order: the plant's number of states (— where the rows predate that column). Largest m_d: of any "
              "scored, stable controller (a lower bound on the largest achievable), also as a multiple of m_d_LQG, "
              "and the series that reached it.", "", markdown_table(headers, body)]
    parts += ["", "### Lowest cost ratio at each relative margin target", "",
              "Lowest `J / J_LQG` of each series with at least the margin (— where none: no controller of the "
              "series has it, or the series did not run on the problem); the lowest of each row in bold."]
    for t in RELATIVE_MATCHED:
        parts += ["", f"#### m_d >= m_d_LQG x {t:g}"]
        for h, b in split_columns(*target_table(rows, t), keep=2):
            parts += ["", markdown_table(h, b)]
    parts += ["", "### Performance profiles", "",
              "Dolan & Moré (2002): on each problem, a series' cost is its lowest `J / J_LQG` at the target, its "
              "ratio `rho` that cost over the lowest of all series there (inf where the series does not meet the "
              f"target), and `P_s(tau)` the fraction of the {len(comp.problems)} problems with `rho <= tau`. "
              "`P_s(1)`: cheapest (ties count for each); ever: `P_s(inf)`, the fraction of problems where the "
              "series meets the target at all. Problems where no series meets the target count in every "
              "denominator as failures of all."]
    fig = profile_figure(rows, Path(figures_dir) / FIGURE)
    if fig is not None:
        parts += ["", f"![performance profiles]({Path(figures_dir).name}/{fig.name})"]
    headers, body = profile_table(rows)
    parts += ["", markdown_table(headers, body)]
    for t in RELATIVE_MATCHED:
        missing = unsolved(rows, t)
        if missing:
            parts += ["", f"No series meets `m_d >= m_d_LQG x {t:g}` on: {_names(missing)}."]
    return "\n".join(parts)
