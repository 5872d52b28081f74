"""Oracle throughput and scaling: exact reward + gradient evaluations per second of `PolicyOracle`.

For each closed-loop order the script times `bench.toolkit.oracle.PolicyOracle` (whole batch in
one call, both of its solvers where they apply) against a lean per-policy baseline, run here in
the same process on the same stabilising policies:

    for each policy:  X = solve_discrete_lyapunov(Acl, Wcl),  Y = solve_discrete_lyapunov(Acl', M),
                      G = 2 Y Acl X,
                      dJ/dtheta = Jacl' vec(G) + JBK' vec(2 Y22 BK V) + JCK' vec(2 R CK X22)

(scipy's Lyapunov solver; ``Jacl``, ``JBK``, ``JCK`` are the constant Jacobians of ``vec Acl``,
``vec BK``, ``vec CK`` with respect to ``theta``, valid because the plants here have ``D = 0``;
the closed-loop matrices are built for the whole batch before the clock starts, so the baseline
times only solves and the gradient). Both give the exact ``J(theta)`` and ``dJ/dtheta``; the
largest relative differences (cost ``|J1 - J2| / |J2|``, gradient ``||g1 - g2|| / ||g2||`` per
policy) are printed so that a fast wrong answer cannot pass as a speed-up.

Closed loops (policies uniform in a box, stabilising draws only):

- order 4, ``doyle``: companion form of order 2 in the seed's box ``H`` (``methods.rl_search``).
- order 7, ``flexible``: controllable canonical form of order 3 in the seed's box.
- orders 12, 20, 40: `problems.random_plant.random_plant` of order ``n - 2`` (seed ``n``; a random
  SISO plant scaled to spectral radius 0.9) and a companion-form policy of order 2 with every
  parameter uniform in ``[-0.1, 0.1]``.

Both solvers are timed up to order 8 (``dense`` compiles up to there), ``eigen`` beyond; ``*``
marks the one ``PolicyOracle`` picks by default. The oracle's first call (building and compiling)
is excluded from its rate. The fitted growth
exponent is the least-squares slope of log(seconds per policy) against log(order) for the
``eigen`` solver at orders >= 12.

Run: ``python benchmarks/oracle_throughput.py [--orders 4,7,12,20,40] [--batch N] [--repeat R] [--json]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import numpy as np
import scipy.linalg

import problems
from bench.harness.runner import resolve
from bench.toolkit.oracle import PolicyOracle, closed_loop_data
from bench.toolkit.policies import Parametrisation, make
from methods.rl_search import RlSearch
from problems.random_plant import random_plant

SEED_PROBLEMS = {4: "doyle", 7: "flexible"}
# Both solvers are timed up to this closed-loop order (the dense one compiles up to 8 by default).
DENSE_COMPARED_UP_TO = 8


def case(n_cl: int) -> tuple[problems.Problem, Parametrisation, np.ndarray, np.ndarray]:
    """Problem, policy form and box for closed-loop order ``n_cl``."""
    if n_cl in SEED_PROBLEMS:
        name = SEED_PROBLEMS[n_cl]
        d = resolve(RlSearch(), name)  # the problem's own form and box (its settings)
        par = make(d["parametrisation"], d["order"])
        return problems.get(name), par, np.array(d["box_low"], float), np.array(d["box_high"], float)
    par = make("companion", 2)
    return random_plant(n_cl - 2, seed=n_cl), par, np.full(par.n_theta, -0.1), np.full(par.n_theta, 0.1)


def stabilising_thetas(problem: problems.Problem, par: Parametrisation, low: np.ndarray, high: np.ndarray,
                       count: int, rng: np.random.Generator) -> np.ndarray:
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


def jacobians(problem: problems.Problem, par: Parametrisation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant ``d vec(Acl) / d theta``, ``d vec(BK) / d theta``, ``d vec(CK) / d theta`` (``D = 0``)."""
    zero = np.zeros(par.n_theta)
    base = par.matrices(zero)
    n, k = problem.n_states, par.order
    cols_acl, cols_bk, cols_ck = [], [], []
    for i in range(par.n_theta):
        dAK, dBK, dCK = (a - b for a, b in zip(par.matrices(np.eye(par.n_theta)[i]), base))
        dAcl = np.zeros((n + k, n + k))
        dAcl[:n, n:] = problem.B @ dCK
        dAcl[n:, :n] = dBK @ problem.C
        dAcl[n:, n:] = dAK
        cols_acl.append(dAcl.ravel())
        cols_bk.append(dBK.ravel())
        cols_ck.append(dCK.ravel())
    return np.array(cols_acl).T, np.array(cols_bk).T, np.array(cols_ck).T


