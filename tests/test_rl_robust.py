"""rl-robust and the probe oracles it measures the loop with.

Oracles: the exact input sensitivity against the scorer's closed-loop realisation of ``S_i`` and its
gradient against central differences; the exact peak against the scored disk margin; the simulated
probe against the exact response within its confidence interval; counts; no plant matrix in any
answer. Method: exact mode reaches structured-frontier's solution (the same local search on the
same starts, every number from the environment), rollout mode meets the target from simulated data
on a small budget; a relative target is stated to the method as a number by the harness.
"""

from __future__ import annotations

import ast
import math
import pathlib

import numpy as np
import pytest

import bench
import methods
import problems
from bench.harness import runner
from bench.kernel.errors import InvalidDataError
from bench.kernel.margins import alpha_of
from bench.kernel.scoring import closed_loop, input_sensitivity, lqg_reference
from bench.toolkit.environment import make_environment
from bench.toolkit.oracle import PolicyOracle
from bench.toolkit.policies import make, search_form

METHOD = methods.get("rl-robust")


def _stable_policies(name: str, count: int, seed: int = 0) -> tuple[object, object, np.ndarray]:
    """``count`` stabilising policies drawn in the problem's own box (its policy form)."""
    problem = problems.get(name)
    box = problem.settings["*"]
    par = search_form(box["parametrisation"], box["order"], problem.n_inputs, problem.n_outputs, problem.n_states)
    draws = np.random.default_rng(seed).uniform(box["box_low"], box["box_high"], size=(20000, par.n_theta))
    return problem, par, draws[PolicyOracle(problem, par)(draws, gradient=False).stable][:count]


def _realised(problem, controller, w: np.ndarray) -> np.ndarray:
    """``S_i(e^{jw})`` from the scorer's closed-loop realisation (`bench.kernel.scoring.input_sensitivity`)."""
    A, B, C, D = input_sensitivity(closed_loop(problem, controller))
    return np.array([C @ np.linalg.solve(np.exp(1j * x) * np.eye(A.shape[0]) - A, B) + D for x in w])


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_exact_sensitivity_is_the_closed_loop_realisation_and_its_gradient_the_finite_difference(name):
    problem, par, theta = _stable_policies(name, 3)
    env = make_environment(problem)
    w = np.linspace(1e-3, math.pi, 41)
    res = env.input_sensitivity(par, theta, w)
    assert res.response.shape == (3, 41, 1, 1) and res.gradient.shape == (3, 41, 1, 1, par.n_theta)
    for i in range(3):
        ref = _realised(problem, par.controller(theta[i], problem.Ts), w)
        # two independent linear-algebra routes to the same rational function: rounding only
        np.testing.assert_allclose(res.response[i], ref, rtol=1e-10)
    # central differences (h = 1e-6 relative): truncation O(h^2 |S'''|) and rounding O(eps / h) are ~1e-10
    h = 1e-6 * np.maximum(1.0, np.abs(theta[0]))
    for k in range(par.n_theta):
        step = np.zeros(par.n_theta)
        step[k] = h[k]
        pm = env.input_sensitivity(par, np.array([theta[0] + step, theta[0] - step]), w, gradient=False).response
        fd = (pm[0] - pm[1]) / (2 * h[k])
        scale = np.max(np.abs(res.gradient[0, ..., k]))
        np.testing.assert_allclose(res.gradient[0, ..., k], fd, atol=1e-6 * scale)


def test_exact_sensitivity_of_a_mimo_loop():
    problem = problems.get("distillation")
    par = make("full", 2, problem.n_inputs, problem.n_outputs)
    env = make_environment(problem)
    # the column is open-loop stable, so a tiny random policy (u ~ 0) keeps the loop stable
    assert max(abs(np.linalg.eigvals(problem.A))) < 1.0
    theta = 1e-4 * np.random.default_rng(1).standard_normal((1, par.n_theta))
    res = env.input_sensitivity(par, theta, np.array([0.01, 0.3, 2.0]))
    ref = _realised(problem, par.controller(theta[0], problem.Ts), np.array([0.01, 0.3, 2.0]))
    assert res.stable[0] and res.gradient.shape == (1, 3, 2, 2, par.n_theta)
    np.testing.assert_allclose(res.response[0], ref, rtol=1e-9)


