"""h2hinf-lmi: every point meets its target when re-scored; the curve is monotone; Doyle's largest margin."""

import math

import pytest

import bench
import methods
import problems
from bench.kernel.margins import alpha_of, m_d_of


def test_alpha_m_d_round_trip():
    for m in (1.05, 1.2, 2.0, 10.0):
        assert m_d_of(alpha_of(m)) == pytest.approx(m, rel=1e-12)


@pytest.mark.parametrize("name,targets", [("doyle", (1.05, 1.1, 1.2)), ("flexible", (1.1, 1.4, 2.0))])
def test_points_feasible_and_monotone(name, targets):
    p = problems.get(name)
    costs = []
    for t in targets:
        s = methods.get("h2hinf-lmi").synthesize(p, {"m_d": t, "m_d_factor": 1.25, "form": "delayed"}, 0)
        sc = bench.score(p, s.controller)
        assert sc.stable and sc.m_d >= t
        assert sc.cost <= s.info["cost_bound"] * (1 + 1e-6)  # the SDP bound is an upper bound
        costs.append(sc.cost)
    assert all(c1 >= c0 for c0, c1 in zip(costs, costs[1:]))


def test_largest_disk_margin():
    s = methods.get("h2hinf-lmi").synthesize(problems.get("doyle"), {"m_d": 1.1, "m_d_factor": 1.25, "form": "delayed"}, 0)
    # The SDP's level is attained by a scored controller to 0.1% (certified). The regularised disk SDP
    # is singular (docs/baselines.md), so where Clarabel stops depends on its release: 2.1652, attained
    # 2.1654, with Clarabel 0.11.1; 2.1559 / 2.1562 with the Clarabel release before it. It
    # stays above 2.15 (both) and below 3.167, the bound on any LTI controller's m_d on Doyle's plant
    # (tests/test_structured_frontier.py::test_infeasible_target_is_a_method_error).
    assert 2.15 <= s.info["m_d_max_attained"] <= 3.167
    assert s.info["m_d_max"] <= s.info["m_d_max_attained"] * 1.001
    f = methods.get("h2hinf-lmi").synthesize(problems.get("flexible"), {"m_d": 1.1, "m_d_factor": 1.25, "form": "delayed"}, 0)
    assert math.isinf(f.info["m_d_max"])  # stable plant: K = 0 gives S_i = I


def test_target_above_max_fails_cleanly():
    with pytest.raises(bench.MethodError):
        methods.get("h2hinf-lmi").synthesize(problems.get("doyle"), {"m_d": 3.0, "m_d_factor": 1.25, "form": "delayed"}, 0)
    with pytest.raises(bench.InvalidDataError, match="m_d"):
        methods.get("h2hinf-lmi").synthesize(problems.get("doyle"), {"m_d": 0.9, "m_d_factor": 1.25, "form": "delayed"}, 0)
