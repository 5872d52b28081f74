"""Gymnasium environments for every lqgbench problem, and the seed's input-perturbation wrapper.

Importing this module registers one environment per built-in or plugin problem whose plant is
strictly proper (``D = 0``), under the id ``lqgbench/<problem name>-v0``::

    import gymnasium, bench.gym_env
    env = gymnasium.make("lqgbench/doyle-v0")              # 1000 steps per episode
    env = gymnasium.make("bench.gym_env:lqgbench/doyle-v0") # imports this module itself

(Gymnasium 1.x has no plugin entry-point group any more; the ``module:id`` form above is its
documented way to register on demand.) The environment is the partially observed LQG problem of
the seed (Section II): observation ``y_t = C x_t + v_t``, action ``u_t``, reward
``-(x_t' Q x_t + u_t' R u_t)``, process noise ``w ~ N(0, W)`` and sensor noise ``v ~ N(0, V)``,
``x_0 = 0``. Episodes never terminate (the problem is an infinite-horizon average); they are
truncated after ``max_episode_steps``. The dynamics are `bench.toolkit.rollout.LinearPlant`, the same
code as the vectorised rollouts, so a linear policy run here and in
`bench.toolkit.rollout.rollout_costs` with the same seed gives the same rewards.

`InputPerturbation` multiplies the applied input by ``Delta = diag(1 + delta)``, ``delta_i ~
U[-b_i, b_i]``, resampled per episode (the seed, Section III-C) or per step, for any agent. The
reward keeps weighting the agent's commanded action, as `bench.toolkit.environment.Environment.cost`
does, and the agent is not told ``Delta``.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import problems as _problems
from bench.kernel.errors import InvalidDataError, InvalidProblemError
from bench.toolkit.perturbation import PerturbationLevel
from bench.toolkit.rollout import LinearPlant

#: Namespace and version of the registered ids: ``lqgbench/<problem>-v0``.
NAMESPACE = "lqgbench"
VERSION = 0
#: Episode length of the registered environments (``gymnasium.make(..., max_episode_steps=N)`` overrides).
DEFAULT_MAX_STEPS = 1000


class LqgEnv(gym.Env):
    """One LQG problem as a Gymnasium environment (see module docstring).

    Parameters
    ----------
    problem : str or problems.Problem
        A registered problem name or a `Problem`; the plant must be strictly proper (``D = 0``).
    max_steps : int or None
        Truncate episodes after this many steps; ``None`` leaves truncation to Gymnasium's
        ``TimeLimit`` (what the registered ids do).
    render_mode : None
        No rendering is offered.

    Attributes
    ----------
    input_gain : numpy.ndarray
        The input perturbation ``Delta`` applied to actions (ones unless `set_input_gain` or
        `InputPerturbation` changed it).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, problem: Any = "doyle", max_steps: int | None = DEFAULT_MAX_STEPS,
                 render_mode: str | None = None) -> None:
        prob = _problems.get(problem) if isinstance(problem, str) else problem
        if render_mode is not None:
            raise InvalidDataError("render_mode", f"LqgEnv renders nothing; got {render_mode!r}")
        if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
            raise InvalidDataError("max_steps", f"must be a positive integer or None, got {max_steps!r}")
        plant = LinearPlant.from_problem(prob)
        if not plant.strictly_proper:
            raise InvalidProblemError("D", f"problem {prob.name!r} has D != 0: the observation y_t would depend on "
                                           "the action u_t it is meant to inform, which a Gymnasium step cannot express")
        self.problem_name = prob.name
        self.dt = plant.dt
        self.max_steps = max_steps
        self.render_mode = None
        self._plant = plant
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(plant.n_outputs,), dtype=np.float64)
        self.action_space = spaces.Box(-np.inf, np.inf, shape=(plant.n_inputs,), dtype=np.float64)
        self.input_gain = np.ones(plant.n_inputs)
        self._x = np.zeros(plant.n_states)
        self._y = np.zeros(plant.n_outputs)
        self._t = 0

    def set_input_gain(self, gain: np.ndarray | Sequence[float]) -> None:
        """Set the input perturbation ``Delta`` (one positive factor per input channel)."""
        g = np.asarray(gain, dtype=float).reshape(-1)
        if g.size != self._plant.n_inputs or not np.all(np.isfinite(g)):
            raise InvalidDataError("input_gain", f"needs {self._plant.n_inputs} finite factors, got {gain!r}")
        self.input_gain = g

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode at ``x_0 = 0``; returns ``(y_0, {})``."""
        super().reset(seed=seed)
        if options:
            raise InvalidDataError("options", f"LqgEnv.reset takes no options, got {sorted(options)}")
        self._t = 0
        self._x = np.zeros(self._plant.n_states)
        self._y = self._plant.observe(self._x, None, self._plant.sensor_noise(self.np_random))
        return self._y.copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``Delta u_t``; returns ``(y_{t+1}, -(x_t'Qx_t + u_t'Ru_t), False, truncated, {})``."""
        u = np.asarray(action, dtype=float).reshape(-1)
        if u.size != self._plant.n_inputs:
            raise InvalidDataError("action", f"expected {self._plant.n_inputs} values, got shape {np.shape(action)}")
        if not np.all(np.isfinite(u)):
            raise InvalidDataError("action", f"must be finite, got {u}")
        plant = self._plant
        cost = float(plant.stage_cost(self._x, u))
        self._x = plant.step(self._x, u * self.input_gain, plant.process_noise(self.np_random))
        self._t += 1
        self._y = plant.observe(self._x, None, plant.sensor_noise(self.np_random))
        truncated = self.max_steps is not None and self._t >= self.max_steps
        return self._y.copy(), -cost, False, truncated, {}


