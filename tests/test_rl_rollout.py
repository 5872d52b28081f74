"""rl-rollout: Algorithm 1 from rollouts only (tiny budgets here; measurements in docs/rollouts.md)."""

from __future__ import annotations

import pytest

import methods
import problems
from bench import Controller, score
from bench.harness.runner import resolve
from bench.kernel.errors import InvalidDataError
from bench.toolkit.environment import make_environment

TINY = dict(n_init=4, n_steps=3, episode_steps=200, burn_in=100, final_steps=2000, final_episodes=8,
            screen_episodes=2)


class RolloutsOnly:
    """An environment offering nothing but ``spec`` and ``rollout`` (no exact cost, no gradients)."""

    def __init__(self, problem):
        self._env = make_environment(problem)
        self.spec = self._env.spec
        self.calls = 0

    def rollout(self, *args, **kwargs):
        self.calls += 1
        return self._env.rollout(*args, **kwargs)


def test_registered_model_free_with_rl_search_boxes():
    m = methods.get("rl-rollout")
    assert m.access == "model-free" and m.stochastic
    search = methods.get("rl-search")
    for name in ("doyle", "flexible"):
        mine, theirs = resolve(m, name), resolve(search, name)
        for key in ("parametrisation", "order", "box_low", "box_high"):
            assert mine[key] == theirs[key]


@pytest.mark.parametrize("b", [0.0, 0.4])
def test_tiny_run_uses_rollouts_only_and_is_reproducible(b):
    m = methods.get("rl-rollout")
    p = problems.get("doyle")
    params = resolve(m, "doyle", dict(TINY, b=b))
    env = RolloutsOnly(p)
    syn = m.synthesize(env, params, seed=1)
    assert isinstance(syn.controller, Controller) and env.calls > 0
    assert syn.evaluations == syn.info["env_steps"] > 0
    again = m.synthesize(RolloutsOnly(p), params, seed=1)
    assert again.info["theta"] == syn.info["theta"]
    s = score(p, syn.controller)
    assert s.stable  # the final long-episode screen kept a stabilising policy
    # the estimate of Algorithm 1's final reward agrees with the exact cost to Monte Carlo accuracy
    if b == 0.0:
        assert syn.info["estimated_cost"] == pytest.approx(s.cost, rel=0.25)


def test_env_step_budget_is_counted_exactly():
    m = methods.get("rl-rollout")
    p = problems.get("doyle")
    params = resolve(m, "doyle", dict(TINY, n_steps=1))
    syn = m.synthesize(make_environment(p), params, seed=0)
    n, E, T, burn = len(syn.info["final_estimates"]), params["episodes"], params["episode_steps"], params["burn_in"]
    k, N = params["backtracks"] + 1, params["directions"]
    search = n * (2 * N + k) * E * (burn + T)
    final = n * params["final_episodes"] * (burn + params["final_steps"]) * (1 if params["b"] == 0 else 2)
    screen = syn.info["initial_draws"] * params["screen_episodes"] * (burn + T)
    assert syn.evaluations == screen + search + final


@pytest.mark.parametrize("override, field", [
    (dict(box_low=(0.0,), box_high=(1.0,)), "box_low"),
    (dict(step_size=-1.0), "step_size"),
    (dict(episode_steps=201), "episode_steps"),
    (dict(b=1.5), "b"),
    (dict(n_init=0), "n_init"),
])
def test_bad_parameters_name_the_field(override, field):
    m = methods.get("rl-rollout")
    with pytest.raises(InvalidDataError) as err:
        m.synthesize(make_environment(problems.get("doyle")), resolve(m, "doyle", dict(TINY, **override)), 0)
    assert err.value.field == field
