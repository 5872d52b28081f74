"""Mixed H2/H-infinity LMI: least LQG-cost bound subject to a disk-margin target at the plant input.

Minimise ``trace(Z) >= ||T_zw||_2^2`` (the LQG cost of `bench.toolkit.generalized_plant.h2_channel`) subject
to ``||S_i - I/2||_inf <= 1/alpha_t`` (`disk_channel`), with ``alpha_t = 2 (m_d - 1)/(m_d + 1)``
from the target ``m_d`` (seed: ``m_d = (2 + alpha)/(2 - alpha)``; by default ``m_d_factor`` times the
plant's own LQG margin, `bench.toolkit.targets`). Both constraints share one
closed-loop Lyapunov variable (Scherer, Gahinet & Chilali 1997), which makes the design
conservative: the returned controller's true cost is below the bound ``trace(Z)`` and its true
margin above the target, and neither is the exact optimum of the mixed problem. The harness
re-scores the controller; the method itself raises `MethodError` if the shared scorer finds the
margin below target. Clarabel often ends these SDPs with ``optimal_inaccurate``; such a
solution is kept only when the re-scored controller meets the target (``info["sdp_status"]``
records which), since the scored margin, not the SDP, is the guarantee.

``info["m_d_max"]`` is the largest disk margin any controller of the form achieves: infinite
for a stable plant (``K = 0`` gives ``S_i = I``, ``alpha = 2``; ``alpha <= 2`` always, since
``S_i(inf) = I`` for a strictly proper plant), otherwise from the pure H-infinity problem on
``S_i - I/2``. That problem is singular (``d`` does not reach ``y`` directly), so its infimum may
not be attained; it is regularised with a bound on ``trace(X) + trace(Y)`` (``1e6`` after the
scaling) and reported with ``m_d_max_attained``, the margin the scorer
measures on the reconstructed controller (a certified lower bound on the supremum).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping

import cvxpy as cp
import numpy as np

from bench.kernel.errors import MethodError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import is_schur
from bench.kernel.margins import alpha_of, m_d_of
from bench.kernel.scoring import score
from bench.toolkit import lmi
from bench.toolkit.generalized_plant import disk_channel, h2_channel, lqg_balancing
from bench.toolkit.method import ModelBasedMethod, Series, Synthesis
from bench.toolkit.parameters import Param
from bench.toolkit.targets import (
    RELATIVE_TARGETS,
    TARGET_PARAMETERS,
    disk_margin_target,
)

_SCALINGS = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)
_BALANCE = True
_MAX_CACHE: dict[tuple[str, str], dict[str, float]] = {}


def largest_disk_margin(problem: Any, form: str = "delayed") -> dict[str, float]:
    """``m_d_max`` (SDP bound on the supremum), ``m_d_max_attained`` (scored margin of the reconstructed
    controller, nan if none) and ``m_d_max_status`` (Clarabel's status; ``optimal_inaccurate`` is kept
    here because the attained value is certified by the scorer)."""
    key = (problem.fingerprint(), form)
    if key in _MAX_CACHE:
        return _MAX_CACHE[key]
    if is_schur(problem.A, margin=1e-9):  # K = 0 needs a strictly stable plant, not a sampled integrator
        out = {"m_d_max": math.inf, "m_d_max_attained": math.inf, "m_d_max_status": "stable plant"}
    else:
        P = disk_channel(problem)
        v = lmi.variables(P, form)
        g = cp.Variable()
        prob = cp.Problem(cp.Minimize(g), lmi.hinf_constraint(P, v, g) + [cp.trace(v.X) + cp.trace(v.Y) <= 1e6])
        try:
            lmi.run_clarabel(prob)
            status = prob.status
        except cp.error.SolverError:
            status = "solver_error"
        out = {"m_d_max": math.nan, "m_d_max_attained": math.nan, "m_d_max_status": status}
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and g.value is not None:
            out["m_d_max"] = m_d_of(1.0 / float(g.value))
            try:
                s = score(problem, lmi.reconstruct(P, v))
                out["m_d_max_attained"] = s.m_d if s.stable else math.nan
            except MethodError:
                pass
    _MAX_CACHE[key] = out
    return out


class H2HinfLmi(ModelBasedMethod):
    """Least LQG-cost bound subject to a plant-input disk-margin target (mixed H2/H-infinity LMI)."""

    name: ClassVar[str] = "h2hinf-lmi"
    series: ClassVar[Series] = Series(split_by=("form",))
    summary: ClassVar[str] = "mixed H2/H-inf LMI: min LQG cost bound s.t. ||S_i - I/2|| <= 1/alpha(m_d target)"
    parameters: ClassVar[Mapping[str, Param]] = {
        **TARGET_PARAMETERS,
        "form": Param("delayed", "controller form: delayed (DK = 0) or current (DK free)", choices=lmi.FORMS),
    }
    grid: ClassVar[Mapping[str, Any]] = {"m_d_factor": RELATIVE_TARGETS}
    stochastic: ClassVar[bool] = False

    def supports(self, spec: Any) -> str | None:
        return lmi.order_limit_reason(spec.n_states)

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        target = disk_margin_target(problem, params["m_d"], params["m_d_factor"])
        form = params["form"]
        alpha_t = alpha_of(target)
        # 0.1% inside the target so that solver tolerance cannot leave the scored margin below it.
        gamma_t = (1.0 / alpha_t) * (1.0 - 1e-3) if math.isfinite(target) else 0.5

        j_ref = lqg_solution(problem).cost
        # The H2 channel is normalised by sqrt(J_lqg). Scaling d by c and e by 1/c leaves
        # ||S_i - I/2|| unchanged but changes how the common Lyapunov variable fits both
        # channels; the conservatism is reduced by trying a few c and keeping the cheapest
        # controller that the shared scorer finds meeting the target.
        T = lqg_balancing(problem) if _BALANCE else np.eye(problem.n_states)
        P2s = h2_channel(problem).scaled({"": 1.0}, {"": 1.0 / math.sqrt(j_ref)}).transformed(T)
        best, iters, tried = None, 0, []
        for c in _SCALINGS:
            Pd = disk_channel(problem).scaled({"": c}, {"": 1.0 / c}).transformed(T)
            v = lmi.variables(P2s, form)
            cons, tr = lmi.h2_constraint(P2s, v)
            cons += lmi.hinf_constraint(Pd, v, gamma_t)
            prob = cp.Problem(cp.Minimize(tr), cons)
            try:
                lmi.run_clarabel(prob)
            except cp.error.SolverError:
                tried.append((c, "solver_error"))
                continue
            tried.append((c, prob.status))
            iters += int(prob.solver_stats.num_iters or 0) if prob.solver_stats else 0
            if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or tr.value is None:
                continue
            try:
                K = lmi.reconstruct(P2s, v)
            except MethodError:
                continue
            s = score(problem, K)
            if s.stable and s.m_d >= target and (best is None or s.cost < best[0]):
                best = (s.cost, K, float(tr.value) * j_ref, c, prob.status)
        if best is None:
            raise MethodError(f"mixed H2/H-inf LMI: no scaling gave a controller meeting m_d >= {target} "
                              f"(statuses {tried})")
        _, K, bound, c_best, status = best
        info = {"cost_bound": bound, "m_d_target": target, "alpha_target": alpha_t, "gamma_target": gamma_t, "form": form,
                "disk_scaling": c_best, "sdp_status": status}
        info.update(largest_disk_margin(problem, form))
        return Synthesis(controller=K, iterations=iters, converged=status == cp.OPTIMAL,
                         solver_status=f"{status} (disk scaling {c_best:g})", info=info)


ENTRY = H2HinfLmi
