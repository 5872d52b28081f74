"""The optimal LQG controller of a problem (seed Section II-A): two DAREs, delayed (predictor) form.

The LQR gain ``F = (B' Pc B + R)^-1 (B' Pc A + N')`` from DARE(A, B, Q, R, N) and the Kalman
predictor gain ``H = (A Pe C' + Bw S)(C Pe C' + V)^-1`` from DARE(A', C', Bw W Bw', V, Bw S) (the
one-step predictor for noises correlated by ``S = E[w v']``); the controller is
``xh+ = A xh + B u + H (y - C xh - D u)``, ``u = -F xh``, i.e. ``A_K = A - B F - H C``, ``B_K = H``,
``C_K = -F`` (the seed writes ``K`` and ``L`` for ``F`` and ``H``; docs/conventions.md). Computed with python-control's ``dare``
(`bench.kernel.riccati`; its ``dlqe`` has no cross covariance). The result is cached per problem because every
score's ``cost_ratio`` needs the optimal cost.

A feedthrough ``y = C x + D u + v`` changes neither gain nor cost: the controller knows ``u``, so it
reads ``y - D u = C x + v``, the measurement of the strictly proper plant, and the closed loop is
the same. The controller that reads ``y`` itself is the strictly proper design shifted by
`Controller.reading_measurement_with_feedthrough` (``A_K = A - B F - H C + H D F``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.riccati import stabilising_dare


@dataclass(frozen=True)
class LqgSolution:
    """Gains and Riccati solutions of the optimal LQG design.

    Attributes
    ----------
    F : numpy.ndarray
        LQR state-feedback gain (m, n): ``u = -F xh``.
    H : numpy.ndarray
        Kalman predictor gain (n, p): ``xh+ = A xh + B u + H (y - C xh - D u)``.
    Pc, Pe : numpy.ndarray
        Stabilising solutions of the control and the estimation DARE.
    controller : Controller
        The optimal delayed-form controller ``(A - B F - H C, H, -F)`` (shifted for a feedthrough ``D``).
    cost : float
        The optimal cost ``J_LQG``.
    """

    F: np.ndarray
    H: np.ndarray
    Pc: np.ndarray
    Pe: np.ndarray
    controller: Controller
    cost: float


def lqg_solution(problem: "Problem") -> LqgSolution:  # noqa: F821
    """Optimal delayed-form LQG controller of ``problem`` and its exact cost.

    The cost is the closed form ``J_LQG = tr(Q Pe) + tr(Pc H (C Pe C' + V) H')``: the estimation error
    is orthogonal to the estimate in the predictor form (so neither ``N`` nor ``S`` adds a term),
    and ``Pc`` solves ``Pc = (A-BF)' Pc (A-BF) + Q - NF - F'N' + F'RF``. The test suite checks it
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
    # python-control's dare with method="scipy" (bench.kernel.riccati): the same Riccati solver whether
    # or not the optional slycot is installed, so results (and borderline SDP cells built on them) do
    # not depend on it.
    A, B, C, Bw = problem.A, problem.B, problem.C, problem.Bw
    Pc, F = stabilising_dare(A, B, problem.Q, problem.R, problem.N)
    Wx = Bw @ problem.W @ Bw.T
    Pe, G = stabilising_dare(A.T, C.T, 0.5 * (Wx + Wx.T), problem.V, Bw @ problem.S)
    H = G.T
    ctrl = Controller(AK=A - B @ F - H @ C, BK=H, CK=-F, dt=problem.Ts).reading_measurement_with_feedthrough(problem.D)
    innov = C @ Pe @ C.T + problem.V
    cost = float(np.trace(problem.Q @ Pe) + np.trace(Pc @ H @ innov @ H.T))
    return LqgSolution(F=F, H=H, Pc=np.asarray(Pc), Pe=np.asarray(Pe), controller=ctrl, cost=cost)
