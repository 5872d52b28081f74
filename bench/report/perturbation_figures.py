"""Trials against their swept level: the seed's perturbation figures (disk margin and LQG cost vs ``b``).

Venkataraman & Seiler, Figs. 3-6 (Doyle's example, Section III-C, and the flexible system,
Section IV): a policy search trained with input perturbations of level ``b`` (the plant input is
``(1 + delta) u``, ``delta`` uniform in ``[-b, b]``), one blue ``x`` per trial at ``100 b``
percent, the mean and ``mean ± 1`` standard deviation over the trials at each level as cyan
dashed lines, and the optimal LQG value as a flat red dashed line.

Which rows
----------
Rows whose method declares its series as trials (``style="points"``) split by one parameter, the
*level* (``Series(split_by=("b",), style="points")``: ``rl-search``, ``rl-rollout`` and any plugin
declaring the same); the report never names a method. Per level, rows with status ``"ok"`` are
the trials; ``"failed"`` and ``"timeout"`` rows are counted (in the caption and the table), never
plotted; ``"skipped"`` rows are ignored. An ``ok`` row whose loop is unstable (``stable`` false,
infinite cost) is counted as unstable and left out of the plot and the statistics, whose numbers
would otherwise be infinite. A per-channel level (a list or tuple) is reduced to its **largest**
entry, the abscissa of the seed's figures being one number. The level ``b`` is drawn in percent
(``100 b``), as in the seed; any other level parameter on its own scale.

Rows of one problem and method whose parameters differ in anything other than the level (say,
two perturbation models or two budgets) are separate *configurations*, each with its own pair of
figures; mixing them would average different experiments. A configuration is drawn when it has
rows at two or more levels.

The LQG reference lines come from the rows' stored ``lqg_cost`` and ``lqg_m_d``: nothing is solved
here. Statistics use ``ddof = 1`` (the sample standard deviation), as `bench.report.tables` does;
with one trial the standard deviation is undefined (``nan``) and only the mean is shown.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from bench.kernel.errors import InvalidDataError
from bench.report.series import Reference, reference_of, series_of
from bench.report.tables import markdown_table

_FAILED = ("failed", "timeout")
#: The level parameter drawn in percent, as the seed does for its input perturbation ``b``.
PERCENT_LEVEL = "b"


# --------------------------------------------------------------------------- aggregation
def level_value(value: Any) -> float:
    """A level as one number: the value itself, or the largest entry of a per-channel level.

    Examples
    --------
    >>> level_value([0.1, 0.4, 0.2]), level_value(0.3), level_value(None)
    (0.4, 0.3, 0.0)
    """
    if isinstance(value, (list, tuple)):
        return float(max(float(v) for v in value)) if len(value) else 0.0
    return 0.0 if value is None else float(value)


def level_parameter(row: dict[str, Any]) -> str | None:
    """The parameter a row's trials are swept over: its series is ``"points"`` split by exactly one
    numeric parameter; None for any other row."""
    series = series_of(row)
    if series["style"] != "points" or len(series["split"]) != 1:
        return None
    (key, value), = series["split"].items()
    values = value if isinstance(value, (list, tuple)) else [value]
    ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    return key if ok else None


def _configuration(row: dict[str, Any], key: str) -> str:
    rest = {k: v for k, v in sorted((row.get("params") or {}).items()) if k != key}
    return json.dumps({"method": row.get("method"), "level": key, "params": rest}, sort_keys=True)


@dataclass(frozen=True)
class LevelStats:
    """The trials of one configuration at one perturbation level.

    Attributes
    ----------
    b : float
        Perturbation level (largest channel level).
    n_ok, n_failed, n_unstable : int
        Rows with status ok (stable or not), failed or timed out, and ok rows whose loop is unstable.
    cost, cost_ratio, m_d : numpy.ndarray
        Per-trial values of the stable ok rows, in row order.
    n_support, n_support_stable, n_support_undetermined : int
        Stable ok rows scored over their perturbation set (``support_level`` stored), those stable over
        the whole set, and those for which that is undetermined.
    expected_ratio, worst_ratio : numpy.ndarray
        ``cost_expected / J_LQG`` and ``cost_worst / J_LQG`` of the rows stable over the whole set.
    """

    b: float
    n_ok: int
    n_failed: int
    n_unstable: int
    cost: np.ndarray
    cost_ratio: np.ndarray
    m_d: np.ndarray
    n_support: int = 0
    n_support_stable: int = 0
    n_support_undetermined: int = 0
    expected_ratio: np.ndarray = field(default_factory=lambda: np.zeros(0))
    worst_ratio: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @staticmethod
    def mean_std(values: np.ndarray) -> tuple[float, float]:
        """``(mean, std)`` with ``ddof = 1``; ``nan`` where undefined (no values, or one for std)."""
        if values.size == 0:
            return math.nan, math.nan
        return float(np.mean(values)), float(np.std(values, ddof=1)) if values.size > 1 else math.nan


def _finite(row: dict[str, Any], key: str) -> bool:
    v = row.get(key)
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def level_stats(rows: Iterable[dict[str, Any]]) -> list[LevelStats]:
    """Per-level statistics of the trials of one configuration, by increasing level.

    Parameters
    ----------
    rows : iterable of dict
        Store rows (`bench.harness.store.Store.rows` format); rows that are not swept trials (see
        `level_parameter`) and skipped rows are ignored.

    Returns
    -------
    list of LevelStats
        One entry per distinct level that has at least one ok, failed or timed-out row.
    """
    groups: dict[float, list[dict[str, Any]]] = {}
    for r in rows:
        key = level_parameter(r)
        if key is not None and (r.get("status") == "ok" or r.get("status") in _FAILED):
            groups.setdefault(level_value(series_of(r)["split"][key]), []).append(r)
    out = []
    for b in sorted(groups):
        g = groups[b]
        ok = [r for r in g if r["status"] == "ok"]
        good = [r for r in ok if r.get("stable") and all(_finite(r, k) for k in ("cost", "cost_ratio", "m_d"))]
        scored = [r for r in good if r.get("support_level")]
        over = [r for r in scored if r.get("stable_over_support") is True and _finite(r, "lqg_cost")
                and _finite(r, "cost_expected")]
        out.append(LevelStats(
            b=b, n_ok=len(ok), n_failed=len(g) - len(ok), n_unstable=len(ok) - len(good),
            cost=np.array([float(r["cost"]) for r in good]),
            cost_ratio=np.array([float(r["cost_ratio"]) for r in good]),
            m_d=np.array([float(r["m_d"]) for r in good]),
            n_support=len(scored), n_support_stable=sum(r.get("stable_over_support") is True for r in scored),
            n_support_undetermined=sum(r.get("stable_over_support") is None for r in scored),
            expected_ratio=np.array([float(r["cost_expected"]) / float(r["lqg_cost"]) for r in over]),
            worst_ratio=np.array([float(r["cost_worst"]) / float(r["lqg_cost"]) for r in over])))
    return out


def configurations(rows: Iterable[dict[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """Swept trials grouped as ``{problem: {configuration: rows}}``.

    A configuration is one method and level parameter with every other parameter fixed (JSON text
    ``{"method", "level", "params"}``); only configurations with rows at two or more levels are kept
    (counted over ok, failed and timed-out rows).
    """
    grouped: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in rows:
        key = level_parameter(r)
        if key is None or not (r.get("status") == "ok" or r.get("status") in _FAILED):
            continue
        grouped.setdefault(r["problem"], {}).setdefault(_configuration(r, key), []).append(r)
    out: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for problem in sorted(grouped):
        confs = {c: rs for c, rs in sorted(grouped[problem].items())
                 if len({level_value(series_of(r)["split"].get(json.loads(c)["level"])) for r in rs}) >= 2}
        if confs:
            out[problem] = confs
    return out


# --------------------------------------------------------------------------- plotting
def _axis(level: str) -> tuple[float, str]:
    """Scale and axis label of a level parameter (``b`` in percent, as the seed draws it)."""
    if level == PERCENT_LEVEL:
        return 100.0, "input perturbation (100 b) %"
    return 1.0, level


def perturbation_figure(stats: Sequence[LevelStats], quantity: str, reference: Reference | None,
                        path: Path, title: str, level: str = PERCENT_LEVEL) -> Path:
    """Save one seed-style figure: ``quantity`` (``"m_d"`` or ``"cost"``) against the level.

    Parameters
    ----------
    stats : sequence of LevelStats
        From `level_stats`.
    quantity : {"m_d", "cost"}
        Disk gain margin at the plant input, or exact LQG cost.
    reference : Reference or None
        Optimal LQG value drawn as a flat red dashed line (omitted if None).
    path : Path
        PNG file to write (folders created).
    title : str
        Axes title.
    level : str
        Name of the level parameter (``"b"``: drawn as ``100 b`` percent).

    Returns
    -------
    Path
        ``path``.
    """
    if quantity not in ("m_d", "cost"):
        raise InvalidDataError("quantity", f"must be 'm_d' or 'cost', got {quantity!r}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scale, xlabel = _axis(level)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    first = True
    for s in stats:
        v = getattr(s, quantity)
        if v.size:
            ax.plot(np.full(v.size, scale * s.b), v, "bx", ms=7, label="trial" if first else None)
            first = False
    with_std = [(s.b, *s.mean_std(getattr(s, quantity))) for s in stats if getattr(s, quantity).size]
    if with_std:
        x = scale * np.array([t[0] for t in with_std])
        mu = np.array([t[1] for t in with_std])
        sd = np.nan_to_num(np.array([t[2] for t in with_std]))  # one trial: no spread drawn
        ax.plot(x, mu, "c--", lw=1.5, label="mean")
        ax.plot(x, mu + sd, "c--", lw=0.9, label="mean ± 1 std")
        ax.plot(x, mu - sd, "c--", lw=0.9)
    if reference is not None:
        ref = reference.m_d if quantity == "m_d" else reference.cost
        label = f"LQG $m_d$ = {ref:.5g}" if quantity == "m_d" else f"LQG J = {ref:.4g}"
        ax.axhline(ref, color="r", ls="--", lw=1.2, label=label)
    if stats:
        ax.set_xticks([scale * s.b for s in stats])
    ax.set_xlabel(xlabel)
    ax.set_ylabel("disk gain margin $m_d$" if quantity == "m_d" else "LQG cost J")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})  # no version string: same bytes everywhere
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- report section
def _pm(mean: float, std: float, digits: int = 5) -> str:
    if math.isnan(mean):
        return "—"
    return f"{mean:.{digits}g}" if math.isnan(std) else f"{mean:.{digits}g} ± {std:.3g}"


def stats_table(stats: Sequence[LevelStats]) -> list[list[str]]:
    """Table body: level, n trials (ok/failed), mean ± std cost ratio, mean ± std m_d, min/max m_d, and over
    the whole perturbation set: how many trials are stable on all of it, mean ± std expected and worst cost
    ratio of those."""
    body = []
    for s in stats:
        n = f"{s.n_ok}/{s.n_failed}" + (f" ({s.n_unstable} unstable)" if s.n_unstable else "")
        mm = f"{s.m_d.min():.5g} / {s.m_d.max():.5g}" if s.m_d.size else "—"
        support = "—"
        if s.n_support:
            support = f"{s.n_support_stable}/{s.n_support}" + (
                f" ({s.n_support_undetermined} undetermined)" if s.n_support_undetermined else "")
        body.append([f"{s.b:g}", n, _pm(*s.mean_std(s.cost_ratio)), _pm(*s.mean_std(s.m_d)), mm, support,
                     _pm(*s.mean_std(s.expected_ratio)), _pm(*s.mean_std(s.worst_ratio))])
    return body


TABLE_HEADERS = ("trials (ok/failed)", "cost ratio J/J_LQG", "m_d", "min / max m_d", "stable over support",
                 "E[J]/J_LQG over support", "max J/J_LQG over support")


def _caption(stats: Sequence[LevelStats], level: str) -> str:
    scale, _ = _axis(level)
    unit = "%" if scale == 100.0 else ""
    parts = []
    for s in stats:
        txt = f"{level} = {scale * s.b:g}{unit}: {s.m_d.size} plotted"
        if s.n_failed:
            txt += f", {s.n_failed} failed"
        if s.n_unstable:
            txt += f", {s.n_unstable} unstable"
        parts.append(txt)
    return "Trials per level: " + "; ".join(parts) + "."


def _slugs(confs: Sequence[str]) -> list[str]:
    """File-name suffixes telling a method's configurations apart ('' when there is only one)."""
    if len(confs) == 1:
        return [""]
    dicts = [json.loads(c)["params"] for c in confs]
    keys = sorted({k for d in dicts for k in d if len({json.dumps(e.get(k), sort_keys=True) for e in dicts}) > 1})
    out = []
    for i, d in enumerate(dicts):
        text = "_".join(f"{k}-{d.get(k)}" for k in keys) or f"config{i}"
        out.append("_" + re.sub(r"[^A-Za-z0-9.=-]+", "-", text).strip("-")[:60] + f"_{i}")
    return out


