"""``youla-frontier``: least exact LQG cost over all stabilising LTI controllers with a disk-margin target.

Every stabilising controller is the LQG observer with a stable Youla parameter ``Q``
(`bench.toolkit.youla`), and the closed-loop maps are affine in ``Q``. With ``Q = sum_k Q_k phi_k``
over ``n_basis`` real-pole Takenaka-Malmquist functions the problem

    minimise   J(q) / J_LQG = ||T_zw(q)||_2^2 / J_LQG            (exact convex quadratic, `h2_quadratic`)
    subject to sigma_max(S_i(q)(e^{j w}) - I/2) <= 1/alpha_t   for w in a frequency set,

``alpha_t = 2 (m_d - 1)/(m_d + 1)`` from the target ``m_d`` (seed: ``m_d = (2 + alpha)/(2 - alpha)``), is
one convex program (cvxpy + Clarabel, and SCS where Clarabel fails or ends inaccurate without a
solution; one second-order cone per frequency for one input, one ``2m x 2m`` singular-value bound of
the real embedding per frequency for ``m`` inputs). The
H-infinity constraint is semi-infinite; it is imposed on a grid (0 and ``n_freq`` points linear and
logarithmic in ``w Ts`` on ``(0, pi]``; ``n_freq = 0``: 256 for one input, 32 for several), then the controller is realised and its exact margin
computed (`bench.kernel.margins.sensitivity_disk_margin`); while it is below target, the exact
peak (with a cluster around it) and every local maximum above the bound on a dense grid of 4096
points are added; when the exact peak already lies on the grid (the solver's own tolerance), or
the shortfall is still below 1e-3 relative after two refinements, the bound is also tightened by
1.5 times the shortfall or twice the previous tightening (at most 1e-3; at most ``rounds`` solves). The returned controller then passes `bench.score` with
``m_d >= target (1 - 1e-9)`` and an exact cost equal to the program's quadratic at its solution (to
1e-8 relative), whatever the solver's status (``solver_status`` reads ``"..., verified"``), or the cell
fails with `MethodError`.

Every stable ``Q`` is a stabilising controller, so the constraint set is exactly the margin set
restricted to the basis, and the bases are nested: the value is non-increasing in ``n_basis``
and an upper bound on the least cost of any LTI controller meeting the target. For several inputs
the bound is on the unstructured norm, which is a lower bound on the scorer's all-channels-at-once
margin (`bench.kernel.margins.multiloop_disk_margin`), so the scored target is met but the global
claim holds for the unstructured margin only.

Basis poles (``poles``): empty picks four time constants geometrically spaced from one sample to
that of the slowest LQG closed-loop mode, ``a_i = exp(-1/tau_i)``, ``tau_i`` from 1 to
``1/(1 - rho)`` with ``rho`` the largest modulus among the eigenvalues of ``A - B F`` and
``A - H C``; the functions cycle through them. ``(0,)`` is the finite impulse response, ``(a,)``
the Laguerre basis. The controller has order ``n + n_basis p`` (``p`` measurements); no reduction
is applied.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, Mapping

import cvxpy as cp
import numpy as np

from bench.kernel import blas_threads
from bench.kernel.errors import InvalidDataError, MethodError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.margins import alpha_of, m_d_of, sensitivity_disk_margin
from bench.kernel.scoring import closed_loop, input_sensitivity, score
from bench.toolkit import lmi, youla
from bench.toolkit.frequencies import add_peaks, frequency_grid, local_maxima
from bench.toolkit.generalized_plant import disk_channel, h2_channel
from bench.toolkit.method import (
    ModelBasedMethod,
    Series,
    Synthesis,
    int_param,
    order_limit,
)
from bench.toolkit.parameters import Param
from bench.toolkit.targets import (
    RELATIVE_TARGETS,
    TARGET_PARAMETERS,
    disk_margin_target,
)

#: Number of automatic basis time constants (see the module docstring).
AUTO_POLES = 4
#: Largest plant order: the Gram matrix's Lyapunov equation has about n (n_w + p + m) + n_basis p m states.
MAX_PLANT_ORDER = 20
#: Most Youla coefficients (n_basis m p) on a plant with several inputs: AC1 (m = p = 3) took 25 s
#: per cell at 72 and 52 s at 144, HE3 (m = 4, p = 6) 179 s at 192, on the 2-core reference machine.
MAX_MIMO_COEFFICIENTS = 72
# Initial relative tightening of the bound (absorbs the conic solver's feasibility tolerance).
_TIGHTEN = 1e-7
# Largest relative tightening of the bound (when the exact peak is already imposed, or the shortfall
# persists after two refinements of the frequency set).
_TIGHTEN_MAX = 1e-3
# Default initial grids: one second-order cone per frequency for one input, one 4m x 4m
# semidefinite cone per frequency for m inputs (AC1, m = 3: 2.4 s per solve at 64 frequencies).
_N_FREQ_SISO, _N_FREQ_MIMO = 256, 32
# Iteration limit of the SCS fallback.
_SCS_MAX_ITERS = 100_000
# Points of the dense grid scanned for local maxima above the bound after each solve.
_DENSE = 4096
# The scorer's exact cost of the realised controller must equal the program's quadratic at its solution
# to this relative tolerance (measured: at most 1.3e-11 over the quick suite's cells).
_COST_RTOL = 1e-8


def auto_poles(problem: Any, count: int = AUTO_POLES) -> tuple[float, ...]:
    """The default basis poles of ``problem`` (module docstring): ``exp(-1/tau)``, ``tau`` in
    ``geomspace(1, 1/(1 - rho_LQG), count)``."""
    sol = lqg_solution(problem)
    rho = max(np.max(np.abs(np.linalg.eigvals(problem.A - problem.B @ sol.F))),
              np.max(np.abs(np.linalg.eigvals(problem.A - sol.H @ problem.C))))
    tau_max = 1.0 / max(1.0 - float(rho), 1e-9)
    return tuple(float(a) for a in np.exp(-1.0 / np.geomspace(1.0, max(tau_max, 1.0), count)))


def basis_of(problem: Any, n_basis: int, poles: tuple[float, ...], form: str) -> youla.Basis:
    """``n_basis`` functions cycling through ``poles`` (empty: `auto_poles`), plus ``Q_0`` in the current form."""
    chosen = tuple(float(a) for a in poles) if poles else auto_poles(problem)
    return youla.Basis(poles=tuple(chosen[k % len(chosen)] for k in range(n_basis)), current=form == "current")


class _Program:
    """The convex program on one frequency set, and the exact check of its solution."""

    def __init__(self, problem: Any, basis: youla.Basis) -> None:
        self.problem, self.basis = problem, basis
        sol = lqg_solution(problem)
        self.F, self.H = sol.F, sol.H
        quad = youla.h2_quadratic(youla.youla_maps(h2_channel(problem), sol.F, sol.H), basis)
        self.cost = youla.QuadraticCost(quad.j0 / sol.cost, quad.d / sol.cost, quad.Hq / sol.cost)
        self.R, self.c, _ = self.cost.least_squares()
        self.disk = youla.youla_maps(disk_channel(problem), sol.F, sol.H)
        self.m = problem.n_inputs

    def solve(self, freqs: np.ndarray, gamma: float) -> tuple[np.ndarray | None, str, int]:
        """``(q, status, iterations)`` minimising the cost with ``sigma_max <= gamma`` on ``freqs``."""
        a, M = youla.frequency_coefficients(self.disk, self.basis, freqs)
        q = cp.Variable(M.shape[2])
        m = self.m
        if m == 1:
            re = a.real[:, 0] + M.real[:, 0, :] @ q
            im = a.imag[:, 0] + M.imag[:, 0, :] @ q
            cons = [cp.SOC(np.full(freqs.size, gamma), cp.vstack([re, im]), axis=0)]
        else:
            cons = []
            for f in range(freqs.size):
                Mr = cp.reshape(a.real[f] + M.real[f] @ q, (m, m), order="F")
                Mi = cp.reshape(a.imag[f] + M.imag[f] @ q, (m, m), order="F")
                cons.append(cp.sigma_max(cp.bmat([[Mr, -Mi], [Mi, Mr]])) <= gamma)
        prob = cp.Problem(cp.Minimize(cp.sum_squares(self.R @ q + self.c)), cons)
        try:
            lmi.run_clarabel(prob)
            status = str(prob.status)
        except cp.error.SolverError:
            status = "solver_error"
        iters = int(prob.solver_stats.num_iters or 0) if prob.solver_stats and status != "solver_error" else 0
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE, cp.INFEASIBLE):
            # Clarabel fails on some semidefinite programs of plants with modes near z = 1 (UMV, DIS5);
            # SCS (first order) then usually solves them, and the exact check below certifies the result.
            try:
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
                    prob.solve(solver=cp.SCS, eps_abs=1e-9, eps_rel=1e-9, max_iters=_SCS_MAX_ITERS)
                status = f"clarabel {status}, scs {prob.status}"
                iters += int(prob.solver_stats.num_iters or 0) if prob.solver_stats else 0
            except cp.error.SolverError:
                return None, f"clarabel {status}, scs solver_error", iters
        ok = prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and q.value is not None
        return (np.asarray(q.value, dtype=float) if ok else None), status, iters

    def controller(self, q: np.ndarray) -> Any:
        P = self.problem
        return youla.controller(P.A, P.B, P.C, self.F, self.H, self.basis, q, P.Ts)

    def exact(self, q: np.ndarray) -> tuple[float, float]:
        """Exact ``alpha = 1/||S_i - I/2||_inf`` of the realised controller and its peak's ``w Ts``."""
        cl = closed_loop(self.problem, self.controller(q))
        dm = sensitivity_disk_margin(*input_sensitivity(cl), self.problem.Ts)
        return float(dm.alpha), float(dm.frequency) * self.problem.Ts

    def gains(self, q: np.ndarray, coefficients: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """``sigma_max(S_i - I/2)`` from the affine map's ``coefficients`` (`youla.frequency_coefficients`)."""
        a, M = coefficients
        vals = (a + M @ q).reshape(a.shape[0], self.m, self.m, order="F")
        return np.linalg.norm(vals, ord=2, axis=(1, 2))


class YoulaFrontier(ModelBasedMethod):
    """Least exact LQG cost over all stabilising controllers (Youla, finite basis) with disk margin >= target."""

    name: ClassVar[str] = "youla-frontier"
    series: ClassVar[Series] = Series(style="bound", refines="n_basis")
    summary: ClassVar[str] = "convex Youla synthesis: min exact LQG cost s.t. ||S_i - I/2|| <= 1/alpha(m_d) (Clarabel)"
    parameters: ClassVar[Mapping[str, Param]] = {
        **TARGET_PARAMETERS,
        "n_basis": Param(16, "basis functions of Q (controller order n + n_basis p)", low=1),
        "poles": Param((), "basis poles in [0, 1), cycled (empty: 4 up to the slowest LQG mode)"),
        "form": Param("delayed", "delayed (Q strictly proper, DK = 0) or current (Q_0 free)",
                      choices=lmi.FORMS),
        "n_freq": Param(0, "initial constraint grid on [0, pi] (0: 256 for one input, 32 for several)", low=0),
        "rounds": Param(20, "most convex solves while refining the frequency set", low=1),
    }
    grid: ClassVar[Mapping[str, Any]] = {"m_d_factor": RELATIVE_TARGETS, "n_basis": (4, 8, 16, 32, 64)}
    stochastic: ClassVar[bool] = False

    def supports(self, spec: Any, params: Mapping[str, Any] | None = None) -> str | None:
        limit = order_limit(spec.n_states, MAX_PLANT_ORDER, "the Gram matrix's Lyapunov equation has about "
                            "n (n_w + p + m) + n_basis p m states (youla_frontier.MAX_PLANT_ORDER)")
        if limit is None and params is not None and spec.n_inputs > 1:
            n_q = int(params["n_basis"]) * spec.n_inputs * spec.n_outputs
            if n_q > MAX_MIMO_COEFFICIENTS:
                return (f"n_basis x m x p = {n_q} Youla coefficients > {MAX_MIMO_COEFFICIENTS}: with several inputs "
                        f"each frequency is a semidefinite constraint, and one solve takes minutes on 2 cores "
                        f"(youla_frontier.MAX_MIMO_COEFFICIENTS)")
        return limit

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        target = disk_margin_target(problem, params["m_d"], params["m_d_factor"])
        n_basis, rounds = int_param(params, "n_basis"), int_param(params, "rounds")
        n_freq = int_param(params, "n_freq", minimum=0) or (_N_FREQ_SISO if problem.n_inputs == 1 else _N_FREQ_MIMO)
        try:
            poles = tuple(float(a) for a in params["poles"])
        except (TypeError, ValueError):
            raise InvalidDataError("poles", f"must be a list of numbers in [0, 1), got {params['poles']!r}") from None
        alpha_t = alpha_of(target)
        gamma_t = 1.0 / alpha_t
        with blas_threads.limited(1):  # small dense matrices: one BLAS thread is faster on 2 cores
            prog = _Program(problem, basis_of(problem, n_basis, poles, params["form"]))
            freqs = np.unique(np.concatenate([[0.0], frequency_grid(n_freq)]))
            dense = np.unique(np.concatenate([[0.0], frequency_grid(_DENSE)]))
            dense_coefficients = youla.frequency_coefficients(prog.disk, prog.basis, dense)  # once, not per round
            tighten, iterations, statuses = _TIGHTEN, 0, []
            q, alpha, met = None, 0.0, False
            for round_ in range(rounds):
                q, status, its = prog.solve(freqs, gamma_t * (1.0 - tighten))
                statuses.append(status)
                iterations += its
                if q is None:
                    break
                alpha, w_peak = prog.exact(q)
                if alpha >= alpha_t:
                    met = True
                    break
                deficit = 1.0 - alpha / alpha_t
                if np.min(np.abs(freqs - w_peak)) < 1e-9 or (round_ >= 2 and deficit < _TIGHTEN_MAX):
                    # the peak is already imposed (the solver's own tolerance), or still nearly met after
                    # two refinements of the frequency set
                    tighten = min(_TIGHTEN_MAX, max(2.0 * tighten, 1.5 * deficit))
                bound = gamma_t * (1.0 - tighten)
                peaks = local_maxima(dense, prog.gains(q, dense_coefficients), bound)
                freqs = add_peaks(np.unique(np.concatenate([freqs, peaks])), w_peak)
        if q is None:
            raise MethodError(f"youla-frontier: the convex program ended '{statuses[-1]}' for m_d >= {target:.6g} "
                              f"with {n_basis} basis functions (statuses {statuses})")
        if not met:
            raise MethodError(f"youla-frontier: after {len(statuses)} solves the exact m_d is {m_d_of(alpha):.9g} < "
                              f"target {target:.9g} (statuses {statuses}); raise rounds or n_freq")
        K = prog.controller(q)
        s = score(problem, K)
        if not (s.stable and s.m_d >= target * (1.0 - 1e-9)):
            raise MethodError(f"youla-frontier: the scorer finds m_d = {s.m_d:.9g} < target {target} "
                              f"(stable={s.stable}, status {statuses[-1]})")
        model = prog.cost(q)
        if not abs(s.cost_ratio - model) <= _COST_RTOL * model:
            raise MethodError(f"youla-frontier: exact cost ratio {s.cost_ratio:.9g} differs from the convex "
                              f"program's {model:.9g} (status {statuses[-1]})")
        return Synthesis(
            controller=K, iterations=iterations, converged=statuses[-1] == cp.OPTIMAL,
            solver_status=f"{statuses[-1]}, verified ({len(statuses)} solves, {freqs.size} frequencies)",
            info={"m_d_target": target, "alpha_target": alpha_t, "n_basis": n_basis,
                  "poles": sorted(set(prog.basis.poles)),
                  "form": params["form"], "cost_ratio_model": prog.cost(q), "solves": len(statuses),
                  "statuses": statuses, "n_freqs": int(freqs.size), "tightening": tighten,
                  "controller_order": K.order},
        )


ENTRY = YoulaFrontier
