"""Gymnasium environments for every lqgbench problem, and the seed's input-perturbation wrapper.

Importing this module registers one environment per built-in or plugin problem whose plant is
strictly proper (``D = 0``), under the id ``lqgbench/<problem name>-v1``::

    import gymnasium, bench.gym_env
    env = gymnasium.make("lqgbench/doyle-v1")              # 1000 steps per episode
    env = gymnasium.make("bench.gym_env:lqgbench/doyle-v1") # imports this module itself

(Gymnasium 1.x has no plugin entry-point group any more; the ``module:id`` form above is its
documented way to register on demand.) The environment is the partially observed LQG problem of
the seed (Section II): measurement ``y_t = C x_t + v_t``, plant input ``u_t``, reward
``-(x_t' Q x_t + u_t' R u_t)``, process noise ``w ~ N(0, W)`` and sensor noise ``v ~ N(0, V)``,
``x_0 = 0``. The dynamics are `bench.toolkit.rollout.LinearPlant`, the same code as the vectorised
rollouts, so a linear policy run here (raw spaces) and in `bench.toolkit.rollout.rollout_costs`
with the same seed gives the same rewards.

Spaces. Sizes come from the optimal LQG closed loop (`bench.toolkit.scales.lqg_scales`:
``sigma_y``, ``sigma_u`` the stationary standard deviations of each measurement and input) and
``limit`` (default `LIMIT` = 10 standard deviations):

* ``observations="normalised"`` (registered default): ``obs = clip(y / sigma_y, -limit, limit)``,
  space ``Box(-limit, limit)``; ``"bounded"``: ``obs = clip(y, -limit sigma_y, limit sigma_y)``
  in the plant's units; ``"raw"``: ``obs = y``, unbounded.
* ``actions="normalised"`` (registered default): ``a`` in ``Box(-1, 1)``, plant input
  ``u = limit sigma_u clip(a, -1, 1)``; ``"bounded"``: ``u = clip(a, -limit sigma_u, limit sigma_u)``
  in the plant's units; ``"raw"``: ``u = a``, unbounded.

Under the optimal LQG controller a measurement or input leaves 10 standard deviations with
probability about 1.5e-23 per step, so the bounds only bite for policies far from it. The raw
spaces are unbounded, which Gymnasium's checker warns about; every registered id uses the
normalised spaces and passes ``gymnasium.utils.env_checker.check_env`` without a warning.

Termination. An episode *terminates* when the plant state diverges: ``|x_{t+1}| > divergence
rms_x`` with ``rms_x = sqrt(E|x|^2)`` under the optimal LQG controller (default `DIVERGENCE` =
1000 such sizes; ``divergence=None`` never terminates). The terminating step's reward is
``-(x_t'Qx_t + u_t'Ru_t) - penalty`` with ``penalty = T divergence^2 J_LQG``: the optimal cost
scaled to a state ``divergence`` times its LQG size, for each of ``T`` steps, ``T`` the episode
length the environment knows (``max_steps``, else `DEFAULT_MAX_STEPS`, the registered
``TimeLimit``). Ending an episode early therefore never pays. ``info`` is ``{"diverged": True}`` on
that step and empty otherwise. Otherwise episodes are *truncated* after ``max_episode_steps``
(1000; ``gymnasium.make(..., max_episode_steps=N)`` overrides).

`InputPerturbation` multiplies the applied input by ``Delta = diag(1 + delta)``, ``delta_i ~
U[-b_i, b_i]``, resampled per episode (the seed, Section III-C) or per step, for any agent. The
reward keeps weighting the agent's commanded input, as `bench.toolkit.environment.Environment.cost`
does, and the agent is not told ``Delta``.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import problems as _problems
from bench.kernel.errors import InvalidDataError, InvalidProblemError
from bench.kernel.validation import positive_number
from bench.toolkit.perturbation import PerturbationLevel
from bench.toolkit.rollout import LinearPlant
from bench.toolkit.scales import LIMIT, SPACE_MODES, Spaces, lqg_scales

#: Namespace and version of the registered ids: ``lqgbench/<problem>-v1`` (v1: bounded, normalised
#: spaces and termination on divergence; v0 had unbounded spaces and never terminated).
NAMESPACE = "lqgbench"
VERSION = 1
#: Episode length of the registered environments (``gymnasium.make(..., max_episode_steps=N)`` overrides).
DEFAULT_MAX_STEPS = 1000
#: Default divergence radius, in root-mean-square plant-state sizes under the optimal LQG controller.
DIVERGENCE = 1e3
__all__ = ["DEFAULT_MAX_STEPS", "DIVERGENCE", "ENV_IDS", "LIMIT", "SPACE_MODES", "InputPerturbation", "LqgEnv",
           "env_id", "register_all"]


class LqgEnv(gym.Env):
    """One LQG problem as a Gymnasium environment (see the module docstring).

    Parameters
    ----------
    problem : str or problems.Problem
        A registered problem name or a `Problem`; the plant must be strictly proper (``D = 0``).
    max_steps : int or None
        Truncate episodes after this many steps; ``None`` leaves truncation to Gymnasium's
        ``TimeLimit`` (what the registered ids do).
    render_mode : None
        No rendering is offered.
    observations, actions : {"normalised", "bounded", "raw"}
        The spaces (module docstring): normalised and clipped, clipped in the plant's units, or raw
        and unbounded.
    limit : float
        Bound of the normalised and bounded spaces, in LQG standard deviations (default 10).
    divergence : float or None
        Terminate when ``|x| > divergence * rms_x`` (default 1000); None never terminates.

    Attributes
    ----------
    input_gain : numpy.ndarray
        The input perturbation ``Delta`` applied to actions (ones unless `set_input_gain` or
        `InputPerturbation` changed it).
    observation_scale : numpy.ndarray
        ``sigma_y``: measurement units per unit of normalised observation.
    action_scale : numpy.ndarray
        ``limit * sigma_u``: plant-input units per unit of normalised action (the input bound).
    divergence_radius : float
        ``divergence * rms_x`` (``inf`` when ``divergence`` is None).
    divergence_penalty : float
        What the terminating step adds to the cost (0 when ``divergence`` is None).
    space_map : bench.toolkit.scales.Spaces
        The mapping between measurements and observations, actions and plant inputs.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, problem: Any = "doyle", max_steps: int | None = DEFAULT_MAX_STEPS,
                 render_mode: str | None = None, *, observations: str = "normalised",
                 actions: str = "normalised", limit: float = LIMIT, divergence: float | None = DIVERGENCE) -> None:
        prob = _problems.get(problem) if isinstance(problem, str) else problem
        if render_mode is not None:
            raise InvalidDataError("render_mode", f"LqgEnv renders nothing; got {render_mode!r}")
        if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
            raise InvalidDataError("max_steps", f"must be a positive integer or None, got {max_steps!r}")
        if divergence is not None:
            divergence = positive_number("divergence", divergence, "a positive number or None")
        plant = LinearPlant.from_problem(prob)
        if not plant.strictly_proper:
            raise InvalidProblemError("D", f"problem {prob.name!r} has D != 0: the observation y_t would depend on "
                                           "the action u_t it is meant to inform, which a Gymnasium step cannot express")
        self.space_map = Spaces.of(prob, observations, actions, limit)
        scales = lqg_scales(prob)
        self.problem_name = prob.name
        self.dt = plant.dt
        self.max_steps = max_steps
        self.render_mode = None
        self.observations, self.actions, self.limit, self.divergence = observations, actions, self.space_map.limit, divergence
        self._plant = plant
        self.observation_scale = self.space_map.observation_scale
        self.action_scale = self.space_map.action_scale
        self.divergence_radius = np.inf if divergence is None else divergence * scales.rms_x
        horizon = max_steps if max_steps is not None else DEFAULT_MAX_STEPS
        self.divergence_penalty = 0.0 if divergence is None else horizon * divergence ** 2 * scales.cost
        p, m = plant.n_outputs, plant.n_inputs
        obs_bound, act_bound = self.space_map.observation_bound(), self.space_map.action_bound()
        self.observation_space = spaces.Box(-obs_bound, obs_bound, shape=(p,), dtype=np.float64)
        self.action_space = spaces.Box(-act_bound, act_bound, shape=(m,), dtype=np.float64)
        self.input_gain = np.ones(m)
        self._x = np.zeros(plant.n_states)
        self._y = np.zeros(p)
        self._v = np.zeros(p)
        self._t = 0

    def set_input_gain(self, gain: np.ndarray | Sequence[float]) -> None:
        """Set the input perturbation ``Delta`` (one positive factor per input channel)."""
        g = np.asarray(gain, dtype=float).reshape(-1)
        if g.size != self._plant.n_inputs or not np.all(np.isfinite(g)):
            raise InvalidDataError("input_gain", f"needs {self._plant.n_inputs} finite factors, got {gain!r}")
        self.input_gain = g

    def observation(self, y: np.ndarray) -> np.ndarray:
        """The observation the agent receives for measurement ``y`` (a new array; `Spaces.observe`)."""
        return self.space_map.observe(y)

    def plant_input(self, action: Any) -> np.ndarray:
        """The plant input ``u`` (before ``Delta``) that ``action`` commands (`Spaces.command`: clipped to the space)."""
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.size != self._plant.n_inputs:
            raise InvalidDataError("action", f"expected {self._plant.n_inputs} values, got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise InvalidDataError("action", f"must be finite, got {a}")
        return self.space_map.command(a)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode at ``x_0 = 0``; returns ``(obs_0, {})``."""
        super().reset(seed=seed)
        if options:
            raise InvalidDataError("options", f"LqgEnv.reset takes no options, got {sorted(options)}")
        self._t = 0
        self._x = np.zeros(self._plant.n_states)
        self._v = self._plant.sensor_noise(self.np_random)
        self._y = self._plant.observe(self._x, None, self._v)
        return self.observation(self._y), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``Delta u_t``; returns ``(obs_{t+1}, reward, terminated, truncated, info)`` (module docstring)."""
        u = self.plant_input(action)
        plant = self._plant
        cost = float(plant.stage_cost(self._x, u))
        self._x = plant.step(self._x, u * self.input_gain, plant.process_noise(self.np_random, (), self._v))
        self._t += 1
        self._v = plant.sensor_noise(self.np_random)
        self._y = plant.observe(self._x, None, self._v)
        truncated = self.max_steps is not None and self._t >= self.max_steps
        # a state that overflowed (nan) has diverged too
        terminated = self.divergence is not None and not bool(np.linalg.norm(self._x) <= self.divergence_radius)
        if terminated:
            return self.observation(self._y), -(cost + self.divergence_penalty), True, truncated, {"diverged": True}
        return self.observation(self._y), -cost, False, truncated, {}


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
    """The Gymnasium id of a problem: ``lqgbench/<problem_name>-v1``."""
    return f"{NAMESPACE}/{problem_name}-v{VERSION}"


def register_all() -> list[str]:
    """Register every strictly proper problem (idempotent); returns the ids registered.

    Problems with ``D != 0`` are skipped (see `LqgEnv`); `LqgEnv` says why if built directly. Nothing
    is posed here: whether a plant is strictly proper is read from `problems.summary` (the COMPleib
    plants are posed on the first ``gymnasium.make`` of their id).
    """

    ids = []
    for name in _problems.names():
        if not _problems.summary(name).strictly_proper:
            continue
        eid = env_id(name)
        if eid not in gym.registry:
            gym.register(id=eid, entry_point="bench.gym_env:LqgEnv", max_episode_steps=DEFAULT_MAX_STEPS,
                         kwargs={"problem": name, "max_steps": None})
        ids.append(eid)
    return ids


ENV_IDS: list[str] = register_all()
