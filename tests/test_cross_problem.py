"""bench.report.cross_problem: best costs at relative margin targets and performance profiles, on hand-made rows.

Four problems with a stored LQG reference (P1-P4), one without (P5); series A, B, C and a reference
series. At t = 1.5 (targets 1.5, 3.0, 1.8, 1.65), by hand:

    r_{p,s}    A     B     C          rho    A     B     C
    P1        2.0   4.0   3.0         P1    1     2     1.5
    P2        1.5   1.5   inf         P2    1     1     inf     (a tie)
    P3        inf   inf   inf         P3    inf   inf   inf     (no series meets the target)
    P4        3.0  12.0   6.0         P4    1     4     2

so over the 4 problems P_A = 3/4 from tau = 1; P_B = 1/4, 2/4, 3/4 from tau = 1, 2, 4; P_C = 1/4, 2/4
from tau = 1.5, 2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.report import cross_problem as cp
from bench.report.document import SECTIONS

LQG_M_D = {"P1": 1.0, "P2": 2.0, "P3": 1.2, "P4": 1.1, "P5": math.nan}
ORDER = {"P1": 3, "P2": 12, "P3": 5, "P4": None, "P5": 2}


def row(problem: str, label: str, m_d: float, ratio: float, status: str = "ok", stable: bool | None = True,
        reference: bool = False) -> dict:
    return {"problem": problem, "method": label.lower(), "method_id": f"{label.lower()}[{m_d:g}]",
            "series": {"label": label, "style": "pareto", "split": {}, "reference": reference},
            "status": status, "stable": stable, "m_d": m_d, "cost_ratio": ratio, "cost": 10.0 * ratio,
            "lqg_cost": 10.0, "lqg_m_d": LQG_M_D[problem], "problem_order": ORDER[problem]}


def ref(problem: str) -> dict:
    return row(problem, "Ref", LQG_M_D[problem], 1.0, reference=True)


ROWS = [
    ref("P1"), row("P1", "A", 1.6, 2.0), row("P1", "A", 1.4, 1.2), row("P1", "A", 2.0, 2.5), row("P1", "B", 1.5, 4.0),
    row("P1", "C", 2.0, 3.0),
    ref("P2"), row("P2", "A", 3.5, 1.5), row("P2", "B", 3.0, 1.5), row("P2", "C", 2.9, 1.1),
    row("P2", "C", math.nan, math.nan, status="failed", stable=None),
    ref("P3"), row("P3", "A", 1.7, 1.1), row("P3", "B", 1.9, math.inf, status="failed", stable=False),
    ref("P4"), row("P4", "A", 2.0, 3.0), row("P4", "B", 1.7, 12.0), row("P4", "C", 1.8, 6.0),
    row("P5", "A", 9.0, 1.0), row("P5", "D", 9.0, 1.0),
]
INF = math.inf


def test_compared_problems_and_series():
    comp = cp.compared(ROWS)
    assert list(comp.problems) == ["P1", "P2", "P3", "P4"] and comp.left_out == ("P5",)
    assert comp.lqg_m_d == {"P1": 1.0, "P2": 2.0, "P3": 1.2, "P4": 1.1}
    assert comp.series == ("A", "B", "C")  # the reference series is left out; D only ran on P5


def test_a_problem_with_only_its_reference_is_not_compared():
    # a plant where only the reference ran would count as a problem every series fails on
    LQG_M_D["P6"], ORDER["P6"] = 1.3, 40
    try:
        comp = cp.compared([*ROWS, ref("P6")])
    finally:
        del LQG_M_D["P6"], ORDER["P6"]
    assert list(comp.problems) == ["P1", "P2", "P3", "P4"] and comp.reference_only == ("P6",)


def test_best_costs_and_ratios_by_hand():
    costs = cp.best_costs(ROWS, 1.5)
    assert costs == {"P1": {"A": 2.0, "B": 4.0, "C": 3.0}, "P2": {"A": 1.5, "B": 1.5, "C": INF},
                     "P3": {"A": INF, "B": INF, "C": INF}, "P4": {"A": 3.0, "B": 12.0, "C": 6.0}}
    assert cp.performance_ratios(costs) == {
        "P1": {"A": 1.0, "B": 2.0, "C": 1.5}, "P2": {"A": 1.0, "B": 1.0, "C": INF},
        "P3": {"A": INF, "B": INF, "C": INF}, "P4": {"A": 1.0, "B": 4.0, "C": 2.0}}
    # At t = 1.1 (targets 1.1, 2.2, 1.32, 1.21) A's cheaper controller on P1 counts; P3 has A's only.
    assert cp.best_costs(ROWS, 1.1)["P1"] == {"A": 1.2, "B": 4.0, "C": 3.0}
    assert cp.best_costs(ROWS, 1.1)["P3"] == {"A": 1.1, "B": INF, "C": INF}
    assert cp.unsolved(ROWS, 1.5) == ["P3"] and cp.unsolved(ROWS, 1.1) == []


def test_performance_profile_by_hand():
    prof = cp.performance_profile(ROWS, 1.5)
    assert set(prof) == {"A", "B", "C"}
    expected = {"A": ([1.0], [0.75]), "B": ([1.0, 2.0, 4.0], [0.25, 0.5, 0.75]), "C": ([1.5, 2.0], [0.25, 0.5])}
    for s, (taus, fractions) in expected.items():
        np.testing.assert_array_equal(prof[s][0], taus)
        np.testing.assert_array_equal(prof[s][1], fractions)
    table = {s: [cp.profile_at(prof[s], tau) for tau in cp.TAUS] for s in prof}
    assert cp.TAUS == (1.0, 1.1, 1.5, 2.0, 4.0, INF)
    assert table == {"A": [0.75] * 6, "B": [0.25, 0.25, 0.25, 0.5, 0.75, 0.75], "C": [0.0, 0.0, 0.25, 0.5, 0.5, 0.5]}
    # At x2 (targets 2, 4, 2.4, 2.2) only P1 is met, by A (2.5) and C (3.0, rho 1.2); B never: empty, P = 0.
    at2 = cp.performance_profile(ROWS, 2.0)
    assert cp.unsolved(ROWS, 2.0) == ["P2", "P3", "P4"]
    assert {s: (t.tolist(), f.tolist()) for s, (t, f) in at2.items()} == {
        "A": ([1.0], [0.25]), "B": ([], []), "C": ([1.2], [0.25])}
    assert cp.profile_at(at2["B"], INF) == 0.0 and cp.profile_at(at2["C"], 1.1) == 0.0


def test_profile_table_rows_per_target_and_series():
    headers, body = cp.profile_table(ROWS, targets=(1.5,))
    assert headers == ["target", "series", "τ = 1", "τ = 1.1", "τ = 1.5", "τ = 2", "τ = 4", "ever"]
    assert body == [["x1.5", "A", "0.75", "0.75", "0.75", "0.75", "0.75", "0.75"],
                    ["x1.5", "B", "0.25", "0.25", "0.25", "0.50", "0.75", "0.75"],
                    ["x1.5", "C", "0.00", "0.00", "0.25", "0.50", "0.50", "0.50"]]


def test_problems_and_target_tables():
    headers, body = cp.problems_table(ROWS)
    assert headers == ["problem", "order", "LQG m_d", "largest m_d", "x LQG", "reached by"]
    assert body == [["P1", "3", "1", "2", "2", "A, C"],  # a tie: A and C both reach m_d = 2.0
                    ["P2", "12", "2", "3.5", "1.75", "A"],
                    ["P3", "5", "1.2", "1.7", "1.42", "A"],  # B's m_d 1.9 is unstable: not scored
                    ["P4", "—", "1.1", "2", "1.82", "A"]]  # order unknown (a row written before the column)
    headers, body = cp.target_table(ROWS, 1.5)
    assert headers == ["problem", "m_d >=", "A", "B", "C"]
    assert body == [["P1", "1.5", "**2**", "4", "3"], ["P2", "3", "**1.5**", "**1.5**", "—"],
                    ["P3", "1.8", "—", "—", "—"], ["P4", "1.65", "**3**", "12", "6"]]


def test_split_columns_keeps_lines_short_and_every_series_once():
    labels = [f"a-long-series-label-{i} (b=0.{i})" for i in range(9)]
    rows = [row(p, s, 5.0, 1.0 + i) for p in ("P1", "P2") for i, s in enumerate(labels)]
    headers, body = cp.target_table(rows, 1.5)
    parts = cp.split_columns(headers, body, keep=2)
    assert len(parts) > 1
    assert [h[:2] for h, _ in parts] == [["problem", "m_d >="]] * len(parts)
    assert [s for h, _ in parts for s in h[2:]] == labels
    from bench.report.tables import markdown_table

    for h, b in parts:
        assert max(map(len, markdown_table(h, b).splitlines())) <= cp.WIDTH
    assert cp.split_columns(["p", "x"], [["a", "1"]]) == [(["p", "x"], [["a", "1"]])]


def test_section_with_several_problems(tmp_path):
    assert SECTIONS[-1] is cp.cross_problem_section
    text = cp.cross_problem_section(ROWS, tmp_path / "figures")
    png = tmp_path / "figures" / cp.FIGURE
    assert png.is_file() and png.stat().st_size > 5000
    assert f"![performance profiles](figures/{cp.FIGURE})" in text
    assert "Left out (no LQG reference stored): `P5`." in text
    assert "| P4 | — | 1.1 | 2 | 1.82 | A |" in text
    assert "#### m_d >= m_d_LQG x 1.5\n\n| problem | m_d >= | A | B | C |" in text
    assert "| P2 | 3 | **1.5** | **1.5** | — |" in text
    assert "| x1.5 | B | 0.25 | 0.25 | 0.25 | 0.50 | 0.75 | 0.75 |" in text
    assert "No series meets `m_d >= m_d_LQG x 1.5` on: `P3`." in text
    assert "No series meets `m_d >= m_d_LQG x 2` on: `P2`, `P3`, `P4`." in text
    assert "| Ref " not in text and "| D " not in text
    assert max(map(len, text.splitlines()[1:])) <= 600  # the prose paragraphs; tables are short


@pytest.mark.parametrize("problems_", [["P1"], ["P1", "P5"]])
def test_section_needs_two_problems_with_a_reference(problems_, tmp_path):
    rows = [r for r in ROWS if r["problem"] in problems_]
    text = cp.cross_problem_section(rows, tmp_path / "figures")
    assert text == ("## Across problems\n\nThe cross-problem comparison needs at least two problems with a stored "
                    "LQG reference; these rows have 1 (`P1`).")
    assert not (tmp_path / "figures").exists()
    assert cp.cross_problem_section([], tmp_path) == ""
