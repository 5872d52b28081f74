"""``structured-frontier``: least exact LQG cost of a fixed-order policy subject to a disk-margin target.

The model-based twin of ``rl-search``: the same policy parametrisation (`bench.toolkit.policies`), the
same per-problem search box (``rl-search``'s defaults), but the plant is known, so the
margin-constrained problem is solved directly instead of being approached through input
perturbations:

    minimise   J(theta)                          (exact LQG cost, `bench.toolkit.oracle.PolicyOracle`)
    subject to ||S_i(theta) - I/2||_inf <= 1/alpha_t,   alpha_t = 2 (m_d - 1)/(m_d + 1),
               rho(Acl(theta)) <= 1 - 1e-6,

``S_i`` the sensitivity at the plant input (`bench.kernel.scoring.input_sensitivity`) and ``m_d`` the
target (seed: ``m_d = (2 + alpha)/(2 - alpha)``). The symmetric disk margin is
``alpha = 1/||S_i - I/2||_inf``, so the constraint is exactly ``alpha(theta) >= alpha_t``; for
several inputs it bounds the unstructured norm, which is a lower bound on the scorer's
all-channels-at-once margin (`bench.kernel.margins.multiloop_disk_margin`), so the scored target is
still met.

Algorithm (what was measured to work; see docs/baselines.md)
1. Starts: with a box (the seed's problems), ``n_screen`` draws uniform in the box with
   ``numpy.random.default_rng(seed)``, screened for nominal stability in one batched `PolicyOracle`
   call; the first ``n_starts`` stabilising draws (a random subset) are the starts. None
   stabilising is a `MethodError`. Without a box, ``n_starts`` tiny random policies made
   stabilising by discount annealing (`bench.toolkit.stabilise`, through the problem's own
   `bench.toolkit.environment.Environment`; ``n_screen`` is unused), the chains that reach
   discount 1 being the starts.
2. From each start, SLSQP (scipy) in box-normalised coordinates ``u = (theta - c)/w`` (Doyle's
   ``theta`` entries differ in scale by 200x; without a box ``c = 0``, ``w = 1``) on ``log(J/J_LQG)``
   with its exact gradient from the
   oracle. The H-infinity constraint is semi-infinite; it is imposed as
   ``1 - alpha_c |S_i(e^{j w_k}) - I/2| >= 0`` (largest singular value for several inputs) on a
   frequency set ``{w_k}``: a coarse grid (linear and logarithmic in ``w Ts`` on ``(0, pi]``)
   plus, after each SLSQP solve, the exact peak frequency of the result found by
   `bench.kernel.lti.hinf_norm`; SLSQP is re-run from the result until the exact margin meets the target
   (at most 30 rounds; `bench.toolkit.margin_search`), after phase 1, which raises the grid margin of a start below target
   (SLSQP in epigraph form, stopped once 5% above target). The round that meets the target is
   polished: SLSQP restarted from its own result (at most 5 times) while that lowers the cost, since
   a single solve can stop 4e-4 to 8e-4 above the optimum depending on rounding (Doyle at target
   1.0005, whose optimum is the LQG cost); with the restarts seeds 0-7 (one start each) end within
   2.6e-8 of it, seven of them within 4e-11.
   ``alpha_c = alpha_t (1 + 1e-6)`` so that SLSQP's own constraint tolerance cannot leave the exact
   margin below target. Constraint gradients are exact:
   ``dS = dUx X + Y dBd + Y dAcl X`` with ``X = (zI - Acl)^-1 Bd``, ``Y = Ux (zI - Acl)^-1``; the
   closed-loop matrices are at most quadratic in ``theta``, so their derivatives are taken as
   central differences, which are exact for quadratics. Stability: ``rho(Acl) <= 1 - 1e-6`` with
   the eigenvalue-perturbation gradient, and an unstable trial point gets a large objective so
   the line search backs off.
3. Every local solution is re-checked by the exact margin (`bench.kernel.margins.sensitivity_disk_margin`
   via the scorer's sensitivity); the cheapest one meeting ``alpha >= alpha_t`` is returned, after
   a final `bench.score` check (``m_d >= target (1 - 1e-9)``); if no start reaches the target the
   run fails with `MethodError` (a failed row, e.g. a target above the fixed-order optimum).

The result is a local optimum from finitely many starts: an upper bound on the fixed-order
frontier, not a certificate of it.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping

import numpy as np
import scipy.linalg

from bench.kernel import blas_threads
from bench.kernel.errors import MethodError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.margins import alpha_of, m_d_of, sensitivity_disk_margin
from bench.kernel.scoring import closed_loop, score
from bench.toolkit.environment import make_environment
from bench.toolkit.frequencies import frequency_grid
from bench.toolkit.margin_search import solve_start
from bench.toolkit.method import ModelBasedMethod, Series, Synthesis
from bench.toolkit.oracle import PolicyOracle
from bench.toolkit.parameters import Param
from bench.toolkit.policies import (
    KINDS,
    Parametrisation,
    policy_search_limit,
    search_box,
    search_form,
)
from bench.toolkit.stabilise import anneal, start_points
from bench.toolkit.targets import (
    RELATIVE_TARGETS,
    TARGET_PARAMETERS,
    disk_margin_target,
)


class _Loop:
    """Closed-loop quantities of one parametrised policy: cost, sensitivity peaks, their gradients."""

    def __init__(self, problem: Any, par: Parametrisation) -> None:
        self.problem, self.par = problem, par
        self.oracle = PolicyOracle(problem, par, jit=False)
        self.j_lqg = self.j_ref = lqg_solution(problem).cost
        self.radius = self.spectral_radius
        self.m = problem.n_inputs
        self._fit_polynomial()

    def _interconnect(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cl = closed_loop(self.problem, self.par.controller(theta, self.problem.Ts))
        return cl.Acl, cl.Bd_cl, cl.Ux

    def _fit_polynomial(self) -> None:
        """Coefficients of ``P(theta) = p0 + sum_i theta_i L_i + 1/2 sum_ij theta_i theta_j H_ij``.

        ``P = (Acl, Bd, Ux)`` of the scorer's interconnection is at most quadratic in ``theta`` for an
        affine parametrisation with ``DK = 0`` (``Acl`` contains ``BK D CK``); the coefficients come
        from interconnections at ``0``, ``+-e_i`` and ``e_i + e_j`` (exact for a quadratic) and are
        checked against a direct interconnection at a random ``theta``.
        """
        n = self.par.n_theta
        flat = lambda th: np.concatenate([a.ravel() for a in self._interconnect(th)])  # noqa: E731
        eye = np.eye(n)
        p0 = flat(np.zeros(n))
        plus = [flat(eye[i]) for i in range(n)]
        minus = [flat(-eye[i]) for i in range(n)]
        L = np.array([0.5 * (a - b) for a, b in zip(plus, minus)])
        H = np.zeros((n, n, p0.size))
        for i in range(n):
            H[i, i] = plus[i] + minus[i] - 2.0 * p0
            for j in range(i):
                H[i, j] = H[j, i] = flat(eye[i] + eye[j]) - p0 - L[i] - L[j] - 0.5 * (H[i, i] + H[j, j])
        # Only the BK D CK block is quadratic, so H is sparse (zero for strictly proper plants): keep its
        # nonzero (i, j) slices, both orders, for the products in `_flat` and `d_parts`.
        rows, cols = np.nonzero(np.any(H != 0.0, axis=2))
        self._p0, self._L, self._H_rows, self._H_cols, self._H_vals = p0, L, rows, cols, H[rows, cols]
        Acl, Bd, Ux = self._interconnect(np.zeros(n))
        self._shapes = (Acl.shape, Bd.shape, Ux.shape)
        probe = np.random.default_rng(0).standard_normal(n)
        ref = flat(probe)
        err = np.max(np.abs(self._flat(probe) - ref)) / max(1.0, np.max(np.abs(ref)))
        if err > 1e-9:
            raise MethodError(f"structured-frontier: the closed loop of {self.par.name} is not quadratic in theta "
                              f"(relative misfit {err:.2e})")

    def _flat(self, theta: np.ndarray) -> np.ndarray:
        quad = (theta[self._H_rows] * theta[self._H_cols]) @ self._H_vals
        return self._p0 + theta @ self._L + 0.5 * quad

    def _split(self, v: np.ndarray) -> tuple[np.ndarray, ...]:
        out, start = [], 0
        for shape in self._shapes:
            size = shape[0] * shape[1]
            out.append(v[..., start:start + size].reshape(v.shape[:-1] + shape))
            start += size
        return tuple(out)

    def parts(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Acl, Bd, Ux)`` of the scorer's interconnection (`bench.kernel.scoring.closed_loop`); ``S_i = Ux R Bd + I``."""
        return self._split(self._flat(np.asarray(theta, dtype=float)))  # type: ignore[return-value]

    def d_parts(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Derivatives of ``(Acl, Bd, Ux)`` along each ``theta_i`` (``L_i + sum_j H_ij theta_j``), stacked:
        arrays of shape ``(n_theta,) + shape``."""
        theta = np.asarray(theta, dtype=float)
        D = self._L.copy()
        np.add.at(D, self._H_rows, theta[self._H_cols, None] * self._H_vals)
        return self._split(D)  # type: ignore[return-value]

    def cost(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """``(J, dJ/dtheta)`` from the oracle (``inf`` and zeros when unstable)."""
        r = self.oracle(theta[None])
        return float(r.cost[0]), r.gradient[0]

    def sensitivity_peaks(self, theta: np.ndarray, freqs: np.ndarray,
                          grad: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """``sigma_max(S_i(e^{j w}) - I/2)`` on ``freqs`` (normalised ``w Ts``) and its ``theta``-gradient."""
        Acl, Bd, Ux = self.parts(theta)
        N, m = Acl.shape[0], self.m
        z = np.exp(1j * freqs)
        lhs = z[:, None, None] * np.eye(N)[None] - Acl[None]
        X = np.linalg.solve(lhs, np.broadcast_to(Bd.astype(complex), (z.size, N, m)))
        M = Ux @ X + 0.5 * np.eye(m)                       # S - I/2 = Ux X + I - I/2
        if m == 1:  # the SVD of a scalar: u = M/|M|, v = 1
            sig = np.abs(M[:, 0, 0])
            u, v = (M[:, 0, 0] / np.maximum(sig, 1e-300))[:, None], np.ones((z.size, 1))
        else:
            U, s, Vh = np.linalg.svd(M)
            sig, u, v = s[:, 0], U[:, :, 0], np.conj(Vh[:, 0, :])
        if not grad:
            return sig, None
        Yt = np.linalg.solve(np.swapaxes(lhs, 1, 2), np.broadcast_to(Ux.T.astype(complex), (z.size, N, m)))
        Y = np.swapaxes(Yt, 1, 2)                           # Ux (zI - Acl)^-1
        dA, dB, dU = self.d_parts(theta)
        P, F = self.par.n_theta, z.size
        # d sigma_max = Re(u' dM v) for a simple largest singular value, with dM_i = dU_i X + Y dB_i + Y dA_i X:
        # Re(u' dU_i x + y dB_i v + y dA_i x) with x = X v and y = u' Y (adjoint form): for all parameters
        # and frequencies, three real products of outer products with the stacked derivatives.
        x = np.einsum("fnb,fb->fn", X, v)
        y = np.einsum("fa,fan->fn", np.conj(u), Y)
        outer = lambda a, b: (a[:, :, None] * b[:, None, :]).reshape(F, -1).real  # noqa: E731
        g = (outer(np.conj(u), x) @ dU.reshape(P, -1).T + outer(y, v) @ dB.reshape(P, -1).T
             + outer(y, x) @ dA.reshape(P, -1).T)
        return sig, g

    def spectral_radius(self, theta: np.ndarray, grad: bool = True) -> tuple[float, np.ndarray]:
        """``rho(Acl)`` and its gradient ``Re(conj(l) y' dAcl x)/(|l| y' x)`` (simple eigenvalue)."""
        Acl, _, _ = self.parts(theta)
        if not grad:
            return float(np.max(np.abs(np.linalg.eigvals(Acl)))), np.zeros(self.par.n_theta)
        lam, vl, vr = scipy.linalg.eig(Acl, left=True, right=True)
        k = int(np.argmax(np.abs(lam)))
        lk, x, y = lam[k], vr[:, k], vl[:, k]
        rho = float(abs(lk))
        den = np.conj(y) @ x
        g = np.zeros(self.par.n_theta)
        if rho > 0 and abs(den) > 1e-14:
            dA = self.d_parts(theta)[0]
            dl = np.einsum("a,pab,b->p", np.conj(y), dA, x) / den
            g = np.real(np.conj(lk) * dl) / rho
        return rho, g

    def exact_alpha(self, theta: np.ndarray) -> tuple[float, float]:
        """Exact disk size ``1/||S_i - I/2||_inf`` (0 if unstable) and the peak's normalised frequency."""

        Acl, Bd, Ux = self.parts(theta)
        if np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
            return 0.0, math.nan
        dm = sensitivity_disk_margin(Acl, Bd, Ux, np.eye(self.m), self.problem.Ts)
        return float(dm.alpha), float(dm.frequency) * self.problem.Ts


class StructuredFrontier(ModelBasedMethod):
    """Fixed-order policy of least exact LQG cost with disk margin >= target (multi-start SLSQP)."""

    name: ClassVar[str] = "structured-frontier"
    series: ClassVar[Series] = Series()
    summary: ClassVar[str] = "rl-search's fixed-order policy form: min exact LQG cost s.t. disk margin >= m_d (SLSQP)"
    parameters: ClassVar[Mapping[str, Param]] = {
        **TARGET_PARAMETERS,
        "n_starts": Param(4, "SLSQP starts (the first stabilising draws)", low=1),
        "n_screen": Param(10000, "policies drawn uniformly in the box and screened for stability", low=1),
        "order": Param(0, "controller order (0: full order n if n <= 10, else 4)", low=0),
        "parametrisation": Param("auto", "form (auto by size)",
                                 choices=("auto",) + KINDS),
        "box_low": Param((), "lower corner of the search box (empty: discount annealing)"),
        "box_high": Param((), "upper corner of the search box (empty: discount annealing)"),
        "maxiter": Param(200, "SLSQP iterations per solve", low=1),
        "n_freq": Param(128, "frequencies of the coarse constraint grid on (0, pi]", low=1),
    }
    grid: ClassVar[Mapping[str, Any]] = {"m_d_factor": RELATIVE_TARGETS}
    stochastic: ClassVar[bool] = True

    def supports(self, spec: Any) -> str | None:
        return policy_search_limit(spec.n_states)

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        target = disk_margin_target(problem, params["m_d"], params["m_d_factor"])
        alpha_t = alpha_of(target)
        m, p = problem.n_inputs, problem.n_outputs
        par = search_form(params["parametrisation"], params["order"], m, p, problem.n_states)
        box = search_box(params["box_low"], params["box_high"], par)
        n_starts, n_screen, maxiter, n_freq = (params[k] for k in ("n_starts", "n_screen", "maxiter", "n_freq"))
        loop = _Loop(problem, par)
        rng = np.random.default_rng(seed)
        if box is not None:
            low, high = box
            draws = rng.uniform(low, high, size=(n_screen, par.n_theta))
            stable = draws[loop.oracle(draws, gradient=False).stable]
            if stable.shape[0] == 0:
                raise MethodError(f"structured-frontier: none of the {n_screen} policies drawn in the box "
                                  f"{low.tolist()}..{high.tolist()} stabilises the plant; raise n_screen or change "
                                  f"the box")
            centre = 0.5 * (low + high)
            width = np.where(high > low, 0.5 * (high - low), 1.0)
        else:
            annealed = anneal(make_environment(problem), par, start_points(rng, n_starts, par.n_theta, 1e-3))
            stable = annealed.theta[annealed.reached]
            centre, width = np.zeros(par.n_theta), np.ones(par.n_theta)
        starts = stable[:n_starts]
        grid = frequency_grid(n_freq)
        with blas_threads.limited(1):  # every matrix here is small: one BLAS thread is 10x faster on 2 cores
            results = [solve_start(loop, th, centre, width, alpha_t, grid, maxiter) for th in starts]
        feasible = [r for r in results if r["feasible"]]
        if not feasible:
            best_alpha = max(r["alpha"] for r in results)
            raise MethodError(f"structured-frontier: no start reached m_d >= {target} with {par.name} "
                              f"(best exact m_d {m_d_of(best_alpha):.6g} over {len(results)} starts); the target "
                              f"may exceed what this policy order achieves")
        best = min(feasible, key=lambda r: r["J"])
        K = par.controller(best["theta"], problem.Ts)
        s = score(problem, K)
        if not (s.stable and s.m_d >= target * (1.0 - 1e-9)):
            raise MethodError(f"structured-frontier: the scorer finds m_d = {s.m_d:.9g} < target {target} for the "
                              f"best local solution (stable={s.stable})")
        return Synthesis(
            controller=K,
            iterations=sum(r["iterations"] for r in results),
            evaluations=None,
            converged=best["success"],
            solver_status=f"SLSQP: {best['status']}",
            info={"theta": best["theta"].tolist(), "parametrisation": par.name, "starts_tried": len(results),
                  "stabilising_draws": int(stable.shape[0]), "n_screen": n_screen,
                  "feasible_starts": len(feasible), "cost": best["J"], "cost_ratio": best["J"] / loop.j_lqg,
                  "m_d": m_d_of(best["alpha"]), "alpha_target": alpha_t, "rounds": best["rounds"],
                  "slsqp_status": best["status"],
                  "start_costs": [r["J"] if r["feasible"] else None for r in results]},
        )


ENTRY = StructuredFrontier
