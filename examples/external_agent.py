"""An agent written against the Gymnasium API only, trained, then scored by lqgbench.

The agent knows nothing of lqgbench's internals: it sees ``gymnasium.make("lqgbench/flexible-v0")``
(observations y, actions u, rewards), keeps a recurrent linear state ``z+ = A z + B y`` with
``A`` in companion form, and acts ``u = umax * tanh(C z / umax)`` (a saturating, so non-linear,
policy). It is trained by basic random search (Mania, Guy & Recht 2018, ARS V1: antithetic
perturbations, reward differences, step divided by the reward standard deviation) on episode
returns, with common seeds for each +/- pair.

Scoring: the linear part (``umax = inf``) is a `bench.Controller`, scored exactly by
`bench.score`; the saturating policy is scored by `bench.toolkit.estimated_margins` (simulation,
clearly marked ESTIMATED).

Run:  python examples/external_agent.py --iterations 30
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import bench.gym_env  # noqa: E402 - registers lqgbench/<problem>-v0 with Gymnasium
import problems  # noqa: E402
from bench import Controller, score  # noqa: E402
from bench.toolkit.estimated_margins import estimate_margins  # noqa: E402


class RecurrentAgent:
    """z+ = A(th) z + e1 y, u = umax tanh(C(th) z / umax); theta = [a_1..a_k, c_1..c_k]."""

    def __init__(self, order: int, umax: float) -> None:
        self.k, self.umax = order, umax

    def matrices(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self.k
        A = np.zeros((k, k))
        A[np.arange(1, k), np.arange(k - 1)] = 1.0
        A[:, -1] = theta[:k]
        B = np.zeros((k, 1))
        B[0, 0] = 1.0
        return A, B, theta[k:].reshape(1, k)

    def episode_return(self, env: gym.Env, theta: np.ndarray, seed: int) -> float:
        A, B, C = self.matrices(theta)
        y, _ = env.reset(seed=seed)
        z = np.zeros(self.k)
        total, done = 0.0, False
        while not done:
            v = C @ z
            u = self.umax * np.tanh(v / self.umax) if math.isfinite(self.umax) else v
            z = A @ z + B @ y
            if not np.all(np.isfinite(u)) or np.max(np.abs(z)) > 1e8:
                return -math.inf
            y, r, term, trunc, _ = env.step(u)
            total += r
            done = term or trunc
        return total

    # the BatchPolicy protocol of bench.toolkit.estimated_margins, for one theta
    def bind(self, theta: np.ndarray) -> "BoundPolicy":
        return BoundPolicy(self, theta)


class BoundPolicy:
    def __init__(self, agent: RecurrentAgent, theta: np.ndarray) -> None:
        self.agent = agent
        self.A, self.B, self.C = agent.matrices(theta)

    def initial_state(self, episodes: int) -> np.ndarray:
        return np.zeros((episodes, self.agent.k))

    def act(self, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = z @ self.C.T
        umax = self.agent.umax
        u = umax * np.tanh(v / umax) if math.isfinite(umax) else v
        return u, z @ self.A.T + y @ self.B.T


def train(env_id: str, order: int, umax: float, iterations: int, directions: int, step: float, noise: float,
          seed: int) -> tuple[RecurrentAgent, np.ndarray, list[float]]:
    """ARS V1 on episode returns; starts from the zero policy (open loop, stable for flexible)."""
    env = gym.make(env_id)
    agent = RecurrentAgent(order, umax)
    rng = np.random.default_rng(seed)
    theta = np.zeros(2 * order)
    history = []
    for _ in range(iterations):
        deltas = rng.standard_normal((directions, theta.size))
        seeds = rng.integers(2**31, size=directions)
        rp = np.array([agent.episode_return(env, theta + noise * d, int(s)) for d, s in zip(deltas, seeds)])
        rm = np.array([agent.episode_return(env, theta - noise * d, int(s)) for d, s in zip(deltas, seeds)])
        ok = np.isfinite(rp) & np.isfinite(rm)
        if ok.sum() >= 2:
            sigma = np.concatenate([rp[ok], rm[ok]]).std() or 1.0
            theta = theta + step / (ok.sum() * sigma) * ((rp[ok] - rm[ok])[:, None] * deltas[ok]).sum(axis=0)
        history.append(agent.episode_return(env, theta, 0))
    return agent, theta, history


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="flexible")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--directions", type=int, default=4)
    ap.add_argument("--order", type=int, default=2)
    ap.add_argument("--umax", type=float, default=0.05, help="saturation level of the non-linear policy")
    ap.add_argument("--step", type=float, default=0.005)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mc-episodes", type=int, default=16, help="episodes of the estimated-margin simulations")
    args = ap.parse_args(argv)

    env_id = bench.gym_env.env_id(args.problem)
    agent, theta, history = train(env_id, args.order, math.inf, args.iterations, args.directions, args.step,
                                  args.noise, args.seed)
    problem = problems.get(args.problem)
    A, B, C = agent.matrices(theta)
    exact = score(problem, Controller(AK=A, BK=B, CK=C, dt=problem.Ts))
    print(f"trained {args.iterations} iterations on {env_id}; last episode return {history[-1]:.6g}")
    print(f"linear policy, EXACT (bench.score): stable={exact.stable} cost={exact.cost:.6g} "
          f"ratio={exact.cost_ratio:.4g} m_d={exact.m_d:.5g} gain margins=[{exact.gain_margin_low:.4g}, "
          f"{exact.gain_margin_high:.4g}] PM={exact.phase_margin_deg:.4g} deg")
    out = {"theta": theta.tolist(), "exact": exact.to_dict()}
    saturating = RecurrentAgent(args.order, args.umax)
    if exact.stable:
        est = estimate_margins(problem, saturating.bind(theta), episodes=args.mc_episodes, steps=2000,
                               burn_in=500, seed=args.seed, tol=0.02, max_delay=20)
        print(f"saturating policy (umax={args.umax}): {est.describe()}")
        out["estimated"] = est.__dict__
    else:
        print("the linear policy does not stabilise the plant; no margins to estimate")
    return out


if __name__ == "__main__":
    main()
