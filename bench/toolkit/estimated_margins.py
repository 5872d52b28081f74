"""ESTIMATED robustness of arbitrary (non-linear) policies, by closed-loop simulation.

`bench.score` needs a linear controller. For any other policy this module estimates, from
simulation of the problem's noisy plant (`bench.toolkit.rollout.LinearPlant`):

* the average cost, by Monte Carlo over independent episodes (95% Student-t half-width);
* gain margins at the plant input: the loop is run with the input scaled by ``g`` and the
  smallest ``g > 1`` and largest ``g < 1`` at which it diverges are found by bisection;
* a delay margin: the largest pure input delay (whole samples) that keeps the loop from diverging.

"Diverges" is judged from the simulated cost: overflow, or the last quarter of the averaged
steps costing more than ``growth`` times the second quarter on average over episodes. These are
estimates with a finite horizon and a finite grid, not certificates: a slowly diverging loop can
look stable, and margins are resolved only to ``tol``. Every result says so (``estimated=True``,
`EstimatedMargins.describe`). For a linear policy use `bench.score` instead (exact).

A policy is any object with ``initial_state(episodes) -> state`` and
``act(y, state) -> (u, state)`` acting on a batch ``y`` of shape (episodes, p).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from scipy import stats

from bench.kernel.errors import InvalidDataError
from bench.toolkit.rollout import LinearPlant


class BatchPolicy(Protocol):
    """A (possibly non-linear, stateful) policy acting on a batch of episodes."""

    def initial_state(self, episodes: int) -> Any: ...

    def act(self, y: np.ndarray, state: Any) -> tuple[np.ndarray, Any]: ...


@dataclass(frozen=True)
class EstimatedMargins:
    """Simulation estimates (never exact; see the module docstring)."""

    cost: float
    cost_halfwidth: float
    gain_margin_low: float
    gain_margin_high: float
    delay_margin_steps: int
    delay_margin_s: float
    estimated: bool = True

    def describe(self) -> str:
        """One line, marked as estimated."""
        return (f"ESTIMATED by simulation: cost {self.cost:.6g} +- {self.cost_halfwidth:.2g} (95%), gain margins "
                f"[{self.gain_margin_low:.3f}, {self.gain_margin_high:.3f}], delay margin "
                f"{self.delay_margin_steps} samples ({self.delay_margin_s:.3g} s)")


def simulate_policy(plant: LinearPlant, policy: BatchPolicy, *, episodes: int, steps: int, burn_in: int,
                    seed: int, gain: float = 1.0, delay: int = 0) -> np.ndarray:
    """Per-episode mean stage cost in 4 consecutive blocks, shape (episodes, 4); ``inf`` on overflow.

    The plant input is ``gain * u_{t - delay}`` (zero before the first action arrives); the cost
    weights the commanded ``u_t``. Same timing and noise order as `bench.toolkit.rollout`.
    """
    if steps % 4:
        raise InvalidDataError("steps", f"must be a multiple of 4, got {steps}")
    rng = np.random.default_rng(seed)
    x = np.zeros((episodes, plant.n_states))
    queue = [np.zeros((episodes, plant.n_inputs))] * delay
    state = policy.initial_state(episodes)
    total = np.zeros((episodes, 4))
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(burn_in + steps):
            y = plant.observe(x, None, plant.sensor_noise(rng, (episodes,)))
            u, state = policy.act(y, state)
            u = np.asarray(u, dtype=float).reshape(episodes, plant.n_inputs)
            queue.append(u)
            applied = gain * queue.pop(0)
            if t >= burn_in:
                total[:, (t - burn_in) * 4 // steps] += plant.stage_cost(x, u)
            x = plant.step(x, applied, plant.process_noise(rng, (episodes,)))
            if not np.all(np.isfinite(x)):
                return np.full((episodes, 4), np.inf)
    return total / (steps / 4)


def estimate_margins(problem: "Problem", policy: BatchPolicy, *, episodes: int = 32, steps: int = 4000,  # noqa: F821
                     burn_in: int = 1000, seed: int = 0, tol: float = 0.01, max_gain: float = 10.0,
                     max_delay: int = 50, growth: float = 2.0) -> EstimatedMargins:
    """Estimate cost, gain margins and delay margin of ``policy`` on ``problem`` (module docstring).

    The same noise (``seed``) is used at every perturbation level (common random numbers), so the
    bisections are monotone in the noise. ``max_gain`` and ``max_delay`` cap the searches (a
    margin at the cap means "at least this").
    """
    plant = LinearPlant.from_problem(problem)

    def run(gain: float = 1.0, delay: int = 0) -> np.ndarray:
        return simulate_policy(plant, policy, episodes=episodes, steps=steps, burn_in=burn_in, seed=seed,
                               gain=gain, delay=delay)

    def diverges(q: np.ndarray) -> bool:
        return (not np.all(np.isfinite(q))) or q[:, 3].mean() > growth * q[:, 1].mean()

    nominal = run()
    if diverges(nominal):
        raise InvalidDataError("policy", "the closed loop diverges in simulation without any perturbation")
    per_episode = nominal.mean(axis=1)
    hw = float(stats.t.ppf(0.975, episodes - 1) * per_episode.std(ddof=1) / math.sqrt(episodes))

    def bisect(good: float, bad: float) -> float:
        while abs(bad - good) > tol * max(1.0, abs(good)):
            mid = 0.5 * (good + bad)
            good, bad = (good, mid) if diverges(run(gain=mid)) else (mid, bad)
        return good

    high = max_gain if not diverges(run(gain=max_gain)) else bisect(1.0, max_gain)
    low = 0.0 if not diverges(run(gain=tol)) else bisect(1.0, tol)
    d = 0
    while d < max_delay and not diverges(run(delay=d + 1)):
        d += 1
    return EstimatedMargins(cost=float(per_episode.mean()), cost_halfwidth=hw, gain_margin_low=low,
                            gain_margin_high=high, delay_margin_steps=d, delay_margin_s=d * problem.Ts)


class LinearBatchPolicy:
    """A `bench.Controller` as a `BatchPolicy` (to check the estimates against `bench.score`)."""

    def __init__(self, controller: Any) -> None:
        self.K = controller

    def initial_state(self, episodes: int) -> np.ndarray:
        return np.zeros((episodes, self.K.order))

    def act(self, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K = self.K
        return z @ K.CK.T + y @ K.DK.T, z @ K.AK.T + y @ K.BK.T
