"""Scoring throughput: seconds per controller through `bench.score` from closed-loop order 4 to 1000.

Cases, by closed-loop order ``n``:

- ``4``: Doyle's example with second-order companion-form controllers within 0.2% of the seed's
  theta_LQG (only stabilising draws kept);
- ``7``: the flexible system with third-order canonical-form controllers drawn from the seed's
  search box (stabilising draws only);
- any other multiple of 4: the spring chain of ``n/4`` masses (`problems.spring_chain`, plant order
  ``n/2``, modal damping 0.02) with its LQG controller (order ``n/2``), first as designed, then with
  every entry of both gains ``K``, ``L`` perturbed by 1% (stabilising draws only);
- ``--problems NAMES``: named problems (e.g. the COMPleib plants with several inputs, where the
  multiloop disk margin is computed), their LQG controller and 1% perturbations of its gains as for
  the spring chain; no baseline (python-control has no exact multiloop margin to compare with).
- ``--ltr NAMES`` (default ``BDT2,ISS1``): the multiloop rows, each named plant's ``ltr`` controller
  (default parameters; BDT2: closed-loop order 164 with 4 inputs, ISS1: 540 with 3 inputs), timed
  cold once. Their baseline is the multiloop margin computed by hand, slycot's ``ab13md`` (the
  D-scaled upper bound of mu) on a 1000-point grid of ``S_i - I/2``, skipped without slycot; the
  line reports its ``alpha`` against the certified ``alpha_multiloop_low`` (the grid's can only be
  larger, up to the optimiser's accuracy at each point) and the bracket ``alpha_multiloop_gap``.

The baseline is what one would write by hand per controller with python-control and scipy:
``control.feedback`` and its poles for stability, ``scipy.linalg.solve_discrete_lyapunov`` for the
cost and ``control.disk_margins`` on a 1000-point grid for ``alpha``. It is approximate (a gridded
margin can only be larger than the exact one); `bench.score` also computes the classical margins
exactly. Both run in this process on the same controllers; the script prints the largest relative
cost difference and ``(grid alpha - exact alpha) / exact alpha``, and whether the exact ``alpha``
is never above the gridded one.

Run: ``python benchmarks/scoring_throughput.py [--orders 4,7,20,100,500,1000] [--problems NAMES] [--ltr NAMES]
[--count N] [--baseline-max-order N] [--json]``
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import control
import numpy as np
import scipy.linalg

import bench
import methods
import problems
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import closed_loop, input_sensitivity
from problems.spring_chain import spring_chain

DEFAULT_ORDERS = (4, 7, 20, 100, 500, 1000)
DEFAULT_LTR = ("BDT2", "ISS1")


@dataclass
class Case:
    """One closed-loop order: the problem, its controllers and how long building them took."""

    label: str
    problem: problems.Problem
    controllers: list[bench.Controller]
    problem_s: float
    lqg_s: float


@dataclass
class Row:
    """The measurements of one case (baseline fields ``None`` where the baseline was skipped)."""

    n_cl: int
    case: str
    controllers: int
    problem_s: float
    lqg_s: float
    score_s: float
    baseline_s: float | None
    ratio: float | None
    max_cost_rel_diff: float | None
    max_alpha_rel_diff: float | None
    alpha_never_above_grid: bool | None
    alpha_multiloop_gap: float | None = None


def default_count(n_cl: int) -> int:
    """Controllers per order: 200 for the small loops, down to 2 at order 1000."""
    return max(2, min(200, 2000 // n_cl))


def doyle_case(count: int, rng: np.random.Generator) -> Case:
    """Second-order companion-form controllers near theta_LQG (closed loop n = 4)."""
    t0 = time.perf_counter()
    p = problems.get("doyle")
    t1 = time.perf_counter()
    lqg_solution(p)
    t2 = time.perf_counter()
    base = np.array(p.reference["theta_lqg"])
    out = []
    while len(out) < count:
        t = base * (1 + 0.002 * rng.standard_normal(4))
        K = bench.Controller(AK=[[0, t[0]], [1, t[1]]], BK=[[1], [0]], CK=[[t[2], t[3]]], dt=p.Ts)
        if bench.exact_cost(p, K) < np.inf:
            out.append(K)
    return Case("doyle", p, out, t1 - t0, t2 - t1)


def flexible_case(count: int, rng: np.random.Generator) -> Case:
    """Third-order canonical-form controllers from the seed's search box (closed loop n = 7)."""
    t0 = time.perf_counter()
    p = problems.get("flexible")
    t1 = time.perf_counter()
    lqg_solution(p)
    t2 = time.perf_counter()
    lo, hi = np.array(p.reference["theta_lower"]), np.array(p.reference["theta_upper"])
    out = []
    while len(out) < count:
        t = lo + (hi - lo) * rng.random(6)
        K = bench.Controller(AK=[[0, 1, 0], [0, 0, 1], t[:3]], BK=[[0], [0], [1]], CK=[t[3:]], dt=p.Ts)
        if bench.exact_cost(p, K) < np.inf:
            out.append(K)
    return Case("flexible", p, out, t1 - t0, t2 - t1)


