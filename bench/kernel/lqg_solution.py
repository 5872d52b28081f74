"""The optimal LQG controller of a problem (seed Section II-A): two DAREs, delayed (predictor) form.

``K = (B' Pc B + R)^-1 B' Pc A`` from DARE(A, B, Q, R) and ``L = A Pe C' (C Pe C' + V)^-1``
from DARE(A', C', Bw W Bw', V); the controller is ``xh+ = A xh + B u + L (y - C xh)``,
``u = -K xh``. Computed with python-control's ``dlqr`` and ``dlqe``. The result is cached per
problem because every score's ``cost_ratio`` needs the optimal cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.kernel.controller import Controller


@dataclass(frozen=True)
class LqgSolution:
    """Gains and Riccati solutions of the optimal LQG design."""

    K: np.ndarray
    L: np.ndarray
    Pc: np.ndarray
    Pe: np.ndarray
    controller: Controller
    cost: float


def lqg_solution(problem: "Problem") -> LqgSolution:  # noqa: F821
    """Optimal delayed-form LQG controller of ``problem`` and its exact cost.

    The cost is the closed form ``J = tr(Q Pe) + tr(Pc L (C Pe C' + V) L')`` (the estimation
    error and the estimate are orthogonal in the predictor form), which the test suite checks
    against the Lyapunov-based scorer and a Monte Carlo simulation.
    """
    key = problem.fingerprint()
    if key not in _CACHE:
        if len(_CACHE) > 64:
            _CACHE.clear()
        _CACHE[key] = _solve(problem)
    return _CACHE[key]


_CACHE: dict[bytes, LqgSolution] = {}


def _solve(problem: "Problem") -> LqgSolution:  # noqa: F821
    import control

    if np.any(problem.D):
        raise NotImplementedError("D: the LQG method supports strictly proper plants (D = 0) only")
    # method="scipy": the same Riccati solver whether or not the optional slycot is installed, so
    # results (and borderline SDP cells built on them) do not depend on it.
    K, Pc, _ = control.dlqr(problem.A, problem.B, problem.Q, problem.R, method="scipy")
    L, Pe, _ = control.dlqe(problem.A, problem.Bw, problem.C, problem.W, problem.V, method="scipy")
    K, L = np.asarray(K), np.asarray(L)
    A, B, C = problem.A, problem.B, problem.C
    ctrl = Controller(AK=A - B @ K - L @ C, BK=L, CK=-K, dt=problem.Ts)
    innov = C @ Pe @ C.T + problem.V
    cost = float(np.trace(problem.Q @ Pe) + np.trace(Pc @ L @ innov @ L.T))
    return LqgSolution(K=K, L=L, Pc=np.asarray(Pc), Pe=np.asarray(Pe), controller=ctrl, cost=cost)
