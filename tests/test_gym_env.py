"""Gymnasium environments (`bench.gym_env`): API conventions, spaces, termination, dynamics, rewards,
input perturbation."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import problems
from bench import exact_cost
from bench.gym_env import DEFAULT_MAX_STEPS, ENV_IDS, InputPerturbation, LqgEnv, env_id
from bench.kernel.errors import InvalidDataError, InvalidProblemError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import closed_loop
from bench.toolkit.rollout import LinearPlant, rollout_costs
from bench.toolkit.scales import lqg_scales

RAW = {"observations": "raw", "actions": "raw"}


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
        if problems.summary(name).strictly_proper:
            assert env_id(name) in ENV_IDS
            assert env_id(name) in gym.registry
        else:
            assert env_id(name) not in ENV_IDS
    assert env_id("doyle") == "lqgbench/doyle-v1"
    env = gym.make("lqgbench/flexible-v1")
    assert env.spec.max_episode_steps == 1000
    assert env.observation_space.shape == (1,) and env.action_space.shape == (1,)
    assert isinstance(env.unwrapped, LqgEnv) and env.unwrapped.problem_name == "flexible"


def test_module_colon_id_imports_on_demand():
    env = gym.make("bench.gym_env:lqgbench/doyle-v1", max_episode_steps=7)
    env.reset(seed=0)
    for t in range(7):
        _, _, term, trunc, _ = env.step(np.zeros(1))
    assert trunc and not term


def test_registration_reads_strict_properness_without_posing():
    # an eagerly built problem's summary is its own D; a COMPleib plant's is read from its data file and
    # agrees with the posed plant (y = C x + D21 w has no u term)
    for name in ("doyle", "flexible", "distillation"):
        assert problems.summary(name).strictly_proper == (not np.any(problems.get(name).D))
    assert problems.summary("NN2").strictly_proper and not np.any(problems.get("NN2").D)
    code = ("import bench.gym_env, problems, sys\n"
            "built = [n for n in problems.names() if problems.registry().built(n) is not None]\n"
            "assert 'AC1' not in built and 'CM5' not in built, built\n"
            "assert 'lqgbench/CM5-v1' in bench.gym_env.ENV_IDS\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


# Posing the four largest COMPleib plants (orders 240 to 480) takes most of a minute; the checker runs the
# same LqgEnv code on every other registered plant in the default run.
_LARGE_ORDER = 200


def _checked(eid: str):
    name = eid.split("/", 1)[1].rsplit("-v", 1)[0]
    return pytest.param(eid, marks=pytest.mark.slow) if problems.summary(name).n_states > _LARGE_ORDER else eid


@pytest.mark.parametrize("eid", [_checked(eid) for eid in ENV_IDS])
def test_every_registered_env_passes_the_checker_with_warnings_as_errors(eid):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Gymnasium's logger.warn issues UserWarnings
        check_env(gym.make(eid).unwrapped)  # the checker's advice: check the unwrapped environment


def test_the_checker_does_warn_about_raw_spaces():
    """The raw option is the unbounded LQG problem: the checker's warning is real, not silenced by accident."""
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(LqgEnv("doyle", **RAW), skip_render_check=True)
    assert any("infinity" in str(w.message) for w in caught)


def test_zero_action_doyle_episode_terminates_with_the_documented_penalty():
    """Doyle's plant is open-loop unstable: with u = 0 the state grows until it passes 1000 LQG sizes."""
    env = gym.make("lqgbench/doyle-v1")
    lqg = lqg_scales(problems.get("doyle"))
    obs, _ = env.reset(seed=0)
    rewards, observations = [], [obs]
    for _ in range(DEFAULT_MAX_STEPS):
        obs, reward, terminated, truncated, info = env.step(np.zeros(1))
        rewards.append(reward)
        observations.append(obs)
        if terminated or truncated:
            break
    assert terminated and not truncated and info == {"diverged": True}
    assert len(rewards) < DEFAULT_MAX_STEPS
    assert np.all(np.isfinite(rewards)) and np.all(np.abs(observations) <= 10.0)  # normalised, clipped at 10
    x = env.unwrapped._x
    assert np.linalg.norm(x) > 1e3 * lqg.rms_x
    penalty = DEFAULT_MAX_STEPS * 1e3 ** 2 * lqg.cost
    assert env.unwrapped.divergence_penalty == pytest.approx(penalty, rel=1e-12)
    # the last reward is the stage cost of the step plus the penalty; every earlier one only its stage cost
    assert -rewards[-1] > penalty and -rewards[-2] < penalty
    # without termination the same episode runs to truncation (the raw problem)
    raw = LqgEnv("doyle", max_steps=50, divergence=None, **RAW)
    raw.reset(seed=0)
    assert not any(raw.step(np.zeros(1))[2] for _ in range(50))


