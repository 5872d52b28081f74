"""Least cost of a fixed-order policy subject to a disk-margin target: the local search behind the frontier methods.

The problem, for a policy ``theta`` of a form of `bench.toolkit.policies`:

    minimise   J(theta)
    subject to ||S_i(theta) - I/2||_inf <= 1/alpha_t   (disk gain margin m_d >= target; `bench.kernel.margins`)
               and a stable closed loop,

``S_i`` the input sensitivity. The semi-infinite constraint is imposed on a frequency set: a coarse
grid (`bench.toolkit.frequencies`) plus the peak frequency of each solution, re-solved with SLSQP
(scipy) until the loop's own peak meets the target; a start below target first raises its grid
margin (phase 1, epigraph form). `solve_start` runs this from one start; see
``methods/structured_frontier.py`` for the measured behaviour.

What the search needs of the loop is a `MarginLoop`: the cost and its gradient, the largest
singular value of ``S_i - I/2`` on a frequency set and its gradient, and the exact peak. The
model-based ``structured-frontier`` computes them from the plant and also supplies the closed
loop's spectral radius (``radius``), imposed as ``rho <= 1 - 1e-6``; the model-free ``rl-robust``
gets them from its environment (`bench.toolkit.environment.Environment.input_sensitivity`,
``sensitivity_peak``, or probe experiments), and sees instability only as a non-finite peak, so
its ``radius`` is None and an unstable trial point violates every sensitivity constraint.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Protocol

import numpy as np
import scipy.optimize

from bench.toolkit.frequencies import add_peaks


class MarginLoop(Protocol):
    """What `solve_start` needs of a parametrised closed loop (module docstring).

    Attributes
    ----------
    j_ref : float
        A cost scale: the objective is ``log(J / j_ref)``.
    radius : callable or None
        ``radius(theta, grad) -> (rho, d rho / d theta)``, the closed loop's spectral radius, or None
        when only stability is known (then a non-finite peak means unstable).
    """

    j_ref: float
    radius: Callable[[np.ndarray, bool], tuple[float, np.ndarray]] | None

    def cost(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """``(J, dJ/dtheta)``; ``inf`` when unstable."""
        ...

    def sensitivity_peaks(self, theta: np.ndarray, freqs: np.ndarray,
                          grad: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """``sigma_max(S_i(e^{j w}) - I/2)`` on ``freqs`` (radians per sample) and its gradient (F, n_theta)."""
        ...

    def exact_alpha(self, theta: np.ndarray) -> tuple[float, float]:
        """``1 / ||S_i - I/2||_inf`` (0 if unstable) and the peak's frequency (radians per sample)."""
        ...


def _radius(loop: MarginLoop, theta: np.ndarray, sig: np.ndarray) -> float:
    """The spectral radius where the loop has one; else 0 for finite peaks and ``inf`` for an unstable loop."""
    if loop.radius is not None:
        return loop.radius(theta, False)[0]
    return 0.0 if np.all(np.isfinite(sig)) else math.inf


# Tightening of the constraint relative to the target (absorbs SLSQP's feasibility tolerance).
_TIGHTEN = 1e-6
# Largest extra tightening (relative, in alpha) used when a solve ends just below target.
_TIGHTEN_MAX = 1e-4
# Phase 1 stops once the grid margin exceeds the target by this factor (room for phase 2).
_PHASE1_SLACK = 1.05
# Spectral-radius bound imposed on every iterate.
_RHO_MAX = 1.0 - 1e-6
# Most SLSQP re-solves per start after adding the exact peak frequency.
_ROUNDS = 30
# Objective returned at an unstable trial point (log J/j_ref is O(1) to O(30) where stable).
_UNSTABLE_F = 1e3
# Most SLSQP restarts from the solution that first meets the target (`_polished`).
_RESTARTS = 5
# A restart is kept only if it lowers the objective (log J) by more than this.
_RESTART_GAIN = 1e-12


