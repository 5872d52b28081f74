"""LQG: the optimal model-based controller (seed Section II-A), the benchmark's cost reference.

Two discrete algebraic Riccati equations give the LQR gain ``F`` and the Kalman predictor gain
``H``; the controller is the delayed form ``xh+ = (A - B F - H C) xh + H y``, ``u = -F xh``
(the seed's ``K`` and ``L``; docs/conventions.md).
The numbers come from `bench.kernel.lqg_solution.lqg_solution` (python-control's ``dlqr`` / ``dlqe``), the same
solution the scorer uses for ``cost_ratio``.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping

from bench.kernel.lqg_solution import lqg_solution
from bench.toolkit.method import ModelBasedMethod, Series, Synthesis


class Lqg(ModelBasedMethod):
    """Optimal delayed-form LQG controller (no parameters)."""

    name: ClassVar[str] = "lqg"
    series: ClassVar[Series] = Series(reference=True)
    summary: ClassVar[str] = "optimal LQG: LQR gain + predictor Kalman filter (two DAREs)"
    parameters: ClassVar[Mapping[str, Any]] = {}
    grid: ClassVar[Mapping[str, Any]] = {}
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        sol = lqg_solution(problem)
        return Synthesis(controller=sol.controller, iterations=1, converged=None, solver_status="closed-form",
                         info={"F": sol.F.tolist(), "H": sol.H.tolist()})


ENTRY = Lqg
