"""An agent written against the Gymnasium API only, trained, then scored and stored by lqgbench.

The agent knows nothing of lqgbench's internals: it sees ``gymnasium.make("lqgbench/flexible-v1")``
(normalised observations and actions, rewards), keeps a recurrent linear state ``z+ = A z + B obs``
with ``A`` in companion form, and acts ``a = C z``. It is trained by basic random search (Mania, Guy
& Recht 2018, ARS V1: antithetic perturbations, reward differences, step divided by the reward
standard deviation) on episode returns, with common seeds for each +/- pair.

Scoring and storing, with `bench.harness.submit.submit`:

* the linear agent is a `bench.Controller` once the environment's scales are put back
  (``obs = y / sigma_y``, ``u = action_scale * a``: ``BK = B / sigma_y``, ``CK = action_scale C``),
  scored EXACTLY by `bench.score` and stored as ``ars-agent-linear``;
* its saturating version ``a = umax tanh(C z / umax)`` (a non-linear policy, acting on the same
  normalised spaces) is scored by simulation (ESTIMATED cost with a 95% interval, gain and delay
  margins, bounds where a search stopped at its cap) and stored as ``ars-agent``.

Both then appear in ``python -m bench show --problems flexible`` and in the report.

Run:  python examples/external_agent.py --iterations 30 [--db lqgbench.sqlite]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import bench.gym_env  # noqa: E402 - registers lqgbench/<problem>-v1 with Gymnasium
import problems  # noqa: E402
from bench import Controller  # noqa: E402
from bench.harness.submit import submit  # noqa: E402


class RecurrentAgent:
    """z+ = A(th) z + e1 obs, a = umax tanh(C(th) z / umax) (linear when umax = inf); theta = [a_1..a_k, c_1..c_k]."""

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

    def action(self, v: np.ndarray) -> np.ndarray:
        return self.umax * np.tanh(v / self.umax) if math.isfinite(self.umax) else v

    def episode_return(self, env: gym.Env, theta: np.ndarray, seed: int) -> float:
        A, B, C = self.matrices(theta)
        obs, _ = env.reset(seed=seed)
        z = np.zeros(self.k)
        total, done = 0.0, False
        while not done:
            a = self.action(C @ z)
            z = A @ z + B @ obs
            if not np.all(np.isfinite(a)) or np.max(np.abs(z)) > 1e8:
                return -math.inf
            obs, r, term, trunc, _ = env.step(a)
            total += r
            done = term or trunc
        return total

    def bind(self, theta: np.ndarray) -> "BoundPolicy":
        """The agent with parameters ``theta`` as a batch policy (what `submit` simulates)."""
        return BoundPolicy(self, theta)


class BoundPolicy:
    """`RecurrentAgent` at one theta, acting on a batch of episodes (``initial_state`` / ``act``)."""

    def __init__(self, agent: RecurrentAgent, theta: np.ndarray) -> None:
        self.agent = agent
        self.A, self.B, self.C = agent.matrices(theta)

    def initial_state(self, episodes: int) -> np.ndarray:
        return np.zeros((episodes, self.agent.k))

    def act(self, obs: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.agent.action(z @ self.C.T), z @ self.A.T + obs @ self.B.T


def train(env_id: str, order: int, iterations: int, directions: int, step: float, noise: float,
          seed: int) -> tuple[RecurrentAgent, np.ndarray, list[float]]:
    """ARS V1 on episode returns of the linear agent; starts from the zero policy (open loop, stable for flexible)."""
    env = gym.make(env_id)
    agent = RecurrentAgent(order, math.inf)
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
    ap.add_argument("--umax", type=float, default=0.1,
                    help="saturation of the non-linear policy, in normalised action units (1 = the action bound)")
    ap.add_argument("--step", type=float, default=0.005)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mc-episodes", type=int, default=16, help="episodes of the estimated-margin simulations")
    ap.add_argument("--db", default="lqgbench.sqlite", help="results store the agent is written to")
    args = ap.parse_args(argv)

    env_id = bench.gym_env.env_id(args.problem)
    agent, theta, history = train(env_id, args.order, args.iterations, args.directions, args.step, args.noise,
                                  args.seed)
    print(f"trained {args.iterations} iterations on {env_id}; last episode return {history[-1]:.6g}")
    problem = problems.get(args.problem)
    env = gym.make(env_id).unwrapped
    A, B, C = agent.matrices(theta)
    linear = Controller(AK=A, BK=B / env.observation_scale[None, :], CK=env.action_scale[:, None] * C, dt=problem.Ts)
    params = {"iterations": args.iterations, "order": args.order}
    exact = submit(problem, linear, name="ars-agent-linear", db=args.db, params=params, seed=args.seed,
                   command="python examples/external_agent.py")
    if exact["stable"]:
        print(f"linear agent, EXACT (bench.score): cost={exact['cost']:.6g} ratio={exact['cost_ratio']:.4g} "
              f"m_d={exact['m_d']:.5g} gain margins=[{exact['gain_margin_low']:.4g}, {exact['gain_margin_high']:.4g}] "
              f"PM={exact['phase_margin_deg']:.4g} deg")
    else:
        print("linear agent, EXACT (bench.score): the closed loop is unstable (no margins)")
    saturating = RecurrentAgent(args.order, args.umax)
    est = submit(problem, policy=saturating.bind(theta), name="ars-agent", db=args.db,
                 params=dict(params, umax=args.umax), seed=args.seed, spaces="normalised",
                 simulation={"episodes": args.mc_episodes, "steps": 2000, "burn_in": 500, "tol": 0.02,
                             "max_delay": 20}, command="python examples/external_agent.py")
    if est["stable"]:
        bounds = est["bounds"]
        mark = {">=": ">= ", "<=": "<= "}
        print(f"saturating agent (umax={args.umax}), ESTIMATED by simulation: cost {est['cost']:.6g} "
              f"[{est['cost_ci_low']:.4g}, {est['cost_ci_high']:.4g}] (95%), gain margins "
              f"[{mark.get(bounds.get('gain_margin_low'), '')}{est['gain_margin_low']:.3g}, "
              f"{mark.get(bounds.get('gain_margin_high'), '')}{est['gain_margin_high']:.3g}], delay margin "
              f"{mark.get(bounds.get('delay_margin_steps'), '')}{est['delay_margin_steps']} samples")
    else:
        print("saturating agent: the closed loop diverges in simulation (unstable; no margins)")
    print(f"stored both in {args.db}: python -m bench show --db {args.db} --problems {args.problem}")
    return {"theta": theta.tolist(), "exact": exact, "estimated": est}


if __name__ == "__main__":
    main()
