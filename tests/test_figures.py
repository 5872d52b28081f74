"""bench.report.perturbation_figures: the seed's perturbation figures and table, on synthetic store rows (no method runs).

Rows carry what the harness stores: the series their method declares (`methods.get(name).series`) and
the problem's LQG reference (here computed independently by `lqg_solution` and `score`)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

import methods
import problems
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import score
from bench.report import perturbation_figures as figures
from bench.report.document import SECTIONS, write_report
from bench.report.series import Reference

RNG = np.random.default_rng(7)
_DOYLE = problems.get("doyle")
_LQG = lqg_solution(_DOYLE)
LQG_COST, LQG_M_D = _LQG.cost, score(_DOYLE, _LQG.controller).m_d


def row(problem: str, b, seed: int, status: str = "ok", cost: float = 1.0, ratio: float = 1.0,
        m_d: float = 1.1, stable: bool | None = True, method: str = "rl-search", **params) -> dict:
    failed = status != "ok"
    all_params = {"b": b, "n_init": 10, **params} if method != "lqg" else {}
    return {"problem": problem, "method": method, "method_id": f"{method}(b={b})",
            "series": methods.get(method).series.describe(method, all_params),
            "lqg_cost": LQG_COST if problem == "doyle" else math.nan,
            "lqg_m_d": LQG_M_D if problem == "doyle" else math.nan,
            "params": all_params, "seed": seed, "status": status,
            "error": "boom" if failed else None, "stable": None if failed else stable,
            "cost": math.nan if failed else cost, "cost_ratio": math.nan if failed else ratio,
            "m_d": math.nan if failed else m_d}


def synthetic() -> tuple[list[dict], dict[float, dict[str, np.ndarray]]]:
    """Doyle trials at three levels (b=0.2 given per channel), failures and an unstable trial; LQG rows."""
    rows, truth = [], {}
    for b, n in ((0.0, 5), (0.1, 4), (0.2, 6)):
        ratio = 1.0 + b * 10 + RNG.random(n)
        md = 1.0 + b + 0.05 * RNG.random(n)
        truth[b] = {"ratio": ratio, "m_d": md, "cost": 1.37e5 * ratio}
        stored_b = [b] if b == 0.2 else b  # a per-channel level: its max is used
        rows += [row("doyle", stored_b, s, cost=1.37e5 * r, ratio=r, m_d=m) for s, (r, m) in enumerate(zip(ratio, md))]
    rows += [row("doyle", 0.1, 90, status="failed"), row("doyle", 0.1, 91, status="timeout"),
             row("doyle", 0.0, 92, cost=math.inf, ratio=math.inf, m_d=1.0, stable=False),
             row("doyle", 0.2, 93, status="skipped")]
    rows += [row("doyle", 0.0, 0, method="lqg", ratio=1.0, m_d=1.0007),
             row("spinning-satellite", 0.0, 0, method="lqg")]
    return rows, truth


def _table(md: str, problem: str) -> dict[str, list[str]]:
    block = md.split(f"### {problem}", 1)[1].split("### ", 1)[0]
    lines = [ln for ln in block.splitlines() if ln.startswith("| ") and not ln.startswith("| b |")]
    return {cells[0]: cells[1:] for cells in ([c.strip() for c in ln.strip("|").split("|")] for ln in lines)}


def _numbers(cell: str) -> list[float]:
    return [float(x) for x in re.findall(r"[-+]?\d+\.?\d*(?:e[-+]?\d+)?", cell)]


def test_section_figures_table_and_counts(tmp_path: Path) -> None:
    rows, truth = synthetic()
    figdir = tmp_path / "figures"
    md = figures.perturbation_section(rows, figdir)
    # Exactly the two doyle figures (no swept trials elsewhere), valid PNGs, linked relative to the report.
    names = ["doyle_rl-search_cost_vs_b.png", "doyle_rl-search_md_vs_b.png"]
    assert sorted(p.name for p in figdir.iterdir()) == names
    for name in names:
        img = mpimg.imread(figdir / name)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
        assert np.ptp(img) > 0  # not blank
        assert f"(figures/{name})" in md
    assert "spinning-satellite" not in md
    table = _table(md, "doyle")
    assert list(table) == ["0", "0.1", "0.2"]
    assert table["0"][0] == "6/0 (1 unstable)" and table["0.1"][0] == "4/2" and table["0.2"][0] == "6/0"
    for b, t in truth.items():
        cells = table[f"{b:g}"]
        ratio_mean, ratio_std = _numbers(cells[1])
        md_mean, md_std = _numbers(cells[2])
        md_min, md_max = _numbers(cells[3])
        # The cells print 5 significant digits (means, extremes) and 3 (std): relative tolerances to match.
        assert ratio_mean == pytest.approx(np.mean(t["ratio"]), rel=1e-4)
        assert ratio_std == pytest.approx(np.std(t["ratio"], ddof=1), rel=5e-3)
        assert md_mean == pytest.approx(np.mean(t["m_d"]), rel=1e-4)
        assert md_std == pytest.approx(np.std(t["m_d"], ddof=1), rel=5e-3)
        assert (md_min, md_max) == (pytest.approx(t["m_d"].min(), rel=1e-4), pytest.approx(t["m_d"].max(), rel=1e-4))
    # Caption: failures counted per level; unstable trial counted, not plotted.
    assert "b = 0%: 5 plotted, 1 unstable" in md and "b = 10%: 4 plotted, 2 failed" in md and "b = 20%: 6 plotted" in md
    # The LQG reference lines are the rows' stored reference (the exact optimum), not a re-solve.
    assert f"J = {LQG_COST:.6g}" in md and f"m_d = {LQG_M_D:.6g}" in md
    moved = [dict(r, lqg_cost=2.0 * LQG_COST) for r in rows]
    assert f"J = {2.0 * LQG_COST:.6g}" in figures.perturbation_section(moved, tmp_path / "moved")


def test_level_stats_exact_and_failed_not_plotted() -> None:
    rows, truth = synthetic()
    stats = figures.level_stats([r for r in rows if r["problem"] == "doyle"])
    assert [s.b for s in stats] == [0.0, 0.1, 0.2]
    for s in stats:
        np.testing.assert_array_equal(s.m_d, truth[s.b]["m_d"])  # the plotted points: ok and stable only
        np.testing.assert_array_equal(s.cost, truth[s.b]["cost"])
        mean, std = s.mean_std(s.cost_ratio)
        assert mean == np.mean(truth[s.b]["ratio"]) and std == np.std(truth[s.b]["ratio"], ddof=1)
    assert [(s.n_ok, s.n_failed, s.n_unstable) for s in stats] == [(6, 0, 1), (4, 2, 0), (6, 0, 0)]


def test_plot_draws_exactly_the_trials(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, truth = synthetic()
    stats = figures.level_stats(rows)
    captured = {}
    monkeypatch.setattr(plt, "close", lambda fig: captured.setdefault("fig", fig))
    ref = Reference(cost=1.3e5, m_d=1.0007)
    figures.perturbation_figure(stats, "m_d", ref, tmp_path / "x.png", "t")
    ax = captured["fig"].axes[0]
    trials = [ln for ln in ax.lines if ln.get_marker() == "x"]
    xs = np.concatenate([ln.get_xdata() for ln in trials])
    ys = np.concatenate([ln.get_ydata() for ln in trials])
    np.testing.assert_array_equal(np.sort(ys), np.sort(np.concatenate([truth[b]["m_d"] for b in truth])))
    assert sorted(set(xs.tolist())) == [0.0, 10.0, 20.0]
    assert all(ln.get_color() == "b" for ln in trials)
    mean_line = next(ln for ln in ax.lines if ln.get_label() == "mean")
    np.testing.assert_allclose(mean_line.get_ydata(), [np.mean(truth[b]["m_d"]) for b in (0.0, 0.1, 0.2)], rtol=1e-15)
    red = [ln for ln in ax.lines if ln.get_color() == "r"]
    assert len(red) == 1 and np.all(np.asarray(red[0].get_ydata()) == 1.0007) and "1.0007" in red[0].get_label()
    plt.close(captured["fig"])


def test_selection_rules(tmp_path: Path) -> None:
    # Drawn only with >= 2 levels; rows whose series are not trials split by one level (LQG) never.
    one = [row("spinning-satellite", 0.1, 0)]
    two = one + [row("spinning-satellite", 0.3, 0)]
    assert figures.configurations(one) == {}
    assert list(figures.configurations(two)) == ["spinning-satellite"]
    rollout = [row("flexible", b, 0, method="rl-rollout") for b in (0.0, 0.4)]
    assert list(figures.configurations(rollout + one)) == ["flexible"]
    assert figures.perturbation_section([row("doyle", 0.0, 0, method="lqg")], tmp_path / "f") == ""
    assert not (tmp_path / "f").exists()
    # Two configurations of one problem (differing perturbation model) are not mixed.
    mixed = [row("doyle", b, 0, perturbation=k) for b in (0.0, 0.2) for k in ("episode", "disk")]
    md = figures.perturbation_section(mixed, tmp_path / "g")
    names = sorted(p.name for p in (tmp_path / "g").iterdir())
    assert len(names) == 4 and all(n.startswith("doyle_rl-search_perturbation-") for n in names)
    assert all(f"(g/{n})" in md for n in names)
    assert figures.level_value([0.1, 0.4, 0.2]) == 0.4 and figures.level_value(None) == 0.0


def test_deterministic_bytes(tmp_path: Path) -> None:
    stats = figures.level_stats(synthetic()[0])
    ref = Reference(cost=1.3e5, m_d=1.0007)
    a = figures.perturbation_figure(stats, "cost", ref, tmp_path / "a.png", "t").read_bytes()
    assert a == figures.perturbation_figure(stats, "cost", ref, tmp_path / "b.png", "t").read_bytes()


def test_registered_in_report(tmp_path: Path) -> None:
    assert figures.perturbation_section in SECTIONS
    rows, _ = synthetic()
    out = write_report(rows, tmp_path / "docs" / "results.md")
    text = out.read_text()
    name = "doyle_rl-search_md_vs_b.png"
    assert f"(figures/{name})" in text and (tmp_path / "docs" / "figures" / name).is_file()
    assert "Report errors" not in text or "bench.report.perturbation_figures" not in text.split("Report errors", 1)[1]


def test_levels_without_a_stable_trial_get_a_table_but_no_figure(tmp_path: Path) -> None:
    failed = [row("two-mass-spring", b, s, status="failed") for b in (0.0, 0.4) for s in (0, 1)]
    md = figures.perturbation_section(failed, tmp_path / "f")
    assert "No trial returned a stable controller: nothing to plot." in md
    assert "| 0.4 | 0/2 |" in md
    assert not (tmp_path / "f").exists()


def test_support_columns_count_and_average_only_trials_stable_over_their_set() -> None:
    def with_support(r: dict, stable: bool | None, expected: float, worst: float) -> dict:
        return {**r, "support_level": [0.3], "stable_over_support": stable, "cost_expected": expected,
                "cost_worst": worst}

    rows = [with_support(row("doyle", 0.3, 0), True, 2.0 * LQG_COST, 3.0 * LQG_COST),
            with_support(row("doyle", 0.3, 1), True, 4.0 * LQG_COST, 5.0 * LQG_COST),
            with_support(row("doyle", 0.3, 2), False, math.inf, math.inf),
            with_support(row("doyle", 0.3, 3), None, 9.0 * LQG_COST, 9.0 * LQG_COST),
            row("doyle", 0.3, 4),  # stored before support scores existed
            row("doyle", 0.0, 0)]
    stats = {s.b: s for s in figures.level_stats(rows)}
    s = stats[0.3]
    assert (s.n_support, s.n_support_stable, s.n_support_undetermined) == (4, 2, 1)
    np.testing.assert_allclose(s.expected_ratio, [2.0, 4.0], rtol=1e-12)
    body = {line[0]: line for line in figures.stats_table(list(stats.values()))}
    assert body["0.3"][5:] == ["2/4 (1 undetermined)", f"3 ± {np.std([2.0, 4.0], ddof=1):.3g}",
                               f"4 ± {np.std([3.0, 5.0], ddof=1):.3g}"]
    assert body["0"][5:] == ["—", "—", "—"]  # nominal training: no perturbation set
