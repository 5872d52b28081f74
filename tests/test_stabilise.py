"""Discount annealing (bench/toolkit/stabilise.py) and the searches that start from it without a box."""

from __future__ import annotations

import numpy as np
import pytest

import bench
import methods
import problems
from bench.harness.runner import Cell, resolve, run_cell
from bench.kernel.errors import MethodError
from bench.toolkit import stabilise
from bench.toolkit.environment import make_environment
from bench.toolkit.policies import search_box, search_form
from bench.toolkit.stabilise import anneal, start_points


def _unstable_plant(seed=1, n=6, m=2, p=2, rho=1.3):
    """A random open-loop unstable MIMO plant (three of its six modes outside the unit circle for seed 1)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= rho / np.max(np.abs(np.linalg.eigvals(A)))
    return problems.Problem(name=f"unstable-{seed}", A=A, B=rng.standard_normal((n, m)), Bw=np.eye(n),
                            C=rng.standard_normal((p, n)), Q=np.eye(n), R=np.eye(m), W=np.eye(n), V=np.eye(p),
                            Ts=1.0)


class PolicyCostOnly:
    """An environment offering nothing but ``spec`` and ``policy_cost``."""

    def __init__(self, problem):
        self._env = make_environment(problem)
        self.spec = self._env.spec
        self.calls = 0

    def policy_cost(self, *args, **kwargs):
        self.calls += 1
        return self._env.policy_cost(*args, **kwargs)


def _anneal(p, seed=0, chains=4, **kw):
    env = PolicyCostOnly(p)
    par = search_form("auto", 0, p.n_inputs, p.n_outputs, p.n_states)
    theta0 = start_points(np.random.default_rng(seed), chains, par.n_theta, 1e-3)
    return env, par, anneal(env, par, theta0, **kw)


@pytest.mark.parametrize("name", ["two-mass-spring", "unstable"])
def test_annealing_reaches_discount_one_with_stabilising_policies(name):
    p = _unstable_plant() if name == "unstable" else problems.get(name)
    env, par, res = _anneal(p)
    assert env.calls > 0
    # u ~ 0 does not stabilise either plant (poles on or outside the unit circle): J_1 is infinite at
    # the start, so the first discount is below 1 ...
    assert np.all(res.first_discount < 1.0)
    # ... and the chains end at discount 1 with policies the scorer finds stabilising.
    assert res.reached.sum() >= 3 and np.all(res.discount[res.reached] == 1.0) and res.raises >= 2
    for theta in res.theta[res.reached]:
        assert bench.score(p, par.controller(theta, p.Ts)).stable


def test_annealing_is_deterministic_for_a_seed():
    p = _unstable_plant()
    a, b = _anneal(p, seed=3)[2], _anneal(p, seed=3)[2]
    np.testing.assert_array_equal(a.theta, b.theta)
    assert not np.array_equal(a.theta, _anneal(p, seed=4)[2].theta)


def test_annealing_out_of_budget_is_a_method_error():
    with pytest.raises(MethodError, match="reached discount 1 within 2 gradient steps"):
        _anneal(_unstable_plant(), max_steps=2)


def test_collapsed_backtracking_restarts_from_the_scaled_gradient():
    # An ascent direction fails every trial; once alpha falls below ALPHA_MIN the chain restarts with
    # H = step / |g| I and alpha = 1, and that restarted step lowers the cost.
    p = problems.get("DIS5")
    env = make_environment(p)
    par = search_form("auto", 0, p.n_inputs, p.n_outputs, p.n_states)
    theta = start_points(np.random.default_rng(1), 1, par.n_theta, 1e-3)
    draw, gamma = stabilise.nominal_draw(p.n_inputs), np.array([0.55])
    J, g = stabilise.expected_cost(env, par, theta, draw, discount=gamma)
    ascent = -np.eye(par.n_theta)[None]
    alpha = np.array([1.5 * stabilise.ALPHA_MIN])
    th, J1, g1, H1, a1 = stabilise._step(env, par, draw, theta, J, g, ascent, alpha, gamma, 1e-3)
    np.testing.assert_array_equal(th, theta)
    assert a1[0] == 1.0
    np.testing.assert_allclose(H1[0], 1e-3 / np.linalg.norm(g) * np.eye(par.n_theta), rtol=1e-12)
    th2, J2, *_ = stabilise._step(env, par, draw, th, J1, g1, H1, a1, gamma, 1e-3)
    assert J2[0] < J[0] and not np.array_equal(th2, theta)


def test_annealing_stabilises_the_ill_conditioned_dis5():
    # DIS5: four unstable modes (|z| 1.17-1.23), inputs entering with gains ~0.02, J_LQG = 3.3e6.
    # Measured with seed 1: 6 of 8 chains at discount 1 within 1000 steps (3 without the restart).
    p = problems.get("DIS5")
    env, par, res = _anneal(p, seed=1, chains=8, max_steps=1000)
    assert res.reached.sum() >= 5
    assert bench.score(p, par.controller(res.theta[np.argmax(res.reached)], p.Ts)).stable


RL = methods.get("rl-search")


@pytest.mark.parametrize("name, b", [("two-mass-spring", 0.0), ("two-mass-spring", 0.3), ("unstable", 0.0)])
def test_rl_search_without_a_box_returns_a_stable_controller(name, b):
    p = _unstable_plant() if name == "unstable" else problems.get(name)
    params = resolve(RL, p, {"b": b, "n_init": 4, "n_steps": 10, "n_pert": 3})
    assert params["box_low"] == () and search_box((), (), search_form("auto", 0, 1, 1, 2)) is None
    syn = RL.synthesize(make_environment(p), params, seed=0)
    s = bench.score(p, syn.controller)
    assert s.stable and s.cost_ratio >= 1.0 - 1e-9
    assert syn.info["annealing_steps"] > 0 and syn.info["annealed_chains"] >= 1
    again = RL.synthesize(make_environment(p), params, seed=0)
    assert again.info["theta"] == syn.info["theta"]


def test_structured_frontier_starts_from_annealed_policies():
    # distillation: quick (two states); on two-mass-spring the default four starts take minutes.
    m = methods.get("structured-frontier")
    p = problems.get("distillation")
    syn = m.synthesize(p, resolve(m, p, {"m_d": 1.2, "n_starts": 1}), 0)
    s = bench.score(p, syn.controller)
    assert s.stable and s.m_d >= 1.2 * (1 - 1e-9) and s.cost_ratio < 1.01


def test_rl_rollout_without_a_box_is_skipped_with_its_reason_and_a_clear_error_if_called():
    m = methods.get("rl-rollout")
    p = problems.get("two-mass-spring")
    with pytest.raises(MethodError, match="no search box"):
        m.synthesize(make_environment(p), resolve(m, p, {}), 0)
    row = run_cell(Cell("two-mass-spring", "rl-rollout", {}, 0))
    assert row["status"] == "skipped" and "no search box" in row["error"]
    # a box given as parameters is honoured: the cell is run (tiny budget; ok or failed, not skipped)
    n_theta = search_form("auto", 0, p.n_inputs, p.n_outputs, p.n_states).n_theta
    box = {"box_low": (-1.0,) * n_theta, "box_high": (1.0,) * n_theta, "n_init": 1, "max_draws": 1, "episode_steps": 40,
           "burn_in": 0, "screen_episodes": 1}
    row = run_cell(Cell("two-mass-spring", "rl-rollout", box, 0))
    assert row["status"] in ("ok", "failed")


def test_bfgs_update_is_the_product_form_and_meets_the_secant_condition():
    # Nocedal & Wright Eq. (6.17): H+ = (I - rho s y') H (I - rho y s') + rho s s', rho = 1 / (y's).
    rng = np.random.default_rng(0)
    n = 7
    A = rng.standard_normal((3, n, n))
    H = A @ A.transpose(0, 2, 1) + np.eye(n)
    s = rng.standard_normal((3, n))
    y = s + 0.1 * rng.standard_normal((3, n))
    y[2] = -s[2]  # negative curvature: no update
    out = stabilise._bfgs(H, s, y)
    for c in range(2):
        rho = 1.0 / (s[c] @ y[c])
        V = np.eye(n) - rho * np.outer(s[c], y[c])
        np.testing.assert_allclose(out[c], V @ H[c] @ V.T + rho * np.outer(s[c], s[c]), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[c] @ y[c], s[c], rtol=1e-12)
    np.testing.assert_array_equal(out[2], H[2])
