"""Scores over the whole input-perturbation set (`bench.kernel.support`) against independent checks.

References: closed-loop eigenvalues on a dense gain sweep, assembled here from the plant and
controller matrices (not through the scorer's interconnection); Monte Carlo over the perturbation
distribution with the exact cost of each sampled plant; a dense trapezoid rule.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import problems
from bench import Controller
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import exact_cost
from bench.kernel.support import RTOL, support_scores
from methods.ltr import Ltr


def _ltr(name: str, q: float) -> Controller:
    return Ltr().synthesize(problems.get(name), {"q": q, "form": "delayed"}, seed=0).controller


def _radius(p, K: Controller, gains) -> float:
    """Spectral radius of ``[[A + B G DK C, B G CK], [BK C, AK]]`` (strictly proper plant)."""
    BG = p.B * np.asarray(gains, dtype=float)[None, :]
    Acl = np.block([[p.A + BG @ K.DK @ p.C, BG @ K.CK], [K.BK @ p.C, K.AK]])
    return float(np.max(np.abs(np.linalg.eigvals(Acl))))


def _mc(p, K, b, n, seed=0) -> tuple[float, float]:
    g = np.random.default_rng(seed).uniform(1 - b, 1 + b, size=(n, p.n_inputs))
    J = np.array([exact_cost(p, K, input_gain=x) for x in g])
    return float(J.mean()), float(J.std(ddof=1) / math.sqrt(n))


@pytest.mark.parametrize("name,q,b", [("doyle", 100.0, 0.1), ("flexible", 10.0, 0.3), ("flexible", 100.0, 0.5)])
def test_one_input_stable_support_against_sweep_trapezoid_and_monte_carlo(name, q, b):
    p, K = problems.get(name), _ltr(name, q)
    s = support_scores(p, K, b)
    gains = np.linspace(1 - b, 1 + b, 4001)
    assert s.stable and max(_radius(p, K, [g]) for g in gains[::20]) < 1.0
    J = np.array([exact_cost(p, K, input_gain=[g]) for g in gains])
    trapezoid = float(np.sum(0.5 * (J[1:] + J[:-1]) * np.diff(gains)) / (2 * b))
    # The trapezoid's error with 4000 intervals is O(h^2 J'') ~ 1e-7 relative here; the quadrature's is RTOL.
    assert s.cost_expected == pytest.approx(trapezoid, rel=1e-6)
    mean, se = _mc(p, K, b, 400)
    assert abs(s.cost_expected - mean) < 4 * se  # 4 standard errors, seeded
    assert s.tolerance <= RTOL
    assert s.cost_worst >= J.max() * (1 - 1e-12) and s.cost_worst <= J.max() * (1 + 1e-6)


@pytest.mark.parametrize("name,q,b", [("doyle", 0.0, 0.1), ("doyle", 100.0, 0.3), ("flexible", 10.0, 0.5)])
def test_one_input_unstable_somewhere_on_the_support_gets_infinite_cost(name, q, b):
    p, K = problems.get(name), _ltr(name, q)
    s = support_scores(p, K, b)
    sweep = [_radius(p, K, [g]) for g in np.linspace(1 - b, 1 + b, 2001)]
    assert max(sweep) >= 1.0  # the independent sweep finds a destabilising gain
    assert s.stable is False and s.cost_expected == math.inf and s.cost_worst == math.inf
    assert _radius(p, K, s.worst_gains) >= 1.0 - 1e-9  # the reported gain is at or beyond the margin


def test_several_inputs_certified_against_a_grid_and_monte_carlo():
    name, b = "boeing747-lateral", 0.3
    p, K = problems.get(name), lqg_solution(problems.get(name)).controller
    s = support_scores(p, K, b)
    assert s.stable is True and s.certificate.startswith("certified")
    g = np.linspace(1 - b, 1 + b, 31)
    assert max(_radius(p, K, [x, y]) for x in g for y in g) < 1.0
    mean, se = _mc(p, K, b, 600, seed=3)
    assert abs(s.cost_expected - mean) < 4 * se
    assert s.tolerance <= RTOL
    grid_worst = max(exact_cost(p, K, input_gain=[x, y]) for x in g[::3] for y in g[::3])
    assert s.cost_worst >= grid_worst * (1 - 1e-12)


def test_several_inputs_unstable_on_the_support_is_found():
    p = problems.get("HE1")
    K = lqg_solution(p).controller
    s = support_scores(p, K, 0.6)
    assert s.stable is False and s.cost_expected == math.inf
    assert _radius(p, K, s.worst_gains) >= 1.0  # a genuine counterexample, checked independently


def test_per_channel_levels_and_bad_levels():
    p = problems.get("boeing747-lateral")
    K = lqg_solution(p).controller
    s = support_scores(p, K, (0.1, 0.3))
    assert s.levels == (0.1, 0.3) and s.stable
    assert support_scores(p, K, 0.0).cost_expected == exact_cost(p, K)  # b = 0: the nominal plant
    with pytest.raises(ValueError, match="levels"):
        support_scores(p, K, (0.1, 0.2, 0.3))
    with pytest.raises(ValueError, match="levels"):
        support_scores(p, K, 1.2)
