"""The report's view of a refined series: finest rows in the trade-off sections, all of them in the convergence table."""

from __future__ import annotations

from pathlib import Path

import methods
from bench.report.convergence import convergence_section
from bench.report.margin_tradeoff import points
from bench.report.series import finest


def _row(n: int, factor: float, cost: float, status: str = "ok") -> dict:
    params = {**methods.get("youla-frontier").defaults(), "n_basis": n, "m_d_factor": factor}
    return {"problem": "doyle", "method": "youla-frontier", "seed": 0, "params": params, "status": status,
            "stable": status == "ok", "cost_ratio": cost if status == "ok" else None, "m_d": 1.3,
            "series": methods.get("youla-frontier").series.describe("youla-frontier", params)}


ROWS = [_row(4, 1.25, 3.0), _row(8, 1.25, 2.5), _row(16, 1.25, 2.4), _row(4, 1.5, 5.0), _row(8, 1.5, 5.2),
        _row(16, 1.5, 0.0, status="skipped")]
LQG = {"problem": "doyle", "method": "lqg", "seed": 0, "params": {}, "status": "ok", "stable": True,
       "cost_ratio": 1.0, "m_d": 1.0007, "series": {"label": "lqg", "reference": True}}


def test_the_trade_off_sections_see_only_the_finest_scored_value_of_each_configuration():
    kept = finest(ROWS + [LQG])
    # at m_d_factor 1.5 the finest cell was skipped: the finest scored one (n_basis = 8) stays in view
    assert [(r["params"]["n_basis"], r["params"]["m_d_factor"]) for r in kept if r["method"] != "lqg"] == \
        [(16, 1.25), (8, 1.5)]
    assert LQG in kept
    assert points(kept)["youla-frontier"] == [(1.3, 2.4), (1.3, 5.2)]


def test_the_convergence_table_lists_every_value_and_checks_monotonicity(tmp_path: Path):
    text = convergence_section(ROWS + [LQG], tmp_path)
    assert "| configuration | n_basis=4 | n_basis=8 | n_basis=16 | non-increasing |" in text
    lines = [ln for ln in text.splitlines() if ln.startswith("| ") and "m_d_factor" in ln]
    assert len(lines) == 2
    assert lines[0] == "| m_d_factor=1.25 | 3 | 2.5 | 2.4 | yes |"
    assert "| 5 | 5.2 | skipped | no |" in lines[1]
    assert convergence_section([LQG], tmp_path) == ""


def test_a_bound_series_is_drawn_as_the_reference_line(tmp_path: Path, monkeypatch):
    import matplotlib.axes

    from bench.report.margin_tradeoff import tradeoff_figure

    calls = []
    original = matplotlib.axes.Axes.plot

    def spy(self, *args, **kwargs):
        calls.append(kwargs)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
    assert ROWS[0]["series"]["style"] == "bound"
    assert tradeoff_figure("doyle", finest(ROWS + [LQG]), tmp_path / "t.png").exists()
    bound = [c for c in calls if c.get("label", "").startswith("youla-frontier")]
    assert len(bound) == 1 and bound[0]["color"] == "black" and bound[0]["linestyle"] == "--"


def test_the_matched_table_lists_a_bound_series_first():
    from bench.report.margin_tradeoff import matched_table

    other = dict(_row(16, 1.25, 2.0), method="a-method", series={"label": "a-method", "style": "pareto"})
    body = matched_table(finest(ROWS + [other]), [1.2])
    assert [b[0] for b in body] == ["youla-frontier", "a-method"]