def perturbation_section(rows: list[dict[str, Any]], figures_dir: Path) -> str:
    """Report section with the seed's figures (Figs. 3-6) and a per-level table for each swept search.

    Parameters
    ----------
    rows : list of dict
        Store rows.
    figures_dir : Path
        Folder for the PNGs; the markdown links them as ``<figures_dir name>/<file>``, relative
        to the report, which lies in ``figures_dir``'s parent (``docs/results.md``, ``docs/figures``).

    Returns
    -------
    str
        Markdown; empty when no problem has trials at two or more levels.
    """
    figures_dir = Path(figures_dir)
    selected = configurations(rows)
    if not selected:
        return ""
    parts = ["## Trials against their swept level (seed Figs. 3-6)", "",
             "Methods whose rows are trials split by one level (for `b`: trained with input perturbations of "
             "level `b`; per-channel levels: the largest). Blue x: one trial; cyan dashed: mean and mean ± 1 std "
             "(ddof=1) over the trials at each level; red dashed: the optimal LQG controller. Failed or timed-out "
             "trials are counted, not plotted; trials that returned an unstable loop are counted and left out of "
             "the statistics. The last three columns score each trial over the whole perturbation set it trained "
             "against (input gains 1 + U[-b_i, b_i], `bench.kernel.support`): how many trials are stable for every "
             "gain in it, and, for those, the exact expected and worst cost over it; a trial unstable somewhere "
             "on the set has an infinite expected cost and is counted, not averaged."]
    for problem, confs in selected.items():
        ref = reference_of(r for r in rows if r.get("problem") == problem)
        parts += ["", f"### {problem}", ""]
        by_method: dict[str, list[str]] = {}
        for conf in confs:
            by_method.setdefault(json.loads(conf)["method"], []).append(conf)
        for method, method_confs in by_method.items():
            for conf, suffix in zip(method_confs, _slugs(method_confs)):
                level = json.loads(conf)["level"]
                stats = level_stats(confs[conf])
                heading = f"`{method}`" + (f", configuration `{suffix.lstrip('_').rsplit('_', 1)[0]}`" if suffix else "")
                parts += [f"{heading}, trials against `{level}`.", ""]
                plotted = any(s.m_d.size for s in stats)
                if not plotted:
                    parts += ["No trial returned a stable controller: nothing to plot.", ""]
                drawn = (("m_d", "md", "disk margin"), ("cost", "cost", "LQG cost")) if plotted else ()
                for quantity, stem, what in drawn:
                    name = f"{problem}_{method}{suffix}_{stem}_vs_{level}.png"
                    perturbation_figure(stats, quantity, ref, figures_dir / name,
                                        f"{problem}, {method}: {what} vs {level}", level)
                    parts += [f"![{what} vs {level}, {method} on {problem}]({figures_dir.name}/{name})", ""]
                parts += [_caption(stats, level), ""]
                if ref is not None:
                    parts += [f"LQG reference: J = {ref.cost:.6g}, m_d = {ref.m_d:.6g}.", ""]
                else:
                    parts += ["No LQG reference stored with these rows.", ""]
                parts += [markdown_table((level,) + TABLE_HEADERS, stats_table(stats)), ""]
    return "\n".join(parts).rstrip() + "\n"


__all__ = ["LevelStats", "PERCENT_LEVEL", "configurations", "level_parameter", "level_stats", "level_value",
           "perturbation_figure", "perturbation_section", "stats_table"]
