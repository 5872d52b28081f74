"""H-infinity LMI: full-order discrete output-feedback H-infinity synthesis trading LQG performance for disk margin.

The generalised plant (`bench.toolkit.generalized_plant.tradeoff_plant`) stacks the LQG channels
(unit noises through ``Bw W^(1/2)`` and ``V^(1/2)`` in; ``Q^(1/2) x`` and ``R^(1/2) u`` out) with
the disk-margin channel ``d -> e = S_i - I/2`` at the plant input. The parameter ``weight``
multiplies the noise inputs by ``weight`` and the LQG outputs by ``weight / sqrt(J_LQG)``, so the
closed loop is ``[[weight^2 T_zw / sqrt(J_LQG), weight T_zd / sqrt(J_LQG)], [weight T_ew, S_i - I/2]]``:
small weights favour the disk margin, large ones the (H-infinity) LQG channels. ``gamma`` is
minimised by the SDP itself (`bench.toolkit.lmi.min_gamma`: change of variables of Scherer, Gahinet &
Chilali 1997, solved by cvxpy with Clarabel), and the controller is reconstructed from a
feasibility solve at ``1.002 gamma_opt``, all in LQG-balanced state coordinates
(`bench.toolkit.generalized_plant.lqg_balancing`; without them plants with modes near the unit circle fail). ``form="delayed"`` (default) fixes ``DK = 0``, the
benchmark's delayed convention (the LMI stays linear since ``Dhat = DK``); ``"current"`` frees DK.
The design is `bench.toolkit.hinf.hinf_synthesis` (the public ``bench.hinf_synthesis``): a plant
feedthrough ``D`` is loop-shifted (the controller reads ``y``), and the result is accepted when its
closed loop is stable with exact norm at most ``gamma_reconstruction (1 + 1e-6)``, whatever the
solver's status (an ``optimal_inaccurate`` solve that passes reads ``"..., verified"``); otherwise the
cell fails with the numbers.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping

from bench.kernel.lqg_solution import lqg_solution
from bench.toolkit import lmi
from bench.toolkit.generalized_plant import lqg_balancing, tradeoff_plant
from bench.toolkit.hinf import hinf_synthesis
from bench.toolkit.method import ModelBasedMethod, Series, Synthesis
from bench.toolkit.parameters import Param


class HinfLmi(ModelBasedMethod):
    """Weighted H-infinity synthesis by LMIs (full order)."""

    name: ClassVar[str] = "hinf-lmi"
    series: ClassVar[Series] = Series(split_by=("form",))
    summary: ClassVar[str] = "full-order H-infinity LMI on LQG channels + plant-input disk channel (cvxpy/Clarabel)"
    parameters: ClassVar[Mapping[str, Param]] = {
        "weight": Param(1.0, "LQG channels vs disk-margin channel (small: margin)",
                        low=0.0, low_open=True),
        "form": Param("delayed", "controller form: delayed (DK = 0) or current (DK free)", choices=lmi.FORMS),
    }
    grid: ClassVar[Mapping[str, Any]] = {"weight": (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)}
    stochastic: ClassVar[bool] = False

    def supports(self, spec: Any) -> str | None:
        return lmi.order_limit_reason(spec.n_states)

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        weight = params["weight"]
        P = tradeoff_plant(problem, weight, lqg_solution(problem).cost).transformed(lqg_balancing(problem))
        # Certified by the closed loop (stable, exact norm <= gamma_used (1 + tol)), else MethodError.
        sol = hinf_synthesis(P, str(params["form"]), balance=False)  # P is LQG-balanced already
        return Synthesis(controller=sol.controller, iterations=sol.iterations, converged=sol.converged,
                         solver_status=sol.solver_status,
                         info={"gamma": sol.gamma, "gamma_reconstruction": sol.gamma_used, "form": params["form"],
                               "verified_norm": sol.verified_norm})


ENTRY = HinfLmi
