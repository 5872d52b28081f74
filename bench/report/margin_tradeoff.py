"""Cost-margin comparison: the trade-off figure and the "cost at matched disk margin" table.

For each problem, every scored row is a point (``m_d``, ``J / J_lqg``). Points form the series their
methods declare (stored with each row, `bench.toolkit.method.Series`): a ``"pareto"`` series is one
trade-off curve (``ltr`` over ``q``, ``hinf-lmi`` over ``weight``, a frontier method over its
target) drawn as its Pareto line; a ``"points"`` series is a set of trials (a policy search at one
perturbation level ``b``) drawn as points. Every series has its own colour. The table gives, for
``m_d`` in `MATCHED`, the lowest cost ratio of each series with at least that margin (``—`` where
none). Nothing here names a method.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Sequence

from bench.report.series import is_point, series_of
from bench.report.tables import by_problem, markdown_table

#: Disk-margin levels of the matched-margin table.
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
    """``{series: style}`` (``"pareto"`` or ``"points"``) of the rows' series."""
    return {s["label"]: s["style"] for s in map(series_of, rows)}


def best_at_margin(pts: Sequence[tuple[float, float]], m_d: float) -> float:
    """Lowest cost ratio among points with margin ``>= m_d`` (``nan`` if none)."""
    vals = [c for m, c in pts if m >= m_d]
    return min(vals) if vals else math.nan


def matched_table(rows: Iterable[dict[str, Any]], levels: Sequence[float] = MATCHED) -> list[list[str]]:
    """Rows of the "cost at matched disk margin" table (one per series)."""
    body = []
    for label, pts in points(rows).items():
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
    """Report section: per problem, the trade-off figure and the matched-margin table."""
    if not rows:
        return ""
    parts = ["## Cost versus disk margin", "",
             "Each point is a scored controller: disk gain margin `m_d` at the plant input against "
             "`J / J_LQG` (both axes log). Lines join the Pareto points of each trade-off series (a method swept "
             "over its parameter); trials of a search are points, one series per value of the parameter "
             "their method splits by (`b` for the policy searches). The table gives the lowest cost ratio each "
             "series reached with at least the stated margin (— where none)."]
    for problem, prows in by_problem(rows).items():
        fig = tradeoff_figure(problem, prows, Path(figures_dir) / f"tradeoff_{problem}.png")
        parts += ["", f"### {problem}", ""]
        if fig is not None:
            parts += [f"![cost vs disk margin, {problem}]({Path(figures_dir).name}/{fig.name})", ""]
        body = matched_table(prows)
        if body:
            parts.append(markdown_table(["series"] + [f"m_d >= {m:g}" for m in MATCHED], body))
        best = largest_margin(prows)
        if best is not None:
            parts += ["", f"Largest disk margin of any scored controller here: m_d = {best[0]:.4g} "
                          f"(`{best[1]}`, J/J_LQG = {best[2]:.4g}); a lower bound on the largest achievable."]
        for label, top in attained_maxima(prows).items():
            parts += ["", f"`{label}` also reports the largest disk margin its own synthesis attains "
                          "(`info.m_d_max_attained`, scored): "
                      + ("unbounded: the plant is stable, and `K = 0` gives `S_i = I`." if math.isinf(top)
                         else f"m_d = {top:.4g}.")]
    return "\n".join(parts)


def largest_margin(rows: Iterable[dict[str, Any]]) -> tuple[float, str, float] | None:
    """``(m_d, method_id, cost_ratio)`` of the scored controller with the largest disk margin."""
    ok = [r for r in rows if is_point(r)]
    if not ok:
        return None
    row = max(ok, key=lambda r: r["m_d"])
    return float(row["m_d"]), str(row.get("method_id") or row.get("method")), float(row["cost_ratio"])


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
