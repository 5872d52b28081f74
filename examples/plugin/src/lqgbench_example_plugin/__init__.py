"""Example lqgbench plugin: one method and one problem, registered through entry points.

``lqr-observer``: the LQR state-feedback gain with an observer whose poles are the LQR
closed-loop poles scaled by ``speed`` (smaller = faster observer), in the same delayed
(predictor) form as LQG: ``xh+ = (A - B K - L C) xh + L y``, ``u = -K xh``.
``first-order``: ``xdot = x + u + w``, ``y = x + v``, sampled with a zero-order hold at 0.1 s.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping

import control
import numpy as np

from bench import Controller
from bench.toolkit.method import ModelBasedMethod, Synthesis
from bench.toolkit.parameters import Param
from problems import ContinuousOrigin, Problem


class LqrObserver(ModelBasedMethod):
    """LQR gain plus a pole-placed predictor observer."""

    name: ClassVar[str] = "lqr-observer"
    summary: ClassVar[str] = "LQR gain + observer at speed x the LQR poles (example plugin)"
    parameters: ClassVar[Mapping[str, Param]] = {
        "speed": Param(0.5, "observer poles / LQR poles (smaller: faster observer)",
                       low=0.0, low_open=True, high=1.0),
    }
    grid: ClassVar[Mapping[str, Any]] = {"speed": [0.25, 0.5, 0.75]}
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem: Problem, params: Mapping[str, Any], seed: int) -> Synthesis:
        A, B, C = problem.A, problem.B, problem.C
        K, _, _ = control.dlqr(A, B, problem.Q, problem.R)
        poles = float(params["speed"]) * np.linalg.eigvals(A - B @ K)
        L = control.place(A.T, C.T, poles).T  # observer gain by duality
        ctrl = Controller(AK=A - B @ K - L @ C, BK=L, CK=-K, dt=problem.Ts)
        return Synthesis(controller=ctrl, iterations=1, solver_status="closed-form (DARE and pole placement)",
                         info={"observer_poles": [[p.real, p.imag] for p in poles]})


def first_order() -> Problem:
    """A first-order unstable plant (continuous pole at +1 rad/s)."""
    return Problem.from_continuous(
        name="first-order",
        origin=ContinuousOrigin(A=[[1.0]], B=[[1.0]], Bw=[[1.0]], C=[[1.0]], method="zoh",
                                note="xdot = x + u + w, y = x + v"),
        Ts=0.1, Q=[[1.0]], R=[[1.0]], W=[[1.0]], V=[[0.1]],
        title="First-order unstable plant (example plugin)",
        citation="lqgbench example plugin (examples/plugin)",
        notes="A minimal plugin problem; no published reference values.",
    )
