"""Vectorised rollouts (`bench.toolkit.rollout`) against the exact Lyapunov cost and against themselves.

Confidence intervals: per-episode averages are independent (each episode has its own noise),
so the episodes are the batches of a batch-means estimate; the interval is Student-t at the
99.9% level. The seeds are fixed, so each test is deterministic; the level keeps it from being
fragile to a change of seed or size (a 0.1% miss rate per interval).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

import problems
from bench import Controller, exact_cost
from bench.kernel.errors import InvalidDataError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import closed_loop
from bench.toolkit.environment import make_environment
from bench.toolkit.perturbation import PerturbationLevel
from bench.toolkit.rollout import LinearPlant, rollout_costs

LEVEL = 0.999


def _ci(samples: np.ndarray) -> tuple[float, float]:
    n = samples.size
    return float(samples.mean()), float(stats.t.ppf(0.5 + LEVEL / 2, n - 1) * samples.std(ddof=1) / math.sqrt(n))


def _burn_in(problem, controller, gains=(1.0,)) -> int:
    """Steps for the covariance transient (which decays like rho^(2t)) to fall below 1e-10."""
    rho = max(closed_loop(replace(problem, B=problem.B * g), controller).spectral_radius() for g in gains)
    return int(math.ceil(math.log(1e-10) / (2 * math.log(rho))))


def _robust_doyle_controller() -> Controller:
    """LQG of Doyle's plant redesigned with input-side noise (loop-transfer recovery): GM ~ [0.68, 2.14]."""
    p = problems.get("doyle")
    design = replace(p, name="doyle-ltr", Q=p.C.T @ p.C, Bw=p.B, W=[[1e4]])
    return lqg_solution(design).controller


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_lqg_rollout_cost_matches_lyapunov_cost(name):
    p = problems.get(name)
    K = lqg_solution(p).controller
    costs = rollout_costs(LinearPlant.from_problem(p), [K], episodes=400, steps=4000,
                          burn_in=_burn_in(p, K), seed=11)[0]
    mean, hw = _ci(costs)
    J = exact_cost(p, K)
    assert abs(mean - J) <= hw, (mean, J, hw)
    assert hw < 0.05 * J  # the interval is informative, not vacuous


def test_static_feedthrough_and_fixed_gain_match_exact_cost():
    """A non-delayed controller (DK != 0, static) at a fixed input gain; exact cost includes Uv' R Uv V."""
    p = problems.get("flexible")
    K = Controller(AK=np.zeros((0, 0)), BK=np.zeros((0, 1)), CK=np.zeros((1, 0)), DK=[[0.02]], dt=p.Ts)
    g = np.array([0.8])
    J = exact_cost(replace(p, B=p.B * g), K)
    costs = rollout_costs(LinearPlant.from_problem(p), [K], episodes=400, steps=2000,
                          burn_in=_burn_in(p, K, gains=g), seed=3, input_gain=g)[0]
    mean, hw = _ci(costs)
    assert abs(mean - J) <= hw, (mean, J, hw)
    assert hw < 0.05 * J


def test_algebraic_loop_with_plant_feedthrough():
    """D != 0 with DK != 0: the rollout solves (I - DK D Delta) u = CK z + DK (C x + v) each step."""
    f = problems.get("flexible")
    p = replace(f, name="flexible-d", D=[[0.5]])
    K = Controller(AK=[[0.5]], BK=[[0.1]], CK=[[0.05]], DK=[[0.05]], dt=p.Ts)  # rho = 0.930
    J = exact_cost(p, K)
    costs = rollout_costs(LinearPlant.from_problem(p), [K], episodes=400, steps=2000,
                          burn_in=_burn_in(p, K), seed=5)[0]
    mean, hw = _ci(costs)
    assert abs(mean - J) <= hw, (mean, J, hw)
    assert hw < 0.05 * J


def test_per_episode_perturbation_matches_averaged_exact_cost():
    """With Delta = 1 + U[-b, b] per episode the expected cost is (1/2b) int J(1 + d) dd (Gauss-Legendre)."""
    p = problems.get("doyle")
    K = _robust_doyle_controller()
    b = 0.3
    nodes, weights = np.polynomial.legendre.leggauss(24)
    J = sum(0.5 * w * exact_cost(replace(p, B=p.B * (1 + b * x)), K) for x, w in zip(nodes, weights))
    nodes2, weights2 = np.polynomial.legendre.leggauss(48)
    J2 = sum(0.5 * w * exact_cost(replace(p, B=p.B * (1 + b * x)), K) for x, w in zip(nodes2, weights2))
    assert abs(J - J2) < 1e-6 * J  # converged far below the Monte Carlo interval (~1e-2 J)
    costs = rollout_costs(LinearPlant.from_problem(p), [K], episodes=400, steps=3000,
                          burn_in=_burn_in(p, K, gains=(1 - b, 1 + b)), seed=8, b=b)[0]
    mean, hw = _ci(costs)
    assert abs(mean - J) <= hw, (mean, J, hw)
    # the perturbation matters here: the nominal cost lies outside the interval
    assert abs(mean - exact_cost(p, K)) > hw


