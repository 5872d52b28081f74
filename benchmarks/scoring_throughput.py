"""Scoring throughput: controllers per second through `bench.score`, against a plain baseline.

The baseline is what one would write by hand per controller with python-control and scipy:
``control.feedback`` for the closed loop, ``scipy.linalg.solve_discrete_lyapunov`` for the cost,
``control.disk_margins`` on a 1000-point grid and ``control.stability_margins``. It is approximate
(gridded margins); `bench.score` is exact. Both run here, in the same process, on the same controllers.

Run: ``python benchmarks/scoring_throughput.py [--count N]``
"""

from __future__ import annotations

import argparse
import time
import warnings

import control
import numpy as np
import scipy.linalg

import bench
import problems
from bench.kernel.lqg_solution import lqg_solution


def doyle_controllers(count: int, rng: np.random.Generator) -> list[bench.Controller]:
    """Second-order companion-form controllers near theta_LQG (closed loop n = 4)."""
    p = problems.get("doyle")
    base = np.array(p.reference["theta_lqg"])
    out = []
    while len(out) < count:
        t = base * (1 + 0.002 * rng.standard_normal(4))
        K = bench.Controller(AK=[[0, t[0]], [1, t[1]]], BK=[[1], [0]], CK=[[t[2], t[3]]], dt=p.Ts)
        if bench.exact_cost(p, K) < np.inf:
            out.append(K)
    return out


def flexible_controllers(count: int, rng: np.random.Generator) -> list[bench.Controller]:
    """Third-order canonical-form controllers from the seed's search box (closed loop n = 7)."""
    p = problems.get("flexible")
    lo, hi = np.array(p.reference["theta_lower"]), np.array(p.reference["theta_upper"])
    out = []
    while len(out) < count:
        t = lo + (hi - lo) * rng.random(6)
        K = bench.Controller(AK=[[0, 1, 0], [0, 0, 1], t[:3]], BK=[[0], [0], [1]], CK=[t[3:]], dt=p.Ts)
        if bench.exact_cost(p, K) < np.inf:
            out.append(K)
    return out


def baseline_score(p: problems.Problem, K: bench.Controller, omega: np.ndarray) -> tuple[float, float]:
    """Per-controller scoring by hand with python-control and scipy (gridded margins)."""
    P = p.plant()
    Kss = K.to_statespace()
    cl = control.feedback(P, Kss, sign=+1)  # u = K y: positive feedback
    if np.max(np.abs(cl.poles())) >= 1:
        return np.inf, 0.0
    n = p.n_states
    Acl = np.block([[p.A + p.B @ K.DK @ p.C, p.B @ K.CK], [K.BK @ p.C, K.AK]])
    Bn = np.block([[p.Bw, p.B @ K.DK], [np.zeros((K.order, p.Bw.shape[1])), K.BK]])
    Wn = scipy.linalg.block_diag(p.W, p.V)
    X = scipy.linalg.solve_discrete_lyapunov(Acl, Bn @ Wn @ Bn.T)
    Cu = np.hstack([K.DK @ p.C, K.CK])
    cost = np.trace(p.Q @ X[:n, :n]) + np.trace(p.R @ Cu @ X @ Cu.T)
    L = -Kss * P
    alpha = control.disk_margins(L, omega, skew=0.0)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        control.stability_margins(L)
    return float(cost), float(alpha)


def measure(name: str, controllers: list[bench.Controller]) -> None:
    p = problems.get(name)
    omega = np.linspace(1e-4, np.pi / p.Ts, 1000)
    bench.score(p, controllers[0])
    baseline_score(p, controllers[0], omega)
    t0 = time.perf_counter()
    ours = [bench.score(p, K) for K in controllers]
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    base = [baseline_score(p, K, omega) for K in controllers]
    t_base = time.perf_counter() - t0
    worst_cost = max(abs(s.cost - c) / c for s, (c, _) in zip(ours, base))
    n_cl = p.n_states + controllers[0].order
    print(f"{name:9s} n={n_cl}: bench.score {len(controllers) / t_ours:8.1f} ctrl/s | baseline "
          f"{len(controllers) / t_base:7.1f} ctrl/s | ratio {t_base / t_ours:5.1f}x | "
          f"max cost rel. diff {worst_cost:.1e} | exact alpha <= gridded alpha: "
          f"{all(s.alpha <= a * (1 + 1e-9) for s, (_, a) in zip(ours, base))}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=200, help="controllers per problem")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    lqg_solution(problems.get("doyle"))
    measure("doyle", doyle_controllers(args.count, rng))
    measure("flexible", flexible_controllers(args.count, rng))


if __name__ == "__main__":
    main()
