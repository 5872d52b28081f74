"""bench.report.margin_tradeoff: matched-margin table, Pareto envelope, figure and report registration."""

import math

import pytest

import methods
from bench.report import margin_tradeoff as frontier
from bench.report.document import SECTIONS
from bench.report.margin_tradeoff import largest_margin


def _row(method, m_d, ratio, status="ok", stable=True, **params):
    return {"problem": "doyle", "method": method, "method_id": method, "params": params, "seed": 0,
            "series": methods.get(method).series.describe(method, params),
            "status": status, "stable": stable, "cost": ratio * 10.0, "cost_ratio": ratio, "alpha": 0.1, "m_d": m_d}


ROWS = [
    _row("lqg", 1.0007, 1.0),
    _row("hinf-lmi", 1.05, 1.5, weight=1.0), _row("hinf-lmi", 1.25, 2.3, weight=0.03),
    _row("hinf-lmi", 1.5, 3.7, weight=0.01),
    _row("rl-search", 1.3, 2.0, b=0.1), _row("rl-search", 1.15, 1.6, b=0.1), _row("rl-search", 1.45, 9.0, b=0.2),
    _row("ltr", 1.3, math.inf, stable=False, q=1.0), _row("ltr", 2.5, 1.0, status="failed", q=2.0),
]


def test_matched_table_lowest_cost_with_at_least_the_margin():
    table = {r[0]: r[1:] for r in frontier.matched_table(ROWS)}
    assert table["hinf-lmi"] == ["2.3", "2.3", "3.7", "—"]
    assert table["rl-search (b=0.1)"] == ["1.6", "2", "—", "—"]
    assert table["rl-search (b=0.2)"] == ["9", "9", "9", "—"]
    assert table["lqg"] == ["—", "—", "—", "—"]
    assert "ltr" not in table  # unstable and failed rows are not points


def test_lower_envelope_is_monotone():
    env = frontier.lower_envelope([(1.1, 2.0), (1.2, 1.5), (1.3, 3.0), (1.05, 1.8)])
    assert env == [(1.2, 1.5), (1.3, 3.0)]  # (1.05, 1.8) and (1.1, 2.0) are dominated by (1.2, 1.5)
    assert all(c1 >= c0 for (_, c0), (_, c1) in zip(env, env[1:]))


def test_section_writes_figure_and_is_registered(tmp_path):
    assert frontier.tradeoff_section in SECTIONS
    text = frontier.tradeoff_section(ROWS, tmp_path / "figures")
    png = tmp_path / "figures" / "tradeoff_doyle.png"
    assert png.exists() and png.stat().st_size > 5000
    assert "(figures/tradeoff_doyle.png)" in text and "m_d >= 1.4" in text
    assert frontier.tradeoff_section([], tmp_path) == ""


@pytest.mark.parametrize("m,expected", [(1.1, 1.5), (1.3, 3.7), (2.0, math.nan)])
def test_best_at_margin(m, expected):
    pts = frontier.points(ROWS)["hinf-lmi"]
    got = frontier.best_at_margin(pts, m)
    assert (math.isnan(got) and math.isnan(expected)) or got == pytest.approx(min(c for mm, c in pts if mm >= m))


def test_largest_margin_names_the_best_scored_controller():
    rows = [
        {"status": "ok", "stable": True, "cost_ratio": 1.0, "m_d": 1.001, "method": "lqg", "method_id": "lqg"},
        {"status": "ok", "stable": True, "cost_ratio": 4.0, "m_d": 1.7, "method": "x", "method_id": "x[m_d=1.7]"},
        {"status": "failed", "stable": None, "cost_ratio": float("nan"), "m_d": float("nan"), "method": "y"},
        {"status": "ok", "stable": False, "cost_ratio": float("inf"), "m_d": 1.0, "method": "z"},
    ]
    assert largest_margin(rows) == (1.7, "x[m_d=1.7]", 4.0)
    assert largest_margin(rows[2:]) is None


def test_rows_stored_before_series_existed_form_one_series_per_method():
    old = {"problem": "doyle", "method": "x", "status": "ok", "stable": True, "cost_ratio": 2.0, "m_d": 1.3,
           "series": {}}
    assert frontier.series_label(old) == "x" and frontier.points([old]) == {"x": [(1.3, 2.0)]}
