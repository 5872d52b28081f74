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
    # The Riccati route on the disk channel (regular after the bilinear map): its controller's certified
    # norm gives m_d_max, and the scorer measures the same controller. Measured 2.23064 (the route builds at
    # 1.00003 x its bisection edge), against 2.2307 for structured-frontier's best scored controller
    # (docs/baselines.md); the bound on any LTI controller's m_d on Doyle's plant is 3.167
    # (tests/test_structured_frontier.py). Bounds: within 1e-3 of structured-frontier's, and below 3.167.
    assert 2.2307 * (1 - 1e-3) <= s.info["m_d_max_attained"] <= 3.167
    assert s.info["m_d_max"] == pytest.approx(s.info["m_d_max_attained"], rel=1e-6)
    assert s.info["m_d_max_regular"] and s.info["disk_level_refused"] > 0
    f = methods.get("h2hinf-lmi").synthesize(problems.get("flexible"), {"m_d": 1.1, "m_d_factor": 1.25, "form": "delayed"}, 0)
    assert math.isinf(f.info["m_d_max"])  # stable plant: K = 0 gives S_i = I


def test_target_above_max_fails_cleanly():
    with pytest.raises(bench.MethodError) as err:
        methods.get("h2hinf-lmi").synthesize(problems.get("doyle"), {"m_d": 3.0, "m_d_factor": 1.25, "form": "delayed"}, 0)
    assert err.value.verdict == "infeasible"  # above m_d_max = 2.231, certified by the Riccati route
    with pytest.raises(bench.InvalidDataError, match="m_d"):
        methods.get("h2hinf-lmi").synthesize(problems.get("doyle"), {"m_d": 0.9, "m_d_factor": 1.25, "form": "delayed"}, 0)


def test_unreachable_target_is_infeasible_with_its_certificate():
    # DIS5 at 2 x m_d_LQG: the target needs ||S_i - I/2|| <= 1.297, and the Riccati route refuses every level
    # up to 1.945 on the (regular) disk channel: a certified verdict, not a solver failure, and no SDP is run.
    from bench.harness.runner import Cell, resolve, run_cell

    m = methods.get("h2hinf-lmi")
    row = run_cell(Cell("DIS5", "h2hinf-lmi", resolve(m, "DIS5", {"m_d_factor": 2.0}), 0))
    assert row["status"] == "failed" and row["solver_status"] == "infeasible (raised MethodError)"
    assert "Riccati route refuses every level up to" in row["error"]
    with pytest.raises(bench.MethodError) as err:
        m.synthesize(problems.get("DIS5"), {"m_d": 0.0, "m_d_factor": 2.0, "form": "delayed"}, 0)
    assert err.value.verdict == "infeasible"