def baseline(problem: problems.Problem, par: Parametrisation, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lean per-policy loop of the module docstring (clock covers solves and gradient only)."""
    data = [closed_loop_data(problem, par, t) for t in thetas]
    mats = [par.matrices(t) for t in thetas]
    Jacl, Jbk, Jck = jacobians(problem, par)
    n, R, V = problem.n_states, problem.R, problem.V
    cost, grad = np.empty(len(thetas)), np.empty(thetas.shape)
    t0 = time.perf_counter()
    for i, ((Acl, Wcl, M), (_, BK, CK)) in enumerate(zip(data, mats)):
        X = scipy.linalg.solve_discrete_lyapunov(Acl, Wcl)
        Y = scipy.linalg.solve_discrete_lyapunov(Acl.T, M)
        G = 2.0 * Y @ Acl @ X
        cost[i] = np.trace(M @ X)
        grad[i] = (G.ravel() @ Jacl + (2.0 * Y[n:, n:] @ BK @ V).ravel() @ Jbk
                   + (2.0 * R @ CK @ X[n:, n:]).ravel() @ Jck)
    return cost, grad, time.perf_counter() - t0


def timed_oracle(oracle: PolicyOracle, thetas: np.ndarray, repeat: int) -> tuple[Any, float, float]:
    t0 = time.perf_counter()
    res = oracle(thetas)  # first call: creates (and compiles) the mapped function
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = oracle(thetas)
        runs.append(time.perf_counter() - t0)
    return res, first, statistics.median(runs)


def measure(n_cl: int, batch: int, base_count: int, repeat: int, seed: int = 0) -> list[dict[str, Any]]:
    """One row per applicable oracle solver at closed-loop order ``n_cl``."""
    p, par, low, high = case(n_cl)
    thetas = stabilising_thetas(p, par, low, high, batch, np.random.default_rng(seed))
    base_times = []
    for _ in range(repeat):
        cost_b, grad_b, t = baseline(p, par, thetas[:base_count])
        base_times.append(t)
    base_rate = base_count / statistics.median(base_times)
    rows = []
    for solver in ("dense", "eigen") if n_cl <= DENSE_COMPARED_UP_TO else ("eigen",):
        t0 = time.perf_counter()
        oracle = PolicyOracle(p, par, solver=solver)
        build = time.perf_counter() - t0
        res, first, t_fast = timed_oracle(oracle, thetas, repeat)
        assert res.stable.all(), f"{solver} called a stabilising policy unstable"
        c, g = res.cost[:base_count], res.gradient[:base_count]
        rate = batch / t_fast
        rows.append({"problem": p.name, "n_cl": n_cl, "solver": solver, "jit": oracle.jit,
                     "default": solver == PolicyOracle(p, par, solver="auto", jit=False).solver,
                     "build_s": build + first, "oracle_per_s": rate, "baseline_per_s": base_rate,
                     "ratio": rate / base_rate,
                     "max_rel_dJ": float(np.max(np.abs(c - cost_b) / np.abs(cost_b))),
                     "max_rel_dgrad": float(np.max(np.linalg.norm(g - grad_b, axis=1)
                                                   / np.linalg.norm(grad_b, axis=1)))})
    return rows


def growth_exponent(rows: list[dict[str, Any]]) -> float:
    """Slope of log(seconds per policy) on log(order), ``eigen`` solver at orders >= 12."""
    pts = [(r["n_cl"], 1.0 / r["oracle_per_s"]) for r in rows if r["solver"] == "eigen" and r["n_cl"] >= 12]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--orders", default="4,7,12,20,40", help="closed-loop orders (default 4,7,12,20,40)")
    ap.add_argument("--batch", type=int, default=2048, help="stabilising policies per oracle call (default 2048)")
    ap.add_argument("--baseline-count", type=int, default=256,
                    help="policies timed in the per-policy baseline, the first of the batch (default 256)")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions; the median is used (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON array of result objects")
    args = ap.parse_args()
    if args.batch < 1 or args.repeat < 1 or not 1 <= args.baseline_count <= args.batch:
        ap.error("--batch and --repeat must be >= 1 and 1 <= --baseline-count <= --batch")
    try:
        orders = [int(x) for x in args.orders.split(",")]
    except ValueError:
        ap.error(f"--orders: comma-separated integers, got {args.orders!r}")
    bad = [o for o in orders if o < 3]
    if bad:
        ap.error(f"--orders: closed-loop orders must be >= 3 (a plant of order >= 1 and a policy of order 2), "
                 f"got {bad}")
    rows = [row for o in orders for row in measure(o, args.batch, args.baseline_count, args.repeat)]
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"batch {args.batch} (baseline: first {args.baseline_count}), median of {args.repeat} repeats; "
          f"reward+gradient evaluations/s; * = the solver PolicyOracle picks by default")
    print(f"{'problem':10} {'n_cl':>4} {'solver':7} {'build s':>7} {'oracle/s':>10} {'baseline/s':>10} "
          f"{'ratio':>7} {'max rel dJ':>10} {'max rel dgrad':>13}")
    for r in rows:
        mark = "*" if r["default"] else " "
        print(f"{r['problem']:10} {r['n_cl']:>4} {r['solver']:6}{mark} {r['build_s']:7.2f} {r['oracle_per_s']:10.0f} "
              f"{r['baseline_per_s']:10.0f} {r['ratio']:6.1f}x {r['max_rel_dJ']:10.1e} {r['max_rel_dgrad']:13.1e}")
    print(f"growth of the eigen solver's time per policy, orders >= 12: n^{growth_exponent(rows):.2f}")


if __name__ == "__main__":
    main()