def chain_case(n_cl: int, count: int, rng: np.random.Generator) -> Case:
    """The spring chain of ``n_cl / 4`` masses with its LQG controller and 1% perturbations of it."""
    t0 = time.perf_counter()
    p = spring_chain(n_cl // 4)
    t1 = time.perf_counter()
    return perturbed_lqg_case(f"spring chain, {n_cl // 4} masses", p, count, rng, t1 - t0)


def named_case(name: str, count: int, rng: np.random.Generator) -> Case:
    """A named problem with its LQG controller and 1% perturbations of it."""
    t0 = time.perf_counter()
    p = problems.get(name)
    t1 = time.perf_counter()
    return perturbed_lqg_case(f"{name}, {p.n_inputs} inputs", p, count, rng, t1 - t0)


def perturbed_lqg_case(label: str, p: problems.Problem, count: int, rng: np.random.Generator,
                       problem_s: float) -> Case:
    """The LQG controller of ``p`` and copies with every entry of both gains perturbed by 1% (stable only).

    Written for the delayed form with ``D = 0``: a plant with feedthrough gets the loop-shifted law
    only for the designed controller, so its copies are skipped.
    """
    t0 = time.perf_counter()
    sol = lqg_solution(p)
    t1 = time.perf_counter()
    out = [sol.controller]
    has_d = p.D is not None and np.any(np.asarray(p.D) != 0)
    while len(out) < count and not has_d:
        F = sol.F * (1 + 0.01 * rng.standard_normal(sol.F.shape))
        H = sol.H * (1 + 0.01 * rng.standard_normal(sol.H.shape))
        ctrl = bench.Controller(AK=p.A - p.B @ F - H @ p.C, BK=H, CK=-F, dt=p.Ts)
        if closed_loop(p, ctrl).spectral_radius() < 1.0:
            out.append(ctrl)
    return Case(label, p, out, problem_s, t1 - t0)


def make_case(n_cl: int, count: int, rng: np.random.Generator) -> Case:
    """The case of closed-loop order ``n_cl`` (4: Doyle, 7: flexible, a multiple of 4: spring chain)."""
    if n_cl == 4:
        return doyle_case(count, rng)
    if n_cl == 7:
        return flexible_case(count, rng)
    if n_cl % 4 or n_cl < 8:
        raise SystemExit(f"--orders: {n_cl} is neither 4, 7 nor a multiple of 4 from 8 up")
    return chain_case(n_cl, count, rng)


def baseline_score(p: problems.Problem, K: bench.Controller, omega: np.ndarray) -> tuple[float, float]:
    """Per-controller scoring by hand with python-control and scipy: exact cost, gridded ``alpha``."""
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
    alpha = control.disk_margins(-Kss * P, omega, skew=0.0)[0]
    return float(cost), float(alpha)


def measure(n_cl: int, case: Case, with_baseline: bool) -> Row:
    """Time `bench.score` (and the baseline) over the case's controllers."""
    p, controllers = case.problem, case.controllers
    omega = np.linspace(1e-4, np.pi / p.Ts, 1000)
    if n_cl <= 100:  # warm caches and imports outside the timing; large cases are timed cold
        bench.score(p, controllers[0])
        if with_baseline:
            baseline_score(p, controllers[0], omega)
    t0 = time.perf_counter()
    ours = [bench.score(p, K) for K in controllers]
    score_s = (time.perf_counter() - t0) / len(controllers)
    row = Row(n_cl, case.label, len(controllers), case.problem_s, case.lqg_s, score_s, None, None, None, None, None)
    if not with_baseline:
        return row
    t0 = time.perf_counter()
    base = [baseline_score(p, K, omega) for K in controllers]
    row.baseline_s = (time.perf_counter() - t0) / len(controllers)
    row.ratio = row.baseline_s / score_s
    row.max_cost_rel_diff = max(abs(s.cost - c) / c for s, (c, _) in zip(ours, base))
    row.max_alpha_rel_diff = max((a - s.alpha) / s.alpha for s, (_, a) in zip(ours, base))
    row.alpha_never_above_grid = all(s.alpha <= a * (1 + 1e-9) for s, (_, a) in zip(ours, base))
    return row


def ltr_case(name: str) -> Case:
    """A named plant's ``ltr`` controller (default parameters): one multiloop loop."""
    t0 = time.perf_counter()
    p = problems.get(name)
    t1 = time.perf_counter()
    method = methods.get("ltr")
    params = {k: v.default for k, v in method.params().items()}
    K = method.synthesize(p, params, 0).controller
    t2 = time.perf_counter()
    return Case(f"{name} ltr, {p.n_inputs} inputs", p, [K], t1 - t0, t2 - t1)


def gridded_multiloop_alpha(p: problems.Problem, K: bench.Controller, points: int = 1000) -> float | None:
    """The multiloop margin by hand: slycot's ``ab13md`` (D-scaled bound of mu) on a frequency grid of
    ``S_i - I/2`` from dense solves; ``None`` without slycot."""
    try:
        import slycot
    except ImportError:
        return None
    A, B, C, D = input_sensitivity(closed_loop(p, K))
    n, m = A.shape[0], D.shape[0]
    worst = 0.0
    for theta in np.linspace(0.0, np.pi, points):
        G = C @ np.linalg.solve(np.exp(1j * theta) * np.eye(n) - A, B) + D - 0.5 * np.eye(m)
        bound = slycot.ab13md(np.asfortranarray(G), np.ones(m, dtype=int), 2 * np.ones(m, dtype=int))[0]
        worst = max(worst, float(bound))
    return 1.0 / worst


def measure_multiloop(case: Case) -> Row:
    """Time `bench.score` cold on one multiloop loop, and the gridded ``ab13md`` baseline."""
    p, K = case.problem, case.controllers[0]
    t0 = time.perf_counter()
    s = bench.score(p, K)
    score_s = time.perf_counter() - t0
    n_cl = p.n_states + K.order
    row = Row(n_cl, case.label, 1, case.problem_s, case.lqg_s, score_s, None, None, None, None, None,
              getattr(s, "alpha_multiloop_gap", None))
    t0 = time.perf_counter()
    grid = gridded_multiloop_alpha(p, K)
    if grid is not None:
        row.baseline_s = time.perf_counter() - t0
        row.ratio = row.baseline_s / score_s
        row.max_alpha_rel_diff = (grid - s.alpha_multiloop_low) / s.alpha_multiloop_low
        row.alpha_never_above_grid = s.alpha_multiloop_low <= grid * (1 + 1e-6)
    return row


def _fmt(x: Any, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def print_row(row: Row, baseline_max: int) -> None:
    """One human-readable line per order."""
    base = (f"baseline {_fmt(row.baseline_s, '.3g')} s | ratio {_fmt(row.ratio, '.1f')}x | "
            f"cost rel. diff {_fmt(row.max_cost_rel_diff, '.1e')} | grid alpha above exact by at most "
            f"{_fmt(row.max_alpha_rel_diff, '.1e')} | exact alpha <= grid alpha: {row.alpha_never_above_grid}"
            if row.baseline_s is not None else "baseline skipped" + (
                f" (order above --baseline-max-order {baseline_max})" if row.n_cl > baseline_max else ""))
    gap = f" | multiloop bracket {row.alpha_multiloop_gap:.2g}" if row.alpha_multiloop_gap is not None else ""
    print(f"n_cl={row.n_cl:5d} {row.case} ({row.controllers} controllers; problem {row.problem_s:.2f} s, "
          f"design {row.lqg_s:.2f} s): bench.score {row.score_s:.3g} s/controller | {base}{gap}", flush=True)


def _orders(text: str) -> list[int]:
    """``--orders`` as a list of integers (comma-separated; empty: none)."""
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated integers, got {text!r}") from None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--orders", type=_orders, default=list(DEFAULT_ORDERS),
                        help="comma-separated closed-loop orders: 4 (Doyle), 7 (flexible), multiples of 4 "
                             "(spring chain); default " + ",".join(map(str, DEFAULT_ORDERS)))
    parser.add_argument("--problems", default="",
                        help="comma-separated problem names timed after the orders (LQG and perturbed copies)")
    parser.add_argument("--ltr", default=",".join(DEFAULT_LTR),
                        help="comma-separated problems whose ltr controller is timed (multiloop rows; default "
                             + ",".join(DEFAULT_LTR) + "; empty: none)")
    parser.add_argument("--count", type=int, default=None,
                        help="controllers per order (default: 200 for small loops, 2000/n, at least 2)")
    parser.add_argument("--baseline-max-order", type=int, default=1000,
                        help="skip the python-control/scipy baseline above this order")
    parser.add_argument("--json", action="store_true", help="print one JSON array instead of lines")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for n_cl in args.orders:
        case = make_case(n_cl, args.count or default_count(n_cl), rng)
        row = measure(n_cl, case, n_cl <= args.baseline_max_order)
        rows.append(row)
        if not args.json:
            print_row(row, args.baseline_max_order)
    for name in (x for x in args.problems.split(",") if x.strip()):
        case = named_case(name.strip(), args.count or 20, rng)
        row = measure(case.problem.n_states + case.controllers[0].order, case, False)
        rows.append(row)
        if not args.json:
            print_row(row, args.baseline_max_order)
    for name in (x for x in args.ltr.split(",") if x.strip()):
        row = measure_multiloop(ltr_case(name.strip()))
        rows.append(row)
        if not args.json:
            print_row(row, args.baseline_max_order)
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=1))


if __name__ == "__main__":
    main()
