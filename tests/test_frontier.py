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
    # ROWS store no LQG reference: the table falls back to the absolute levels of MATCHED.
    assert frontier.matched_targets(ROWS) == frontier.Targets(frontier.MATCHED)
    table = {r[0]: r[1:] for r in frontier.matched_table(ROWS)}
    assert table["hinf-lmi"] == ["2.3", "2.3", "3.7", "—"]
    assert table["rl-search (b=0.1)"] == ["1.6", "2", "—", "—"]
    assert table["rl-search (b=0.2)"] == ["9", "9", "9", "—"]
    assert table["lqg"] == ["—", "—", "—", "—"]
    assert "ltr" not in table  # unstable and failed rows are not points


def _with_reference(rows, lqg_m_d=1.0007):
    return [dict(r, lqg_cost=10.0, lqg_m_d=lqg_m_d) for r in rows]


def test_matched_targets_are_relative_to_the_stored_lqg_margin():
    targets = frontier.matched_targets(_with_reference(ROWS))
    assert frontier.RELATIVE_MATCHED == (1.1, 1.25, 1.5, 2.0)
    assert targets.factors == frontier.RELATIVE_MATCHED and targets.relative
    assert targets.levels == tuple(1.0007 * t for t in frontier.RELATIVE_MATCHED)
    assert targets.headers() == ["x1.1 (m_d >= 1.101)", "x1.25 (m_d >= 1.251)", "x1.5 (m_d >= 1.501)",
                                 "x2 (m_d >= 2.001)"]
    # Levels 1.10077, 1.25088, 1.50105, 2.0014: m_d = 1.25 and 1.5 now fall just short of x1.25 and x1.5.
    table = {r[0]: r[1:] for r in frontier.matched_table(_with_reference(ROWS))}
    assert table["hinf-lmi"] == ["2.3", "3.7", "—", "—"]
    assert table["rl-search (b=0.1)"] == ["1.6", "2", "—", "—"]
    assert table["rl-search (b=0.2)"] == ["9", "9", "—", "—"]
    assert table["lqg"] == ["—", "—", "—", "—"]
    # A plant with a large LQG margin: the same points meet none of its targets.
    far = {r[0]: r[1:] for r in frontier.matched_table(_with_reference(ROWS, lqg_m_d=30.0))}
    assert set(map(tuple, far.values())) == {("—",) * 4}


def test_lower_envelope_is_monotone():
    env = frontier.lower_envelope([(1.1, 2.0), (1.2, 1.5), (1.3, 3.0), (1.05, 1.8)])
    assert env == [(1.2, 1.5), (1.3, 3.0)]  # (1.05, 1.8) and (1.1, 2.0) are dominated by (1.2, 1.5)
    assert all(c1 >= c0 for (_, c0), (_, c1) in zip(env, env[1:]))


def test_section_writes_figure_and_is_registered(tmp_path):
    assert frontier.tradeoff_section in SECTIONS
    text = frontier.tradeoff_section(ROWS, tmp_path / "figures")
    png = tmp_path / "figures" / "tradeoff_doyle.png"
    assert png.exists() and png.stat().st_size > 5000
    assert "(figures/tradeoff_doyle.png)" in text and "| series | m_d >= 1.1 | m_d >= 1.2 | m_d >= 1.4 |" in text
    assert "No LQG reference is stored with these rows: the table uses absolute margin levels." in text
    assert frontier.tradeoff_section([], tmp_path) == ""


def test_section_states_relative_targets_and_the_largest_margin(tmp_path):
    text = frontier.tradeoff_section(_with_reference(ROWS), tmp_path / "figures")
    assert "LQG disk gain margin m_d_LQG = 1.001." in text
    assert "| series | x1.1 (m_d >= 1.101) | x1.25 (m_d >= 1.251) | x1.5 (m_d >= 1.501) | x2 (m_d >= 2.001) |" in text
    assert "| hinf-lmi | 2.3 | 3.7 | — | — |" in text
    assert "absolute margin levels" not in text
    assert ("Largest disk margin of any scored controller here: m_d = 1.5, x1.5 the LQG margin, reached by "
            "`hinf-lmi` (cheapest: `hinf-lmi`, J/J_LQG = 3.7)") in text


@pytest.mark.parametrize("m,expected", [(1.1, 1.5), (1.3, 3.7), (2.0, math.nan)])
def test_best_at_margin(m, expected):
    pts = frontier.points(ROWS)["hinf-lmi"]
    got = frontier.best_at_margin(pts, m)
    assert (math.isnan(got) and math.isnan(expected)) or got == pytest.approx(min(c for mm, c in pts if mm >= m))


def test_largest_margin_names_the_series_and_the_cheapest_controller():
    def point(method_id, m_d, ratio, label, status="ok", stable=True):
        return {"status": status, "stable": stable, "cost_ratio": ratio, "m_d": m_d, "method": method_id.split("[")[0],
                "method_id": method_id, "series": {"label": label}}

    rows = [
        point("lqg", 1.001, 1.0, "lqg"),
        point("x[m_d=1.7]", 1.7, 4.0, "x"),
        point("y", float("nan"), float("nan"), "y", status="failed", stable=None),
        point("z", 1.0, float("inf"), "z", stable=False),
    ]
    assert largest_margin(rows) == frontier.LargestMargin(1.7, ("x",), "x[m_d=1.7]", 4.0)
    assert largest_margin(rows[2:]) is None
    # Two series at the same largest margin: both are named, the cheaper row is the one quoted.
    tied = rows + [point("w[k=2]", 1.7, 3.0, "w (k=2)"), point("v", 1.9, 9.0, "v", stable=False)]
    assert largest_margin(tied) == frontier.LargestMargin(1.7, ("w (k=2)", "x"), "w[k=2]", 3.0)
    assert frontier.largest_margin_text(largest_margin(tied), 1.001) == (
        "Largest disk margin of any scored controller here: m_d = 1.7, x1.7 the LQG margin, reached by `w (k=2)`, "
        "`x` (cheapest: `w[k=2]`, J/J_LQG = 3); a lower bound on the largest achievable.")
    assert ", x" not in frontier.largest_margin_text(largest_margin(tied)).split("reached")[0]


def test_rows_stored_before_series_existed_form_one_series_per_method():
    old = {"problem": "doyle", "method": "x", "status": "ok", "stable": True, "cost_ratio": 2.0, "m_d": 1.3,
           "series": {}}
    assert frontier.series_label(old) == "x" and frontier.points([old]) == {"x": [(1.3, 2.0)]}