def test_an_unstable_policy_has_no_response_and_its_neighbours_are_unaffected():
    problem, par, theta = _stable_policies("doyle", 1)
    unstable = np.zeros(par.n_theta)  # u = 0 on Doyle's unstable plant
    res = make_environment(problem).input_sensitivity(par, np.vstack([theta, unstable]), np.array([0.1, 1.0]))
    assert res.stable.tolist() == [True, False]
    assert np.all(np.isfinite(res.response[0])) and np.all(np.isnan(res.response[1]))


def test_exact_peak_is_the_scored_disk_margin():
    problem, par, theta = _stable_policies("doyle", 4)
    env = make_environment(problem)
    ctrls = [par.controller(t, problem.Ts) for t in theta] + [par.controller(np.zeros(par.n_theta), problem.Ts)]
    peak = env.sensitivity_peak(ctrls)
    for i, K in enumerate(ctrls[:-1]):
        s = bench.score(problem, K)
        assert 1.0 / peak.value[i] == pytest.approx(s.alpha, rel=1e-12)
        assert peak.frequency[i] == pytest.approx(s.disk_margin_freq * problem.Ts, rel=1e-9)
    assert peak.value[-1] == math.inf and math.isnan(peak.frequency[-1])
    # the peak bounds the sampled response: max_w sigma(S_i - I/2) <= peak on any grid
    res = env.input_sensitivity(par, theta, np.linspace(1e-3, math.pi, 500), gradient=False)
    assert np.all(np.abs(res.response[..., 0, 0] - 0.5).max(axis=1) <= peak.value[:-1] * (1 + 1e-12))


@pytest.mark.parametrize("name, amplitude", [("doyle", 100.0), ("flexible", 1.0)])
def test_probe_estimates_cover_the_exact_response_at_their_confidence(name, amplitude):
    problem, par, theta = _stable_policies(name, 2)
    env = make_environment(problem)
    ctrls = [par.controller(t, problem.Ts) for t in theta]
    w = np.linspace(0.02, 3.0, 60)
    res = env.probe(ctrls, w, period=256, periods=16, burn_in=2000, amplitude=amplitude, seed=7)
    assert res.stable.all() and res.response.shape == (2, 60, 1, 1)
    exact = env.input_sensitivity(par, theta, res.frequencies, gradient=False).response
    z = np.abs(res.response - exact) / res.stderr
    # |complex error| / se: about 86% below 2 if the per-period estimates are unbiased with that spread
    # (Rayleigh with 2 real dof); 0.75 leaves room for 120 draws and a t-distributed se with 15 dof
    assert np.mean(z < 2.0) > 0.75 and np.max(z) < 6.0
    assert np.all(np.abs(res.frequencies - w) <= math.pi / 256 + 1e-12)  # nearest bin of the period


def test_probe_uses_common_random_numbers_and_marks_a_diverging_loop():
    problem, par, theta = _stable_policies("flexible", 2)
    env = make_environment(problem)
    ctrls = [par.controller(t, problem.Ts) for t in theta]
    kw = dict(period=64, periods=4, burn_in=100, amplitude=1.0, seed=3)
    both = env.probe(ctrls, [0.5, 1.0], **kw)
    alone = env.probe(ctrls[1:], [0.5, 1.0], **kw)
    np.testing.assert_array_equal(both.response[1], alone.response[0])  # the same noise for every controller
    diverging = par.controller(10.0 * np.asarray(theta[0]) + 5.0, problem.Ts)
    mixed = env.probe([ctrls[0], diverging], [0.5, 1.0], **kw)
    assert mixed.stable.tolist() == [True, False] and np.all(np.isnan(mixed.response[1]))
    np.testing.assert_array_equal(mixed.response[0], both.response[0])
    with pytest.raises(InvalidDataError, match="frequencies"):
        env.probe(ctrls, [4.0], **kw)
    with pytest.raises(InvalidDataError, match="amplitude"):
        env.probe(ctrls, [1.0], **{**kw, "amplitude": 0.0})


def test_the_meter_counts_frequencies_experiments_and_steps():
    problem, par, theta = _stable_policies("doyle", 3)
    env = make_environment(problem)
    env.input_sensitivity(par, theta, np.linspace(0.1, 1.0, 7))
    env.sensitivity_peak([par.controller(t, problem.Ts) for t in theta[:2]])
    env.probe([par.controller(theta[0], problem.Ts)], [0.5], period=32, periods=2, burn_in=10, amplitude=1.0, seed=0)
    u = env.usage()
    assert (u.evaluations, u.rollouts, u.steps, u.calls) == (3 * 7 + 2 + 1, 1, 10 + 2 * 32, 3)