def _sensitivity_constraints(loop: MarginLoop, to_theta: Any, width: np.ndarray, freqs: np.ndarray,
                             scale: float) -> dict[str, Any]:
    """SLSQP constraint ``1 - scale sigma_k >= 0`` on ``freqs``, in ``u`` coordinates.

    Where the loop has a spectral radius, ``rho <= _RHO_MAX`` is imposed as one more row.

    At an unstable point the frequency response is not the sensitivity, so every sensitivity
    constraint is reported violated (value <= -1), which makes SLSQP's line search back off.
    """
    def fun(u: np.ndarray) -> np.ndarray:
        th = to_theta(u)
        sig, _ = loop.sensitivity_peaks(th, freqs, grad=False)
        rho = _radius(loop, th, sig)
        c = 1.0 - scale * sig
        if rho >= 1.0:
            c = np.full(sig.shape, -1.0) if loop.radius is None else np.minimum(c, -1.0)
        return np.concatenate([c, [_RHO_MAX - rho]]) if loop.radius is not None else c

    def jac(u: np.ndarray) -> np.ndarray:
        th = to_theta(u)
        _, g = loop.sensitivity_peaks(th, freqs)
        if loop.radius is None:
            return np.nan_to_num(-scale * g) * width[None]
        _, gr = loop.radius(th, True)
        return np.vstack([-scale * g, -gr[None]]) * width[None]

    return {"type": "ineq", "fun": fun, "jac": jac}


def _raise_margin(loop: MarginLoop, u0: np.ndarray, to_theta: Any, width: np.ndarray, freqs: np.ndarray,
                  alpha_goal: float, maxiter: int) -> tuple[np.ndarray, int]:
    """Phase 1 for a start below target: maximise the grid margin until it exceeds ``alpha_goal``.

    Epigraph form over ``(u, s)``: minimise ``s`` subject to ``s - log sigma_k(u) >= 0`` on ``freqs``
    and the spectral-radius bound; stopped (callback) as soon as ``max_k sigma_k <= 1/alpha_goal``.
    """
    n = u0.size

    def fun(v: np.ndarray) -> np.ndarray:
        th = to_theta(v[:n])
        sig, _ = loop.sensitivity_peaks(th, freqs, grad=False)
        rho = _radius(loop, th, sig)
        if rho >= 1.0 and loop.radius is None:
            return np.full(sig.shape, -1.0)
        c = v[n] - np.log(sig)
        if rho >= 1.0:
            c = np.minimum(c, -1.0)
        return np.concatenate([c, [_RHO_MAX - rho]]) if loop.radius is not None else c

    def jac(v: np.ndarray) -> np.ndarray:
        th = to_theta(v[:n])
        sig, g = loop.sensitivity_peaks(th, freqs)
        top = np.hstack([np.nan_to_num(-(g / sig[:, None])) * width[None], np.ones((sig.size, 1))])
        if loop.radius is None:
            return top
        _, gr = loop.radius(th, True)
        return np.vstack([top, np.append(-gr * width, 0.0)[None]])

    sig0, _ = loop.sensitivity_peaks(to_theta(u0), freqs, grad=False)
    best = [float(np.max(sig0)), u0.copy()]  # lowest grid peak among stable iterates

    def stop(v: np.ndarray) -> None:
        th = to_theta(v[:n])
        sig = loop.sensitivity_peaks(th, freqs, grad=False)[0]
        if _radius(loop, th, sig) < _RHO_MAX:
            peak = float(np.max(sig))
            if peak < best[0]:
                best[:] = [peak, v[:n].copy()]
            if peak * alpha_goal <= 1.0:
                raise StopIteration

    v0 = np.append(u0, np.log(best[0]))
    res = scipy.optimize.minimize(lambda v: (v[n], np.eye(n + 1)[n]), v0, jac=True, method="SLSQP",
                                  constraints=[{"type": "ineq", "fun": fun, "jac": jac}], callback=stop,
                                  options={"maxiter": maxiter, "ftol": 1e-10})
    return best[1], int(res.nit)


def _slsqp(objective: Callable[[np.ndarray], tuple[float, np.ndarray]], u0: np.ndarray, con: dict[str, Any],
           maxiter: int) -> Any:
    """One SLSQP solve of the current round from ``u0``."""
    return scipy.optimize.minimize(objective, u0, jac=True, method="SLSQP", constraints=[con],
                                   options={"maxiter": maxiter, "ftol": 1e-10})


