"""Oracle throughput: exact reward + gradient evaluations per second of `bench.toolkit.oracle.PolicyOracle`.

Against a plain per-theta loop, run here in the same process on the same ``theta``: for each
policy, ``bench.toolkit.oracle.adjoint_gradient`` with ``lyap=scipy.linalg.solve_discrete_lyapunov``
(one Lyapunov solve for the cost, one extra for the adjoint, then ``dJ/dtheta_i`` by traces;
seed appendix). Both give the exact ``J(theta)`` and ``dJ/dtheta``; the script prints the largest
relative difference between them (cost: ``|J1 - J2| / |J2|``; gradient: ``||g1 - g2|| / ||g2||``
per row) so that a fast wrong answer cannot pass as a speed-up.

Problems (seed choices):

- ``doyle``: companion form (seed Eq. (lqgcanon)), ``theta`` uniform in the seed's box
  ``H = [-0.2, 0] x [-0.2, 0] x [-40, 0] x [0, 40]`` (``methods.rl_search`` defaults), closed loop
  ``n = 4``; only stabilising draws are kept.
- ``flexible``: controllable canonical form of order 3 (seed Section IV), ``theta`` uniform in the
  seed's box ``problem.reference["theta_lower"/"theta_upper"]``, closed loop ``n = 7``; stabilising only.

The oracle evaluates the whole batch in one call (casadi ``map`` over 2 threads, JIT-compiled C
when the loop is small; the path used is printed); the baseline is single-threaded Python. The
oracle's first call (which compiles) is timed separately and excluded from the rate.

Run: ``python benchmarks/oracle_throughput.py [--batch N] [--repeat R] [--jit auto|on|off]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import scipy.linalg

import problems
from bench.toolkit.oracle import PolicyOracle, adjoint_gradient, closed_loop_data
from bench.toolkit.policies import make
from methods.rl_search import RlSearch


def _box(name: str) -> tuple[np.ndarray, np.ndarray, str, int]:
    d = RlSearch().defaults_for(name)
    return np.array(d["box_low"], float), np.array(d["box_high"], float), d["parametrisation"], d["order"]


def stabilising_thetas(problem: problems.Problem, par, low: np.ndarray, high: np.ndarray, count: int,
                       rng: np.random.Generator) -> np.ndarray:
    """``count`` draws uniform in ``[low, high]`` whose closed loop is Schur (numpy eigenvalues)."""

    out: list[np.ndarray] = []
    while len(out) < count:
        for t in low + (high - low) * rng.random((4 * count, low.size)):
            Acl, _, _ = closed_loop_data(problem, par, t)
            if np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0:
                out.append(t)
                if len(out) == count:
                    break
    return np.array(out)


def baseline(problem: problems.Problem, par, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-theta loop: scipy Lyapunov solves and the adjoint gradient."""
    cost = np.empty(len(thetas))
    grad = np.empty(thetas.shape)
    for i, t in enumerate(thetas):
        cost[i], grad[i] = adjoint_gradient(problem, par, t, lyap=scipy.linalg.solve_discrete_lyapunov)
    return cost, grad


def measure(name: str, batch: int, repeat: int, jit: bool | str, seed: int = 0) -> dict[str, float]:
    """Time the oracle and the baseline on the same stabilising ``theta`` of problem ``name``."""
    p = problems.get(name)
    low, high, kind, order = _box(name)
    par = make(kind, order)
    thetas = stabilising_thetas(p, par, low, high, batch, np.random.default_rng(seed))
    t0 = time.perf_counter()
    oracle = PolicyOracle(p, par, jit=jit)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = oracle(thetas)  # first call: creates (and compiles) the mapped function
    first = time.perf_counter() - t0
    fast = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = oracle(thetas)
        fast.append(time.perf_counter() - t0)
    slow = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        cost_b, grad_b = baseline(p, par, thetas)
        slow.append(time.perf_counter() - t0)
    assert res.stable.all(), "oracle called a stabilising theta unstable"
    cost_rel = np.max(np.abs(res.cost - cost_b) / np.abs(cost_b))
    grad_rel = np.max(np.linalg.norm(res.gradient - grad_b, axis=1) / np.linalg.norm(grad_b, axis=1))
    t_fast, t_slow = statistics.median(fast), statistics.median(slow)
    return {"n": p.A.shape[0] + par.order, "jit": oracle.jit, "build": build, "first": first,
            "oracle_rate": batch / t_fast, "baseline_rate": batch / t_slow, "ratio": t_slow / t_fast,
            "cost_rel": float(cost_rel), "grad_rel": float(grad_rel)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--batch", type=int, default=2048, help="stabilising policies per batch (default 2048)")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions; the median is used (default 3)")
    ap.add_argument("--jit", choices=("auto", "on", "off"), default="auto",
                    help="PolicyOracle's jit option (default auto: compiled for closed loops n <= 5)")
    ap.add_argument("--problems", default="doyle,flexible", help="comma-separated (default doyle,flexible)")
    args = ap.parse_args()
    if args.batch < 1 or args.repeat < 1:
        ap.error("--batch and --repeat must be >= 1")
    jit = {"auto": "auto", "on": True, "off": False}[args.jit]
    print(f"batch {args.batch}, median of {args.repeat} repeats; rates in reward+gradient evaluations/s")
    print(f"{'problem':9} {'n':>2} {'casadi path':22} {'build s':>7} {'1st s':>6} {'oracle/s':>10} "
          f"{'scipy loop/s':>12} {'ratio':>7} {'max rel dJ':>10} {'max rel dgrad':>13}")
    for name in args.problems.split(","):
        r = measure(name, args.batch, args.repeat, jit)
        path = "JIT C (qr), map x2 thr" if r["jit"] else "VM + LAPACK LU, map x2"
        print(f"{name:9} {r['n']:>2} {path:22} {r['build']:7.2f} {r['first']:6.2f} {r['oracle_rate']:10.0f} "
              f"{r['baseline_rate']:12.0f} {r['ratio']:6.1f}x {r['cost_rel']:10.1e} {r['grad_rel']:13.1e}")


if __name__ == "__main__":
    main()
