"""LMI (cvxpy + Clarabel) versus Riccati (slycot sb10dd) H-infinity synthesis: time per plant size.

For each plant: the LMI time of `bench.hinf_synthesis` (gamma minimisation, rescaled re-solve,
reconstruction: three SDPs, and the closed-loop certificate), the time of ONE raw sb10dd call at the LMI's gamma * 1.01 (the plain
baseline, mean of 20), the ratio, and both gammas (sb10dd's by bisection with a closed-loop stability check).
Plants (LQG-balanced, as the methods use them): the built-in problems' `tradeoff_plant` (weight 1), then random plants of growing order
with the same channel structure (one input, one output). Prints a markdown table.
Run: ``python benchmarks/lmi_vs_riccati.py [--problems doyle,flexible] [--random-orders 6,10]``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import problems
from bench.kernel.lqg_solution import lqg_solution
from bench.toolkit.generalized_plant import (
    GeneralizedPlant,
    lqg_balancing,
    tradeoff_plant,
)
from bench.toolkit.hinf import hinf_synthesis
from bench.toolkit.riccati_reference import sb10dd_gamma
from problems import compleib

warnings.filterwarnings("ignore")


def random_plant(n: int, seed: int) -> GeneralizedPlant:
    """A random SISO plant of order n (eigenvalues in |z| < 1.05) with the channels of `lqg_plant`."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 1.05 / max(abs(np.linalg.eigvals(A)))
    B, Bw, C = rng.standard_normal((n, 1)), rng.standard_normal((n, 1)), rng.standard_normal((1, n))
    B1 = np.hstack([Bw, np.zeros((n, 1)), B])
    C1 = np.vstack([np.eye(n), np.zeros((1, n)), np.zeros((1, n))])
    D12 = np.vstack([np.zeros((n, 1)), [[1.0]], [[1.0]]])
    D11 = np.zeros((n + 2, 3))
    D11[-1, -1] = 0.5
    D21 = np.array([[0.0, 0.3, 0.0]])
    return GeneralizedPlant(A=A, B1=B1, B2=B, C1=C1, C2=C, D11=D11, D12=D12, D21=D21, dt=0.1,
                            inputs=("w0", "v0", "d0"), outputs=tuple(f"zx{i}" for i in range(n)) + ("zu0", "e0"))


def balanced(P: GeneralizedPlant) -> GeneralizedPlant:
    """LQG balancing as in `bench.toolkit.generalized_plant.lqg_balancing`, from the plant's own DAREs."""
    import scipy.linalg

    Pc = scipy.linalg.solve_discrete_are(P.A, P.B2, P.C1.T @ P.C1, P.D12.T @ P.D12)
    Pe = scipy.linalg.solve_discrete_are(P.A.T, P.C2.T, P.B1 @ P.B1.T, P.D21 @ P.D21.T)
    Lc = np.linalg.cholesky(0.5 * (Pe + Pe.T))
    U, s, _ = np.linalg.svd(Lc.T @ Pc @ Lc)
    return P.transformed(Lc @ U @ np.diag(s ** -0.25))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default=",".join(n for n in problems.names() if n not in compleib.NAMES),
                    help="problems (default: the built-in ones but the COMPleib plants)")
    ap.add_argument("--random-orders", default="6,10", help="orders of the random plants")
    args = ap.parse_args(argv)
    import slycot  # noqa: F401 - imported once, outside the timed loops
    cases = []
    for name in [n for n in args.problems.split(",") if n]:
        p = problems.get(name)
        try:
            cases.append((name, tradeoff_plant(p, 1.0, lqg_solution(p).cost).transformed(lqg_balancing(p))))
        except Exception as exc:  # a plant that cannot be balanced is reported, not hidden
            print(f"| {name} | {p.A.shape[0]} | cannot balance: {exc} | | | | | |")
    cases += [(f"random n={n}", balanced(random_plant(int(n), int(n)))) for n in args.random_orders.split(",") if n]
    print("| plant | n | LMI s (3 SDPs) | one sb10dd call s | ratio | gamma LMI | gamma sb10dd | rel. diff |")
    print("|---|---|---|---|---|---|---|---|")
    for label, P in cases:
        t0 = time.perf_counter()
        try:
            g_lmi = hinf_synthesis(P, "current", balance=False).gamma  # certified by its closed loop
        except Exception as exc:  # a failed SDP is reported, not hidden
            print(f"| {label} | {P.A.shape[0]} | LMI failed: {exc} | | | | | |")
            continue
        t_lmi = time.perf_counter() - t0
        reps = 20
        A, B, C, D, nc, nm = P.as_slycot()
        t0 = time.perf_counter()
        for _ in range(reps):  # the raw Riccati call only (no checks)
            slycot.sb10dd(A.shape[0], B.shape[1], C.shape[0], nc, nm, 1.01 * g_lmi, A, B, C, D)
        t_ric = (time.perf_counter() - t0) / reps
        g_ric = sb10dd_gamma(P, 10 * g_lmi)
        print(f"| {label} | {P.A.shape[0]} | {t_lmi:.3f} | {t_ric:.5f} | {t_lmi / t_ric:.0f} | {g_lmi:.6g} | "
              f"{g_ric:.6g} | {g_lmi / g_ric - 1:.1e} |")


if __name__ == "__main__":
    main()
