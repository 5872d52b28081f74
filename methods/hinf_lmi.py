"""H-infinity synthesis: full-order discrete output-feedback H-infinity design trading LQG performance for disk margin.

The generalised plant (`bench.toolkit.generalized_plant.tradeoff_plant`) stacks the LQG channels
(unit noises through ``Bw W^(1/2)`` and ``V^(1/2)`` in; ``Q^(1/2) x`` and ``R^(1/2) u`` out) with
the disk-margin channel ``d -> e = S_i - I/2`` at the plant input. The parameter ``weight``
multiplies the noise inputs by ``weight`` and the LQG outputs by ``weight / sqrt(J_LQG)``, so the
closed loop is ``[[weight^2 T_zw / sqrt(J_LQG), weight T_zd / sqrt(J_LQG)], [weight T_ew, S_i - I/2]]``:
small weights favour the disk margin, large ones the (H-infinity) LQG channels.

The design is `bench.toolkit.hinf.hinf_synthesis` (the public ``bench.hinf_synthesis``). ``solver="auto"`` (default) takes the
Riccati route (bilinear map, slycot ``sb10fd`` in a gamma bisection; any plant order) and, up to order
`bench.toolkit.lmi.MAX_PLANT_ORDER`, the LMI route beside it (Scherer, Gahinet & Chilali 1997, cvxpy with
Clarabel; gamma minimised by the SDP and the controller reconstructed at ``1.002 gamma_opt``), keeping the
design with the smaller certified norm; ``"riccati"`` and ``"lmi"`` take one route. ``form="delayed"``
(default) fixes ``DK = 0``, the benchmark's delayed convention; ``"current"`` frees DK. Every design is
accepted on its closed loop (stable, exact norm), whatever a solver's status said: ``info["gamma"]`` is
that certified norm, ``info["routes"]`` what each route gave. A failed cell says ``solver failed`` (with
each route's statuses) or ``cannot`` (a route that does not apply at this size).
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping

from bench.kernel.lqg_solution import lqg_solution
from bench.toolkit import hinf_riccati, lmi
from bench.toolkit.generalized_plant import tradeoff_plant
from bench.toolkit.hinf import SOLVERS, hinf_synthesis
from bench.toolkit.method import ModelBasedMethod, Series, Synthesis
from bench.toolkit.parameters import Param


class HinfLmi(ModelBasedMethod):
    """Weighted H-infinity synthesis (full order), by the Riccati route and the LMI."""

    name: ClassVar[str] = "hinf-lmi"
    series: ClassVar[Series] = Series(split_by=("form",))
    summary: ClassVar[str] = ("full-order H-infinity on LQG channels + plant-input disk channel (Riccati route, "
                              "LMI cross-check)")
    parameters: ClassVar[Mapping[str, Param]] = {
        "weight": Param(1.0, "LQG channels vs disk-margin channel (small: margin)",
                        low=0.0, low_open=True),
        "form": Param("delayed", "controller form: delayed (DK = 0) or current (DK free)", choices=lmi.FORMS),
        "solver": Param("auto", "auto (Riccati, LMI check to order 10), riccati or lmi",
                        choices=SOLVERS),
    }
    grid: ClassVar[Mapping[str, Any]] = {"weight": (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)}
    stochastic: ClassVar[bool] = False

    def supports(self, spec: Any, params: Mapping[str, Any] | None = None) -> str | None:
        n, m, p = spec.n_states, spec.n_inputs, spec.n_outputs
        if (params or {}).get("solver") == "lmi":
            # tradeoff_plant's sizes: nw >= p + m (noises and d), nz >= n + 2 m (x, u and e); the
            # process noise's own width is not in the spec, so n stands in for it (an upper bound)
            size = 4 * n + (n + p + m) + (n + 2 * m)
            if lmi.sdp_bytes((size,)) > lmi.MAX_SDP_BYTES:
                return (f"the H-infinity SDP at plant order {n} would need about {lmi.sdp_bytes((size,)) / 2**30:.3g} "
                        f"GiB (limit {lmi.MAX_SDP_BYTES / 2**30:g} GiB): solver=riccati (the default route) applies")
            return None
        return hinf_riccati.order_limit_reason(n)

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = {**self.defaults(), **self.validate(params)}  # kinds and ranges of the declarations above
        weight = params["weight"]
        P = tradeoff_plant(problem, weight, lqg_solution(problem).cost)
        # Certified by the closed loop (stable, exact norm), else MethodError with its verdict; each route
        # conditions the plant itself (the LMI: H2 balancing and scalings; the Riccati route: diagonal balancing).
        sol = hinf_synthesis(P, str(params["form"]), solver=str(params["solver"]))
        return Synthesis(controller=sol.controller, iterations=sol.iterations, converged=sol.converged,
                         solver_status=sol.solver_status,
                         info={"gamma": sol.verified_norm, "gamma_level": sol.gamma, "gamma_reconstruction": sol.gamma_used,
                               "form": params["form"], "route": sol.route, "routes": sol.routes,
                               "regularisation": sol.regularisation, "verified_norm": sol.verified_norm})


ENTRY = HinfLmi
