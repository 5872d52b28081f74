"""Cost-margin comparison: the trade-off figure and the "cost at matched disk margin" table.

For each problem, every scored row is a point (``m_d``, ``J / J_LQG``). Points form the series their
methods declare (stored with each row, `bench.toolkit.method.Series`): a ``"pareto"`` series is one
trade-off curve (``ltr`` over ``q``, ``hinf-lmi`` over ``weight``, a frontier method over its
target) drawn as its Pareto line; a ``"points"`` series is a set of trials (a policy search at one
perturbation level ``b``) drawn as points; a ``"bound"`` series (a synthesis over all LTI controllers)
is the black dashed reference line. Every series has its own colour.

The table gives, for each margin target, the lowest cost ratio of each series with at least that
margin (``—`` where none). Targets are relative to the problem's own LQG margin (stored with every
row as ``lqg_m_d``): ``m_d >= m_d_LQG x t`` for ``t`` in `RELATIVE_MATCHED`, headed with both the
factor and the absolute level (``x1.25 (m_d >= 1.251)``), since LQG margins differ by orders of
magnitude across plants (about 1.001 on Doyle's example, above 30 on some). A problem whose rows
store no reference falls back to the absolute levels of `MATCHED`, and the report says so. Under
the table, the largest ``m_d`` of any scored controller and the series that reached it.
Nothing here names a method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, NamedTuple, Sequence

from bench.report.series import finest, is_point, reference_of, series_of
from bench.report.tables import by_problem, markdown_table

#: Margin targets of the matched-margin table, relative to the problem's LQG margin: m_d >= m_d_LQG x t.
RELATIVE_MATCHED: tuple[float, ...] = (1.1, 1.25, 1.5, 2.0)
#: Absolute disk-margin levels, for a problem whose rows store no LQG reference.
MATCHED: tuple[float, ...] = (1.1, 1.2, 1.4, 2.0)


def series_label(row: dict[str, Any]) -> str:
    """The series a row belongs to, as its method declared it (e.g. ``"rl-search (b=0.4)"``)."""
    return series_of(row)["label"]


def points(rows: Iterable[dict[str, Any]]) -> dict[str, list[tuple[float, float]]]:
    """``{series: [(m_d, cost_ratio), ...]}`` of the scored, stable rows, sorted by ``m_d``."""
    out: dict[str, list[tuple[float, float]]] = {}
    for r in rows:
        if is_point(r):
            out.setdefault(series_label(r), []).append((float(r["m_d"]), float(r["cost_ratio"])))
    return {k: sorted(v) for k, v in sorted(out.items())}


def styles(rows: Iterable[dict[str, Any]]) -> dict[str, str]:
    """``{series: style}`` (``"pareto"``, ``"points"`` or ``"bound"``) of the rows' series."""
    return {s["label"]: s["style"] for s in map(series_of, rows)}


def best_at_margin(pts: Sequence[tuple[float, float]], m_d: float) -> float:
    """Lowest cost ratio among points with margin ``>= m_d`` (``nan`` if none)."""
    vals = [c for m, c in pts if m >= m_d]
    return min(vals) if vals else math.nan


@dataclass(frozen=True)
class Targets:
    """The margin targets of one problem: absolute ``levels`` and, where relative, their ``factors``.

    Attributes
    ----------
    levels : tuple of float
        Disk-margin thresholds: a controller meets level ``m`` if its ``m_d >= m``.
    factors : tuple of float or None
        ``levels[i] = m_d_LQG * factors[i]``; None where the levels are absolute (no reference).
    """

    levels: tuple[float, ...]
    factors: tuple[float, ...] | None = None

    @property
    def relative(self) -> bool:
        """Whether the levels are relative to the problem's LQG margin."""
        return self.factors is not None

    def headers(self) -> list[str]:
        """Column headers: ``"x1.25 (m_d >= 1.251)"`` for a relative target, ``"m_d >= 1.2"`` for an absolute one."""
        if self.factors is None:
            return [f"m_d >= {m:g}" for m in self.levels]
        return [f"x{t:g} (m_d >= {m:.4g})" for t, m in zip(self.factors, self.levels)]