def test_no_answer_of_the_new_oracles_contains_a_plant_matrix():
    problem, par, theta = _stable_policies("doyle", 2)
    env = make_environment(problem)
    ctrls = [par.controller(t, problem.Ts) for t in theta]
    answers = [env.input_sensitivity(par, theta, np.linspace(0.1, 1.0, 5)), env.sensitivity_peak(ctrls),
               env.probe(ctrls, [0.2], period=16, periods=2, burn_in=0, amplitude=1.0, seed=0)]
    for answer in answers:
        for value in vars(answer).values():
            arr = np.asarray(value)
            for M in (problem.A, problem.B, problem.C):
                assert not (arr.size == M.size and np.allclose(arr.real.ravel(), M.ravel()))
    assert set(env.offers()) >= {"input_sensitivity", "sensitivity_peak", "probe"} and not hasattr(env, "problem")


def test_method_is_model_free():
    src = pathlib.Path(methods.__file__).with_name("rl_robust.py").read_text()
    tree = ast.parse(src)
    imported = {n.names[0].name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert "problems" not in imported and METHOD.access == "model-free"


@pytest.mark.parametrize("name, target", [("doyle", 1.4), ("flexible", 1.2)])
def test_exact_mode_reaches_the_structured_frontier_solution(name, target):
    problem = problems.get(name)
    params = runner.resolve(METHOD, problem, {"m_d": target, "n_starts": 2})
    env = make_environment(problem)
    ours = METHOD.synthesize(env, params, seed=1)
    frontier = methods.get("structured-frontier").synthesize(
        problem, runner.resolve(methods.get("structured-frontier"), problem, {"m_d": target, "n_starts": 2}), seed=1)
    s, f = bench.score(problem, ours.controller), bench.score(problem, frontier.controller)
    assert s.stable and s.m_d >= target * (1 - 1e-9)
    # the same search on the same starts, with the same numbers from the environment: equal to rounding
    assert s.cost == pytest.approx(f.cost, rel=1e-6)
    assert ours.info["oracle"] == "exact" and env.usage().rollouts == 0 and ours.evaluations == env.usage().evaluations


def test_rollout_mode_meets_the_target_from_simulated_data():
    """A small budget (one start, short experiments): the margin is certified from the probe's upper
    confidence bound, so the scored margin meets the target; the cost stays near the frontier's 2.758."""
    problem = problems.get("doyle")
    tiny = {"m_d": 1.4, "oracle": "rollout", "n_starts": 1, "episodes": 4, "episode_steps": 1000,
            "probe_periods": 2, "check_periods": 4, "maxiter": 60}
    env = make_environment(problem)
    syn = METHOD.synthesize(env, runner.resolve(METHOD, problem, tiny), seed=0)
    s = bench.score(problem, syn.controller)
    assert s.stable and s.m_d >= 1.4
    assert s.cost / lqg_reference(problem).cost < 1.15 * 2.758
    u = env.usage()
    assert u.rollouts > 0 and u.steps > 0 and syn.info["steps"] == u.steps


def test_a_relative_target_is_told_to_the_method_as_a_number():
    problem = problems.get("doyle")
    cell = runner.Cell("doyle", "rl-robust", runner.resolve(METHOD, problem, {"m_d_factor": 1.5, "n_starts": 1}), 0)
    row = runner.run_cell(cell)
    assert row["status"] == "ok", row["error"]
    target = 1.5 * lqg_reference(problem).m_d
    assert row["info"]["target_m_d"] == pytest.approx(target, rel=1e-12) and row["m_d"] >= target * (1 - 1e-9)
    assert row["oracle_evaluations"] > 0 and row["oracle_rollouts"] == 0
    with pytest.raises(InvalidDataError, match="m_d"):  # called directly, a relative target cannot be resolved
        METHOD.synthesize(make_environment(problem), runner.resolve(METHOD, problem, {"m_d_factor": 1.5}), 0)


def test_rollout_mode_without_a_box_is_skipped_with_its_reason():
    spec = make_environment(problems.get("boeing747-lateral")).spec
    reason = METHOD.supports(spec, {"oracle": "rollout", "box_low": (), "box_high": ()})
    assert reason and "search box" in reason
    assert METHOD.supports(spec, {"oracle": "exact", "box_low": (), "box_high": ()}) is None
    assert alpha_of(1.4) == pytest.approx(2 * 0.4 / 2.4)
