"""Example lqgbench plugin: a model-based method, a model-free method and a problem, registered
through entry points.

``lqr-observer`` (model-based: receives the `Problem`): the LQR state-feedback gain with an
observer whose poles are the LQR closed-loop poles scaled by ``speed`` (smaller = faster
observer), in the same delayed (predictor) form as LQG: ``xh+ = (A - B F - H C) xh + H y``,
``u = -F xh`` (``F`` the LQR gain, ``H`` the observer gain).

``random-search`` (model-free: receives only the `Environment`, never the plant): random search
over delayed-form controllers ``z+ = AK z + BK y``, ``u = CK z`` of order ``order``. It draws
``draws`` controllers with independent N(0, scale^2) entries, keeps the cheapest, then takes
``steps`` steps of local random search from it (a Gaussian step, kept only if cheaper; the step
size grows by 1.5 after a success and shrinks by 0.9 after a failure). ``oracle="cost"`` reads
`Environment.cost` (the exact expected cost, ``inf`` for an unstable loop); ``oracle="rollout"``
reads `Environment.rollout` (simulated episodes, incumbent and candidate on the same noise), which
cannot see a slow divergence: the harness's exact scoring then reports such a controller as unstable.

``first-order``: ``xdot = x + u + w``, ``y = x + v``, sampled with a zero-order hold at 0.1 s.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping

import control
import numpy as np

from bench import Controller, MethodError
from bench.toolkit.environment import Environment
from bench.toolkit.method import ModelBasedMethod, ModelFreeMethod, Synthesis
from bench.toolkit.parameters import Param
from problems import ContinuousOrigin, Problem


class LqrObserver(ModelBasedMethod):
    """LQR gain plus a pole-placed predictor observer."""

    name: ClassVar[str] = "lqr-observer"
    summary: ClassVar[str] = "LQR gain + observer at speed x the LQR poles (example plugin)"
    parameters: ClassVar[Mapping[str, Param]] = {
        "speed": Param(0.5, "observer poles / LQR poles (smaller: faster observer)",
                       low=0.0, low_open=True, high=1.0),
    }
    grid: ClassVar[Mapping[str, Any]] = {"speed": [0.25, 0.5, 0.75]}
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem: Problem, params: Mapping[str, Any], seed: int) -> Synthesis:
        A, B, C = problem.A, problem.B, problem.C
        F, _, _ = control.dlqr(A, B, problem.Q, problem.R)
        poles = float(params["speed"]) * np.linalg.eigvals(A - B @ F)
        H = control.place(A.T, C.T, poles).T  # observer gain by duality
        ctrl = Controller(AK=A - B @ F - H @ C, BK=H, CK=-F, dt=problem.Ts)
        return Synthesis(controller=ctrl, iterations=1, solver_status="closed-form (DARE and pole placement)",
                         info={"observer_poles": [[p.real, p.imag] for p in poles]})


class RandomSearch(ModelFreeMethod):
    """Random search over order-k delayed controllers, from the Environment's cost or rollouts only."""

    name: ClassVar[str] = "random-search"
    summary: ClassVar[str] = "random search over order-k controllers, Environment only (example plugin)"
    parameters: ClassVar[Mapping[str, Param]] = {
        "order": Param(1, "controller order k", low=1, high=8),
        "draws": Param(200, "random controllers drawn first", low=1),
        "steps": Param(200, "local random-search steps from the cheapest draw", low=0),
        "scale": Param(1.0, "standard deviation of the drawn entries", low=0.0, low_open=True),
        "oracle": Param("cost", "what the search reads: exact expected cost or simulated rollouts",
                        choices=("cost", "rollout")),
        "episodes": Param(4, "rollout oracle: episodes per comparison", low=2),
        "horizon": Param(200, "rollout oracle: averaged steps per episode (after as many burn-in steps)", low=1),
    }
    grid: ClassVar[Mapping[str, Any]] = {}
    stochastic: ClassVar[bool] = True

    def synthesize(self, env: Environment, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)
        k, m, p = params["order"], env.spec.n_inputs, env.spec.n_outputs
        rng = np.random.default_rng(seed)
        sizes = (k * k, k * p, m * k)

        def controller(theta: np.ndarray) -> Controller:
            a, b, _ = np.split(theta, np.cumsum(sizes)[:2])
            return Controller(AK=a.reshape(k, k), BK=b.reshape(k, p), CK=theta[-m * k:].reshape(m, k),
                              dt=env.spec.dt)

        def costs(thetas: list[np.ndarray]) -> np.ndarray:
            ctrls = [controller(t) for t in thetas]
            if params["oracle"] == "cost":
                return np.array([env.cost(c) for c in ctrls])
            sims = env.rollout(ctrls, episodes=params["episodes"], steps=params["horizon"],
                               burn_in=params["horizon"], seed=int(rng.integers(2**31)))
            return sims.mean(axis=1)  # inf where an episode overflowed

        thetas = list(params["scale"] * rng.standard_normal((params["draws"], sum(sizes))))
        first = costs(thetas)
        if not np.isfinite(first).any():
            raise MethodError(f"none of {params['draws']} random order-{k} controllers stabilises the loop")
        best, best_cost = thetas[int(np.argmin(first))], float(np.min(first))
        sigma = 0.1 * params["scale"]
        accepted = 0
        for _ in range(params["steps"]):
            candidate = best + sigma * rng.standard_normal(best.size)
            if params["oracle"] == "cost":  # exact: the incumbent's cost is known
                incumbent, challenger = best_cost, float(costs([candidate])[0])
            else:  # simulated: compare both on the same noise
                incumbent, challenger = costs([best, candidate])
            if challenger < incumbent:
                best, best_cost, sigma, accepted = candidate, challenger, sigma * 1.5, accepted + 1
            else:
                sigma *= 0.9
        return Synthesis(controller=controller(best), iterations=params["steps"], evaluations=env.evaluations,
                         converged=None,
                         solver_status=f"budget: {params['draws']} draws, {params['steps']} random-search steps "
                                       f"({params['oracle']} oracle)",
                         info={"theta": best.tolist(), "accepted_steps": accepted})


def first_order() -> Problem:
    """A first-order unstable plant (continuous pole at +1 rad/s)."""
    return Problem.from_continuous(
        name="first-order",
        origin=ContinuousOrigin(A=[[1.0]], B=[[1.0]], Bw=[[1.0]], C=[[1.0]], method="zoh",
                                note="xdot = x + u + w, y = x + v"),
        Ts=0.1, Q=[[1.0]], R=[[1.0]], W=[[1.0]], V=[[0.1]],
        title="First-order unstable plant (example plugin)",
        citation="lqgbench example plugin (examples/plugin)",
        notes="A minimal plugin problem; no published reference values.",
    )