def _polished(objective: Callable[[np.ndarray], tuple[float, np.ndarray]], res: Any, con: dict[str, Any],
              maxiter: int) -> tuple[Any, int]:
    """SLSQP restarted from its own result ``res`` while that lowers the objective.

    SLSQP's quasi-Newton model of the Lagrangian can stall short of the local optimum: it stops at
    its iteration limit, or reports convergence with the cost 4e-4 to 8e-4 above the optimum (Doyle's
    example at target 1.0005, whose optimum is the LQG cost), and where it stops depends on rounding,
    so on the BLAS thread count. A restart begins from a fresh model at the same point; it is kept
    only if it lowers ``log J`` by more than `_RESTART_GAIN` without violating the constraints more
    than the result it replaces. On Doyle's example at target 1.0005 seeds 0-7 (one start each) end
    within 2.6e-8 of the LQG cost, seven of them within 4e-11. Returns the kept result and the
    iterations of the restarts.
    """
    def violation(u: np.ndarray) -> float:
        return float(max(0.0, -np.min(con["fun"](u))))

    iterations = 0
    for _ in range(_RESTARTS):
        again = _slsqp(objective, res.x, con, maxiter)
        iterations += int(again.nit)
        if not (again.fun < res.fun - _RESTART_GAIN and violation(again.x) <= violation(res.x)):
            break
        res = again
    return res, iterations


def solve_start(loop: MarginLoop, theta0: np.ndarray, centre: np.ndarray, width: np.ndarray, alpha_t: float,
                 grid: np.ndarray, maxiter: int) -> dict[str, Any]:
    """Phase 1 (if needed), then SLSQP with frequency-set refinement; the local result and its exact margin."""
    tighten = _TIGHTEN
    freqs = grid.copy()
    to_theta = lambda u: centre + width * u  # noqa: E731
    cache: dict[bytes, tuple[float, np.ndarray]] = {}

    def objective(u: np.ndarray) -> tuple[float, np.ndarray]:
        key = u.tobytes()
        if key not in cache:
            J, g = loop.cost(to_theta(u))
            if not math.isfinite(J):
                cache[key] = (_UNSTABLE_F, np.zeros_like(u))
            else:
                cache[key] = (math.log(J / loop.j_ref), g * width / J)
        return cache[key]

    u = (theta0 - centre) / width
    iterations = 0
    sig0, _ = loop.sensitivity_peaks(theta0, freqs, grad=False)
    phase1 = bool(np.max(sig0) * alpha_t > 1.0)
    if phase1:
        u, it = _raise_margin(loop, u, to_theta, width, freqs, alpha_t * _PHASE1_SLACK, maxiter)
        iterations += it
    best: dict[str, Any] = {}

    def record(u: np.ndarray) -> tuple[float, float]:
        """Exact margin at ``u``; keep ``u`` if it meets the target and is the cheapest so far."""
        theta = to_theta(u)
        alpha, w_peak = loop.exact_alpha(theta)
        if alpha >= alpha_t:
            J, _ = loop.cost(theta)
            if math.isfinite(J) and J < best.get("J", math.inf):
                best.update(theta=theta, J=J, alpha=alpha)
        return alpha, w_peak

    status, success, rounds = "", False, 0
    alpha, w_peak = 0.0, math.nan
    if phase1:
        # Phase 1 may stop below target (its iteration limit, or a stalled line search on a badly
        # scaled form: two-mass-spring's companion-4); the rounds below still start from its result.
        record(u)
    for rounds in range(1, _ROUNDS + 1):
        con = _sensitivity_constraints(loop, to_theta, width, freqs, alpha_t * (1.0 + tighten))
        res = _slsqp(objective, u, con, maxiter)
        iterations += int(res.nit)
        status, success = str(res.message), bool(res.success)
        u = res.x
        alpha, w_peak = record(u)
        if alpha >= alpha_t:
            # The target is met: polish this round's solution (record keeps it only if it still meets it).
            res, nit = _polished(objective, res, con, maxiter)
            iterations += nit
            if res.x is not u:
                status, success = str(res.message), bool(res.success)
                record(res.x)
            break
        if not math.isfinite(w_peak):
            break
        deficit = 1.0 - alpha / alpha_t
        if deficit < _TIGHTEN_MAX:
            # Nearly feasible (a peak between imposed frequencies, or SLSQP's own tolerance):
            # tighten by twice the shortfall as well as adding the peak.
            tighten = max(tighten, min(_TIGHTEN_MAX, 2.0 * deficit))
        freqs = add_peaks(freqs, w_peak)
    if best:
        return {**best, "feasible": True, "iterations": iterations, "rounds": rounds, "status": status,
                "success": success, "n_freqs": int(freqs.size), "phase1": phase1}
    theta = to_theta(u)
    J, _ = loop.cost(theta)
    return {"theta": theta, "J": J, "alpha": alpha, "feasible": False, "iterations": iterations,
            "rounds": rounds, "status": status, "success": success, "n_freqs": int(freqs.size),
            "phase1": phase1}