def test_common_random_numbers_and_padding():
    """Controllers in one call share noise; orders are zero-padded without changing any result."""
    p = problems.get("flexible")
    plant = LinearPlant.from_problem(p)
    K2 = lqg_solution(p).controller
    K0 = Controller(AK=np.zeros((0, 0)), BK=np.zeros((0, 1)), CK=np.zeros((1, 0)), DK=[[0.02]], dt=p.Ts)
    together = rollout_costs(plant, [K2, K0, K2], episodes=5, steps=300, seed=4, b=0.2)
    alone2 = rollout_costs(plant, [K2], episodes=5, steps=300, seed=4, b=0.2)
    alone0 = rollout_costs(plant, [K0], episodes=5, steps=300, seed=4, b=0.2)
    np.testing.assert_array_equal(together[0], together[2])
    np.testing.assert_allclose(together[0], alone2[0], rtol=1e-12)
    np.testing.assert_allclose(together[1], alone0[0], rtol=1e-12)
    assert len(set(together[0].tolist())) == 5  # episodes differ


def test_seed_reproducibility_and_gain_sampling():
    p = problems.get("doyle")
    plant = LinearPlant.from_problem(p)
    K = lqg_solution(p).controller
    a = rollout_costs(plant, [K], episodes=3, steps=50, seed=1)
    np.testing.assert_array_equal(a, rollout_costs(plant, [K], episodes=3, steps=50, seed=1))
    assert not np.array_equal(a, rollout_costs(plant, [K], episodes=3, steps=50, seed=2))
    g = PerturbationLevel.of([0.4, 0.1], 2).draw(np.random.default_rng(0), 20000, nominal_first=False)
    assert g.shape == (20000, 2)
    assert np.all(np.abs(g - 1) <= [0.4, 0.1])
    # uniform: mean 1, variance b^2/3 (standard errors ~ 0.4/sqrt(3*20000) = 0.0016)
    np.testing.assert_allclose(g.mean(axis=0), 1.0, atol=0.01)
    np.testing.assert_allclose(g.var(axis=0), np.array([0.4, 0.1]) ** 2 / 3, rtol=0.05)


def test_unstable_controller_gives_inf():
    p = problems.get("doyle")
    K = Controller(AK=[[0.0]], BK=[[0.0]], CK=[[0.0]], dt=p.Ts)  # open loop: Doyle's plant is unstable
    out = rollout_costs(LinearPlant.from_problem(p), [K], episodes=2, steps=20000, seed=0)
    assert np.all(np.isinf(out))


def test_environment_rollout_oracle():
    p = problems.get("doyle")
    env = make_environment(p)
    K = lqg_solution(p).controller
    one = env.rollout(K, episodes=4, steps=100, seed=9)
    assert one.shape == (4,)
    many = env.rollout([K, K], episodes=4, steps=100, seed=9)
    assert many.shape == (2, 4)
    np.testing.assert_array_equal(many[0], one)
    assert env.evaluations == 3
    np.testing.assert_array_equal(one, rollout_costs(LinearPlant.from_problem(p), [K], episodes=4, steps=100,
                                                     seed=9)[0])


@pytest.mark.parametrize("kwargs, field", [
    (dict(episodes=0), "episodes"),
    (dict(steps=1.5), "steps"),
    (dict(burn_in=-1), "burn_in"),
    (dict(b=1.2), "b"),
    (dict(b=[0.1, 0.2]), "b"),
    (dict(input_gain=[1.0, 1.0]), "input_gain"),
    (dict(input_gain=[1.0], b=0.1), "input_gain"),
])
def test_bad_arguments_name_the_field(kwargs, field):
    p = problems.get("doyle")
    K = lqg_solution(p).controller
    args = dict(episodes=2, steps=10, seed=0) | kwargs
    with pytest.raises(InvalidDataError) as err:
        rollout_costs(LinearPlant.from_problem(p), [K], **args)
    assert err.value.field == field


def test_wrong_controller_rejected():
    p = problems.get("doyle")
    with pytest.raises(InvalidDataError, match=r"controllers\[0\]\.dt"):
        rollout_costs(LinearPlant.from_problem(p), [Controller(AK=[[0.0]], BK=[[0.0]], CK=[[0.0]], dt=0.2)],
                      episodes=1, steps=1, seed=0)
    with pytest.raises(InvalidDataError, match=r"controllers\[0\]"):
        rollout_costs(LinearPlant.from_problem(p), ["not a controller"], episodes=1, steps=1, seed=0)