def matched_targets(rows: Iterable[dict[str, Any]], factors: Sequence[float] = RELATIVE_MATCHED,
                    absolute: Sequence[float] = MATCHED) -> Targets:
    """The margin targets of one problem's rows.

    Parameters
    ----------
    rows : iterable of dict
        Stored rows of one problem.
    factors : sequence of float
        Targets relative to the problem's LQG margin (default `RELATIVE_MATCHED`).
    absolute : sequence of float
        Levels used where no row stores the reference (default `MATCHED`).

    Returns
    -------
    Targets
        ``m_d_LQG x factors`` (``m_d_LQG`` from `bench.report.series.reference_of`), or ``absolute``
        with ``factors=None``.

    Examples
    --------
    >>> matched_targets([{"lqg_cost": 2.0, "lqg_m_d": 1.2}], factors=(1.5, 2.0)).headers()
    ['x1.5 (m_d >= 1.8)', 'x2 (m_d >= 2.4)']
    >>> matched_targets([], absolute=(1.1, 1.4)).headers()
    ['m_d >= 1.1', 'm_d >= 1.4']
    """
    ref = reference_of(rows)
    if ref is None:
        return Targets(tuple(float(m) for m in absolute))
    return Targets(tuple(ref.m_d * float(t) for t in factors), tuple(float(t) for t in factors))


def matched_table(rows: Iterable[dict[str, Any]], levels: Sequence[float] | None = None) -> list[list[str]]:
    """Rows of the "cost at matched disk margin" table (one per series) of one problem's rows.

    Parameters
    ----------
    rows : iterable of dict
        Stored rows of one problem.
    levels : sequence of float, optional
        Absolute disk-margin thresholds; default: `matched_targets` of ``rows`` (relative to the
        problem's LQG margin where the rows store it).

    Returns
    -------
    list of list of str
        ``[series, cell per level]``: the lowest cost ratio (4 significant digits) of the series'
        points with ``m_d >= level``, ``"—"`` where none; a ``"bound"`` series first, then by label.
    """
    rows = list(rows)
    if levels is None:
        levels = matched_targets(rows).levels
    body = []
    kind = styles(rows)
    # a bound series (a synthesis over all LTI controllers) first: the line the others are read against
    for label, pts in sorted(points(rows).items(), key=lambda item: (kind.get(item[0]) != "bound", item[0])):
        cells = [label]
        for m in levels:
            v = best_at_margin(pts, m)
            cells.append("—" if math.isnan(v) else f"{v:.4g}")
        body.append(cells)
    return body


