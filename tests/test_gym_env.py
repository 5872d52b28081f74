"""Gymnasium environments (`bench.gym_env`): API conventions, dynamics, rewards, input perturbation."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import problems
from bench import exact_cost
from bench.gym_env import ENV_IDS, InputPerturbation, LqgEnv, env_id
from bench.kernel.errors import InvalidDataError, InvalidProblemError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import closed_loop
from bench.toolkit.rollout import LinearPlant, rollout_costs


def _run_linear(env, K, seed, gains=None):
    """Run one episode of the linear controller K; return the per-step costs (-rewards)."""
    y, _ = env.reset(seed=seed)
    z = np.zeros(K.order)
    costs = []
    while True:
        u = K.CK @ z + K.DK @ y
        z = K.AK @ z + K.BK @ y
        y, r, terminated, truncated, _ = env.step(u)
        costs.append(-r)
        if gains is not None:
            gains.append(env.input_gain.copy())
        assert not terminated
        if truncated:
            return np.array(costs)


def test_every_strictly_proper_problem_is_registered():
    for name in problems.names():
        if not np.any(problems.get(name).D):
            assert env_id(name) in ENV_IDS
            assert env_id(name) in gym.registry
    assert env_id("doyle") == "lqgbench/doyle-v0"
    env = gym.make("lqgbench/flexible-v0")
    assert env.spec.max_episode_steps == 1000
    assert env.observation_space.shape == (1,) and env.action_space.shape == (1,)
    assert isinstance(env.unwrapped, LqgEnv) and env.unwrapped.problem_name == "flexible"


def test_module_colon_id_imports_on_demand():
    env = gym.make("bench.gym_env:lqgbench/doyle-v0", max_episode_steps=7)
    env.reset(seed=0)
    for t in range(7):
        _, _, term, trunc, _ = env.step(np.zeros(1))
    assert trunc and not term


def test_passes_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        # the LQG problem is unbounded: the checker warns that infinite Box bounds are unusual
        warnings.filterwarnings("ignore", message=".*(infinity|symmetric and normalized).*")
        check_env(LqgEnv("doyle"), skip_render_check=True)


def test_seeding_and_truncation():
    env = LqgEnv("doyle", max_steps=5)
    y1, _ = env.reset(seed=3)
    traj1 = [env.step([0.1])[0] for _ in range(5)]
    y2, _ = env.reset(seed=3)
    traj2 = [env.step([0.1])[0] for _ in range(5)]
    np.testing.assert_array_equal(y1, y2)
    np.testing.assert_array_equal(np.array(traj1), np.array(traj2))
    y3, _ = env.reset(seed=4)
    assert not np.array_equal(y1, y3)
    env.reset(seed=0)
    flags = [env.step([0.0])[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_reward_is_minus_stage_cost_and_dynamics_are_the_plant():
    """One step by hand: the reward is -(x0'Q x0 + u'R u), and y1 responds to u through C B."""
    p = problems.get("doyle")
    env = LqgEnv(p, max_steps=None)
    env.reset(seed=0)
    x0 = env._x.copy()
    u = np.array([2.0])
    y, r, *_ = env.step(u)
    assert r == pytest.approx(-(x0 @ p.Q @ x0 + u @ p.R @ u), rel=1e-14)
    # same seed, same noise: the difference of two episodes is the noise-free response to the action difference
    env.reset(seed=0)
    y_zero, *_ = env.step(np.zeros(1))
    np.testing.assert_allclose(y - y_zero, p.C @ p.B @ u, rtol=1e-12)


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_episode_equals_vectorised_rollout(name):
    """The env and `rollout_costs` share their step code and noise order: same seed, same rewards."""
    p = problems.get(name)
    K = lqg_solution(p).controller
    costs = _run_linear(LqgEnv(p, max_steps=300), K, seed=17)
    batch = rollout_costs(LinearPlant.from_problem(p), [K], episodes=1, steps=300, seed=17)[0, 0]
    assert costs.mean() == pytest.approx(batch, rel=1e-12)


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_long_run_average_reward_matches_exact_cost(name):
    """Average reward of LQG over one long episode, batch means (20 batches), 99.9% Student-t interval.

    Batches of 2500 steps are ~15 times the cost's correlation time 1/(1 - rho^2) (rho = 0.9968 for
    Doyle, 0.991 for the flexible system), so batch averages are close to independent.
    """
    p = problems.get(name)
    K = lqg_solution(p).controller
    rho = closed_loop(p, K).spectral_radius()
    burn = int(math.ceil(math.log(1e-10) / (2 * math.log(rho))))
    n_batches, batch = 20, 2500
    env = gym.make(env_id(name), max_episode_steps=burn + n_batches * batch)
    costs = _run_linear(env, K, seed=2024)[burn:]
    means = costs.reshape(n_batches, batch).mean(axis=1)
    hw = stats.t.ppf(0.9995, n_batches - 1) * means.std(ddof=1) / math.sqrt(n_batches)
    J = exact_cost(p, K)
    assert abs(means.mean() - J) <= hw, (means.mean(), J, hw)
    assert hw < 0.15 * J


def test_input_perturbation_per_episode():
    env = InputPerturbation(LqgEnv("doyle", max_steps=20), b=0.4)
    seen = []
    for ep in range(200):
        gains = []
        _run_linear(env, lqg_solution(problems.get("doyle")).controller, seed=ep if ep == 0 else None, gains=gains)
        gains = np.array(gains)
        assert np.all(gains == gains[0])  # constant within the episode
        seen.append(gains[0, 0])
    seen = np.array(seen)
    assert np.all(np.abs(seen - 1) <= 0.4) and len(set(seen.tolist())) == 200
    # uniform on [0.6, 1.4]: Kolmogorov-Smirnov at the 0.1% level
    assert stats.kstest(seen, stats.uniform(loc=0.6, scale=0.8).cdf).pvalue > 1e-3
    # reproducible from the reset seed, and the plant noise is unchanged by the wrapper
    a = InputPerturbation(LqgEnv("doyle"), b=0.4)
    bare = LqgEnv("doyle")
    ya, _ = a.reset(seed=5)
    g = a.input_gain.copy()
    yb, _ = bare.reset(seed=5)
    np.testing.assert_array_equal(ya, yb)
    a.reset(seed=5)
    np.testing.assert_array_equal(a.input_gain, g)


def test_input_perturbation_per_step_and_effect():
    env = InputPerturbation(LqgEnv("flexible", max_steps=50), b=[0.3], resample="step")
    gains = []
    _run_linear(env, lqg_solution(problems.get("flexible")).controller, seed=1, gains=gains)
    assert len({float(g[0]) for g in gains}) == 50
    # a fixed gain g on the env reproduces a rollout with input_gain=g (reward on the commanded input)
    p = problems.get("flexible")
    K = lqg_solution(p).controller
    bare = LqgEnv(p, max_steps=200)
    bare.set_input_gain([0.9])
    costs = _run_linear(bare, K, seed=6)
    batch = rollout_costs(LinearPlant.from_problem(p), [K], episodes=1, steps=200, seed=6, input_gain=[0.9])
    assert costs.mean() == pytest.approx(batch[0, 0], rel=1e-12)
    nominal = rollout_costs(LinearPlant.from_problem(p), [K], episodes=1, steps=200, seed=6)
    assert abs(nominal[0, 0] - batch[0, 0]) > 1e-6 * nominal[0, 0]


def test_errors_name_the_field():
    with pytest.raises(InvalidDataError) as err:
        InputPerturbation(gym.make("CartPole-v1"), b=0.1)
    assert err.value.field == "env"
    with pytest.raises(InvalidDataError) as err:
        InputPerturbation(LqgEnv("doyle"), b=1.5)
    assert err.value.field == "b"
    with pytest.raises(InvalidDataError) as err:
        InputPerturbation(LqgEnv("doyle"), b=0.1, resample="sometimes")
    assert err.value.field == "resample"
    env = LqgEnv("doyle")
    env.reset(seed=0)
    with pytest.raises(InvalidDataError) as err:
        env.step([1.0, 2.0])
    assert err.value.field == "action"
    with pytest.raises(InvalidDataError) as err:
        env.step([math.nan])
    assert err.value.field == "action"
    with pytest.raises(InvalidDataError) as err:
        LqgEnv("doyle", max_steps=0)
    assert err.value.field == "max_steps"
    with pytest.raises(InvalidProblemError) as err:
        LqgEnv(replace(problems.get("flexible"), name="flexible-d", D=[[0.5]]))
    assert err.value.field == "D"
