"""hinf-lmi: gamma agrees with slycot's Riccati-based sb10dd; the reconstructed controller attains it."""

import numpy as np
import pytest

import bench
import methods
import problems
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import hinf_norm
from bench.toolkit.generalized_plant import (
    disk_channel,
    h2_channel,
    lqg_plant,
    tradeoff_plant,
)

slycot = pytest.importorskip("slycot")

from bench.kernel.lti import dlyap
from bench.toolkit.riccati_reference import sb10dd_gamma  # noqa: E402 - needs slycot

# Cells where sb10dd's assumptions (A1)-(A4) hold (D12, D21 full rank; no unit-circle zeros) and
# the current-form LMI solves to 'optimal' (chosen when only 'optimal' solves were accepted; inaccurate
# solves that verify are covered by tests/test_hinf_synthesis.py). Which
# boeing747 weights end 'optimal' rather than 'optimal_inaccurate' depends on the last digits of
# the LQG-balancing transform: with the scipy DARE that bench.kernel.lqg_solution pins, 0.3 and 3 do, 0.1 does not.
CASES = [("doyle", 0.1), ("doyle", 1.0), ("flexible", 1.0), ("flexible", 10.0), ("distillation", 1.0),
         ("spinning-satellite", 1.0), ("spinning-satellite", 10.0), ("boeing747-lateral", 0.3)]


@pytest.mark.parametrize("name,weight", CASES)
def test_gamma_matches_sb10dd_within_1_percent(name, weight):
    p = problems.get(name)
    s = methods.get("hinf-lmi").synthesize(p, {"weight": weight, "form": "current"}, 0)
    P = tradeoff_plant(p, weight, lqg_solution(p).cost)
    g_ric = sb10dd_gamma(P, hi=10 * s.info["gamma"])
    assert s.info["gamma"] == pytest.approx(g_ric, rel=1e-2)


@pytest.mark.parametrize("name,weight,form", [("doyle", 0.1, "delayed"), ("doyle", 1.0, "current"),
                                              ("flexible", 1.0, "delayed"), ("flexible", 10.0, "current"),
                                              ("two-mass-spring", 1.0, "delayed"), ("distillation", 1.0, "delayed")])
def test_reconstructed_controller_attains_gamma(name, weight, form):
    p = problems.get(name)
    s = methods.get("hinf-lmi").synthesize(p, {"weight": weight, "form": form}, 0)
    P = tradeoff_plant(p, weight, lqg_solution(p).cost)  # original coordinates
    norm = hinf_norm(*P.close(s.controller), P.dt).value  # independent BBBS norm
    assert norm == pytest.approx(s.info["gamma"], rel=5e-3)
    assert s.controller.is_delayed == (form == "delayed")
    assert bench.score(p, s.controller).stable


def test_generalized_plant_channels_are_cost_and_disk_margin():
    # ||h2 channel||_2^2 = LQG cost and ||disk channel||_inf = 1/alpha, for the LQG controller.

    p = problems.get("flexible")
    K = lqg_solution(p).controller
    A, B, C, D = h2_channel(p).close(K)
    X = dlyap(A, B @ B.T)
    assert np.trace(C @ X @ C.T + D @ D.T) == pytest.approx(lqg_solution(p).cost, rel=1e-9)
    g = hinf_norm(*disk_channel(p).close(K), p.Ts).value
    assert 1.0 / g == pytest.approx(bench.score(p, K).alpha, rel=1e-8)
    assert lqg_plant(p).B1.shape[1] == 1 + 1 + 1


def test_weight_must_be_positive():
    with pytest.raises(bench.InvalidDataError, match="weight"):
        methods.get("hinf-lmi").synthesize(problems.get("doyle"), {"weight": 0.0, "form": "delayed"}, 0)