class InputPerturbation(gym.Wrapper):
    """Random multiplicative input perturbation ``Delta = 1 + delta`` (seed, Section III-C).

    Parameters
    ----------
    env : gymnasium.Env
        An environment whose ``unwrapped`` is an `LqgEnv` (other wrappers in between are fine).
    b : float or sequence of float
        Level ``b_i`` in ``[0, 1)`` per input channel (a scalar applies to every channel):
        ``delta_i ~ U[-b_i, b_i]`` independently.
    resample : {"episode", "step"}
        Draw ``Delta`` once per episode (at `reset`, the seed's choice) or before every step.

    Notes
    -----
    The wrapper has its own generator, seeded from ``reset(seed=s)`` as
    ``numpy.random.default_rng([s, 1])``, so the plant noise stream is the same with and without it.
    """

    def __init__(self, env: gym.Env, b: float | Sequence[float], resample: str = "episode") -> None:
        super().__init__(env)
        if not isinstance(env.unwrapped, LqgEnv):
            raise InvalidDataError("env", f"InputPerturbation needs an lqgbench LqgEnv underneath, got "
                                          f"{type(env.unwrapped).__name__}")
        if resample not in ("episode", "step"):
            raise InvalidDataError("resample", f"must be 'episode' or 'step', got {resample!r}")
        self.level = PerturbationLevel.of(b, env.unwrapped.action_space.shape[0])
        self.levels = self.level.levels
        self.resample = resample
        self._rng = np.random.default_rng()

    @property
    def input_gain(self) -> np.ndarray:
        """The ``Delta`` currently applied."""
        return self.env.unwrapped.input_gain

    def _draw(self) -> None:
        # every draw is random: no nominal first draw (that rule belongs to the policy searches)
        self.env.unwrapped.set_input_gain(self.level.draw(self._rng, 1, nominal_first=False)[0])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        if seed is not None:
            self._rng = np.random.default_rng([seed, 1])
        self._draw()
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        if self.resample == "step":
            self._draw()
        return self.env.step(action)


def env_id(problem_name: str) -> str:
    """The Gymnasium id of a problem: ``lqgbench/<problem_name>-v0``."""
    return f"{NAMESPACE}/{problem_name}-v{VERSION}"


def register_all() -> list[str]:
    """Register every strictly proper problem (idempotent); returns the ids registered.

    Problems with ``D != 0`` are skipped (see `LqgEnv`); `LqgEnv` says why if built directly.
    """

    ids = []
    for name in _problems.names():
        if np.any(_problems.get(name).D):
            continue
        eid = env_id(name)
        if eid not in gym.registry:
            gym.register(id=eid, entry_point="bench.gym_env:LqgEnv", max_episode_steps=DEFAULT_MAX_STEPS,
                         kwargs={"problem": name, "max_steps": None})
        ids.append(eid)
    return ids


ENV_IDS: list[str] = register_all()