def lower_envelope(pts: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """Pareto points (no other point has at least the margin at lower cost), by increasing ``m_d``."""
    env: list[tuple[float, float]] = []
    for m, c in sorted(pts, key=lambda t: (-t[0], t[1])):
        if not env or c < env[-1][1]:
            env.append((m, c))
    return env[::-1]


def series_colours(count: int) -> list[tuple[float, float, float, float]]:
    """``count`` distinct colours: matplotlib's tab10, then the light halves of tab20, then a hue circle."""
    import matplotlib.pyplot as plt

    tab20 = plt.get_cmap("tab20")
    base = [tab20(i) for i in range(0, 20, 2)] + [tab20(i) for i in range(1, 20, 2)]
    if count <= len(base):
        return base[:count]
    hsv = plt.get_cmap("hsv")
    return [hsv(i / count) for i in range(count)]


def tradeoff_figure(problem: str, rows: Sequence[dict[str, Any]], path: Path) -> Path | None:
    """Save the cost-ratio vs ``m_d`` figure of one problem to ``path`` (None if nothing to plot)."""
    pts = points(rows)
    if not pts:
        return None
    kind = styles(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    markers = "os^vD<>ph*"
    colours = series_colours(len(pts))
    for i, (label, p) in enumerate(pts.items()):
        m, c = zip(*p)
        style = dict(marker=markers[i % len(markers)], label=label, alpha=0.85, color=colours[i])
        if kind.get(label) == "points":
            ax.scatter(m, c, s=14, **style)
        elif kind.get(label) == "bound":
            # a global synthesis: the reference line every other series is read against
            ax.plot(*zip(*lower_envelope(p)), color="black", linestyle="--", linewidth=1.6, marker="x", ms=5,
                    label=f"{label} (all LTI controllers)", zorder=5)
        else:
            env = lower_envelope(p)
            line, = ax.plot(*zip(*env), ms=5, **style)
            if len(p) > len(env):
                ax.scatter(m, c, s=8, color=line.get_color(), alpha=0.4)
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.set_yscale("log")
    ax.set_xlabel("disk gain margin $m_d$ at the plant input")
    ax.set_ylabel("cost ratio $J / J_{LQG}$")
    ax.set_title(f"{problem}: cost vs disk margin")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def tradeoff_section(rows: list[dict[str, Any]], figures_dir: Path) -> str:
    """Report section: per problem, the trade-off figure, the matched-margin table and the largest margin."""
    if not rows:
        return ""
    rows = finest(rows)  # a refined series at its finest discretisation (bench.report.convergence)
    factors = ", ".join(f"{t:g}" for t in RELATIVE_MATCHED)
    parts = ["## Cost versus disk margin", "",
             "Each point is a scored controller: disk gain margin `m_d` at the plant input against "
             "`J / J_LQG` (both axes log). Lines join the Pareto points of each trade-off series (a method swept "
             "over its parameter); trials of a search are points, one series per value of the parameter "
             "their method splits by (`b` for the policy searches). The table gives the lowest cost ratio each "
             "series reached with at least the stated margin (— where none). Margins are relative to the "
             f"problem's own LQG controller: `m_d >= m_d_LQG x t` for t = {factors}; each column states the "
             "factor and the absolute level."]
    for problem, prows in by_problem(rows).items():
        fig = tradeoff_figure(problem, prows, Path(figures_dir) / f"tradeoff_{problem}.png")
        parts += ["", f"### {problem}", ""]
        if fig is not None:
            parts += [f"![cost vs disk margin, {problem}]({Path(figures_dir).name}/{fig.name})", ""]
        targets = matched_targets(prows)
        ref = reference_of(prows)
        if ref is not None:
            parts += [f"LQG disk gain margin m_d_LQG = {ref.m_d:.4g}.", ""]
        else:
            parts += ["No LQG reference is stored with these rows: the table uses absolute margin levels.", ""]
        body = matched_table(prows, targets.levels)
        if body:
            parts.append(markdown_table(["series"] + targets.headers(), body))
        best = largest_margin(prows)
        if best is not None:
            parts += ["", largest_margin_text(best, ref.m_d if ref is not None else None)]
        for label, top in attained_maxima(prows).items():
            parts += ["", f"`{label}` also reports the largest disk margin its own synthesis attains "
                          "(`info.m_d_max_attained`, scored): "
                      + ("unbounded: the plant is stable, and `K = 0` gives `S_i = I`." if math.isinf(top)
                         else f"m_d = {top:.4g}.")]
    return "\n".join(parts)


class LargestMargin(NamedTuple):
    """The largest disk margin among scored controllers, the series that reached it and the cheapest such row."""

    m_d: float
    series: tuple[str, ...]
    method_id: str
    cost_ratio: float


def largest_margin(rows: Iterable[dict[str, Any]]) -> LargestMargin | None:
    """The largest ``m_d`` of the scored, stable rows (`bench.report.series.is_point`), or None if there is none.

    Returns
    -------
    LargestMargin or None
        ``m_d``; ``series``: the sorted labels of every series with a row at that margin; ``method_id``
        and ``cost_ratio`` of the cheapest such row (the first in row order among equal costs).
    """
    ok = [r for r in rows if is_point(r)]
    if not ok:
        return None
    top = max(float(r["m_d"]) for r in ok)
    at_top = [r for r in ok if float(r["m_d"]) == top]
    cheapest = min(at_top, key=lambda r: float(r["cost_ratio"]))
    return LargestMargin(top, tuple(sorted({series_label(r) for r in at_top})),
                         str(cheapest.get("method_id") or cheapest.get("method")), float(cheapest["cost_ratio"]))


def largest_margin_text(best: LargestMargin, lqg_m_d: float | None = None) -> str:
    """The report's sentence on the largest disk margin (with its ratio to ``lqg_m_d`` where given)."""
    series = ", ".join(f"`{s}`" for s in best.series)
    ratio = (f", x{best.m_d / lqg_m_d:.3g} the LQG margin" if lqg_m_d is not None and math.isfinite(best.m_d)
             and math.isfinite(lqg_m_d) and lqg_m_d > 0 else "")
    return (f"Largest disk margin of any scored controller here: m_d = {best.m_d:.4g}{ratio}, reached by "
            f"{series} (cheapest: `{best.method_id}`, J/J_LQG = {best.cost_ratio:.4g}); a lower bound on the "
            "largest achievable.")


def attained_maxima(rows: Iterable[dict[str, Any]]) -> dict[str, float]:
    """``{series: m_d}``: the largest ``info["m_d_max_attained"]`` that rows of a series report."""
    out: dict[str, float] = {}
    for r in rows:
        info = r.get("info")
        value = info.get("m_d_max_attained") if isinstance(info, dict) else None
        if isinstance(value, (int, float)) and not math.isnan(value):
            label = series_label(r)
            out[label] = max(out.get(label, -math.inf), float(value))
    return out