def test_spaces_bound_and_normalise_as_documented():
    p = problems.get("flexible")
    s = lqg_scales(p)
    norm = LqgEnv(p)
    assert norm.observation_space.low.tolist() == [-10.0] and norm.observation_space.high.tolist() == [10.0]
    assert norm.action_space.low.tolist() == [-1.0] and norm.action_space.high.tolist() == [1.0]
    np.testing.assert_allclose(norm.action_scale, 10 * s.sigma_u, rtol=1e-14)
    bounded = LqgEnv(p, observations="bounded", actions="bounded", limit=3.0)
    np.testing.assert_allclose(bounded.observation_space.high, 3 * s.sigma_y, rtol=1e-14)
    np.testing.assert_allclose(bounded.action_space.high, 3 * s.sigma_u, rtol=1e-14)
    # a normalised action a commands u = 10 sigma_u a: same rewards and measurements as raw u
    raw = LqgEnv(p, **RAW)
    yr, _ = raw.reset(seed=4)
    yn, _ = norm.reset(seed=4)
    np.testing.assert_allclose(yn, yr / s.sigma_y, rtol=1e-12)
    for u in (0.1, -0.3, 0.05):
        yr, rr, *_ = raw.step([u])
        yn, rn, *_ = norm.step([u / norm.action_scale[0]])
        assert rn == pytest.approx(rr, rel=1e-12)
        np.testing.assert_allclose(yn, np.clip(yr / s.sigma_y, -10, 10), rtol=1e-12)
    # actions outside the space are clipped to its bound
    raw.reset(seed=1)
    bounded.reset(seed=1)
    _, r_big, *_ = bounded.step([100.0])
    _, r_edge, *_ = raw.step([3 * s.sigma_u[0]])
    assert r_big == pytest.approx(r_edge, rel=1e-12)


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
    env = LqgEnv(p, max_steps=None, **RAW)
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
    costs = _run_linear(LqgEnv(p, max_steps=300, **RAW), K, seed=17)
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
    env = gym.make(env_id(name), max_episode_steps=burn + n_batches * batch, **RAW)
    costs = _run_linear(env, K, seed=2024)[burn:]
    means = costs.reshape(n_batches, batch).mean(axis=1)
    hw = stats.t.ppf(0.9995, n_batches - 1) * means.std(ddof=1) / math.sqrt(n_batches)
    J = exact_cost(p, K)
    assert abs(means.mean() - J) <= hw, (means.mean(), J, hw)
    assert hw < 0.15 * J


def test_input_perturbation_per_episode():
    env = InputPerturbation(LqgEnv("doyle", max_steps=20, **RAW), b=0.4)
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
    a = InputPerturbation(LqgEnv("doyle", **RAW), b=0.4)
    bare = LqgEnv("doyle", **RAW)
    ya, _ = a.reset(seed=5)
    g = a.input_gain.copy()
    yb, _ = bare.reset(seed=5)
    np.testing.assert_array_equal(ya, yb)
    a.reset(seed=5)
    np.testing.assert_array_equal(a.input_gain, g)


def test_input_perturbation_per_step_and_effect():
    env = InputPerturbation(LqgEnv("flexible", max_steps=50, **RAW), b=[0.3], resample="step")
    gains = []
    _run_linear(env, lqg_solution(problems.get("flexible")).controller, seed=1, gains=gains)
    assert len({float(g[0]) for g in gains}) == 50
    # a fixed gain g on the env reproduces a rollout with input_gain=g (reward on the commanded input)
    p = problems.get("flexible")
    K = lqg_solution(p).controller
    bare = LqgEnv(p, max_steps=200, **RAW)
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
    for kwargs, field in (({"observations": "scaled"}, "observations"), ({"actions": "unit"}, "actions"),
                          ({"limit": 0}, "limit"), ({"divergence": -1.0}, "divergence")):
        with pytest.raises(InvalidDataError) as err:
            LqgEnv("doyle", **kwargs)
        assert err.value.field == field
    with pytest.raises(InvalidProblemError) as err:
        LqgEnv(replace(problems.get("flexible"), name="flexible-d", D=[[0.5]]))
    assert err.value.field == "D"


@pytest.mark.parametrize("name", ["doyle", "flexible", "distillation"])
def test_lqg_scales_match_a_hand_built_closed_loop(name):
    """`lqg_scales` against the delayed LQG loop built here by hand and scipy's Lyapunov solver, and the
    cost identity ``J = tr(Q Xxx) + tr(R Cov u)`` against the two-Riccati closed form of `lqg_solution`."""
    from scipy.linalg import solve_discrete_lyapunov

    p = problems.get(name)
    sol = lqg_solution(p)
    K = sol.controller
    n, k = p.n_states, K.order
    Acl = np.block([[p.A, p.B @ K.CK], [K.BK @ p.C, K.AK]])
    G = np.block([[p.Bw, np.zeros((n, p.n_outputs))], [np.zeros((k, p.Bw.shape[1])), K.BK]])
    noise = np.block([[p.W, np.zeros((p.W.shape[0], p.n_outputs))], [np.zeros((p.n_outputs, p.W.shape[0])), p.V]])
    X = solve_discrete_lyapunov(Acl, G @ noise @ G.T)
    cov_y = p.C @ X[:n, :n] @ p.C.T + p.V
    cov_u = K.CK @ X[n:, n:] @ K.CK.T
    s = lqg_scales(p)
    np.testing.assert_allclose(s.sigma_y, np.sqrt(np.diag(cov_y)), rtol=1e-8)
    np.testing.assert_allclose(s.sigma_u, np.sqrt(np.diag(cov_u)), rtol=1e-8)
    assert s.rms_x == pytest.approx(math.sqrt(np.trace(X[:n, :n])), rel=1e-8)
    assert np.trace(p.Q @ X[:n, :n]) + np.trace(p.R @ cov_u) == pytest.approx(sol.cost, rel=1e-8)
    assert s.cost == sol.cost


@pytest.mark.parametrize("kwargs,field", [({"divergence": -1.0}, "divergence"), ({"divergence": True}, "divergence"),
                                          ({"divergence": math.inf}, "divergence"), ({"limit": 0}, "limit"),
                                          ({"limit": "ten"}, "limit")])
def test_bad_divergence_or_limit_names_the_field(kwargs, field):
    with pytest.raises(InvalidDataError, match=rf"^{field}: must be a positive number"):
        LqgEnv("doyle", **kwargs)
