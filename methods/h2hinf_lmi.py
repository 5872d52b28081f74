"""Mixed H2/H-infinity LMI: least LQG-cost bound subject to a disk-margin target at the plant input.

Minimise ``trace(Z) >= ||T_zw||_2^2`` (the LQG cost of `bench.toolkit.generalized_plant.h2_channel`) subject
to ``||S_i - I/2||_inf <= 1/alpha_t`` (`disk_channel`), with ``alpha_t = 2 (m_d - 1)/(m_d + 1)``
from the target ``m_d`` (seed: ``m_d = (2 + alpha)/(2 - alpha)``; by default ``m_d_factor`` times the
plant's own LQG margin, `bench.toolkit.targets`). Both constraints share one
closed-loop Lyapunov variable (Scherer, Gahinet & Chilali 1997), which makes the design
conservative: the returned controller's true cost is below the bound ``trace(Z)`` and its true
margin above the target, and neither is the exact optimum of the mixed problem. The harness
re-scores the controller. Each SDP's controller is certified by its closed loop, whatever the
solver's status: stable, scored ``m_d >= target`` and exact cost (the scorer's) at most the SDP's
bound ``trace(Z) J_LQG (1 + 1e-6)``; the cheapest certified scaling is kept (``solver_status`` reads
e.g. ``"optimal_inaccurate, verified (disk scaling 10)"``), and if none is certified the method raises
`MethodError` listing each scaling's status and numbers. A plant feedthrough ``D`` is loop-shifted:
the SDPs are posed for ``y - D u`` and the controller shifted back to read ``y``.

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

from bench.kernel.errors import InvalidControllerError, MethodError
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
    """``m_d_max`` (the SDP's level), ``m_d_max_attained`` (scored margin of the reconstructed
    controller) and ``m_d_max_status`` (Clarabel's status and the certificate).

    The SDP's level is reported only when its controller certifies it: a stable loop with
    ``||S_i - I/2||_inf <= g (1 + VERIFY_RTOL)`` by the scorer, whatever the status said. Otherwise
    both values are nan and the status says why (this is a fact about the plant reported beside the
    cell's controller, so it does not fail the cell)."""
    key = (problem.fingerprint(), form)
    if key in _MAX_CACHE:
        return _MAX_CACHE[key]
    if is_schur(problem.A, margin=1e-9):  # K = 0 needs a strictly stable plant, not a sampled integrator
        out = {"m_d_max": math.inf, "m_d_max_attained": math.inf, "m_d_max_status": "stable plant"}
    else:
        P = disk_channel(problem).without_feedthrough()
        v = lmi.variables(P, form)
        g = cp.Variable()
        prob = cp.Problem(cp.Minimize(g), lmi.hinf_constraint(P, v, g) + [cp.trace(v.X) + cp.trace(v.Y) <= 1e6])
        try:
            lmi.run_clarabel(prob)
            status = prob.status
        except cp.error.SolverError:
            status = "solver_error"
        out = {"m_d_max": math.nan, "m_d_max_attained": math.nan, "m_d_max_status": status}
        if status in lmi.SOLUTION_STATUSES and g.value is not None:
            out["m_d_max_status"] = f"{status}, {_certify_level(problem, P, v, float(g.value), out)}"
    _MAX_CACHE[key] = out
    return out


def _certify_level(problem: Any, P: Any, v: lmi.LmiVariables, level: float, out: dict[str, Any]) -> str:
    """Check the largest-margin SDP's ``level`` on its controller; fill ``out`` when it holds. Returns the verdict."""
    try:
        K = lmi.reconstruct(P, v).reading_measurement_with_feedthrough(problem.D)
    except (MethodError, InvalidControllerError) as exc:
        return f"not verified: {exc}"
    s = score(problem, K)
    if not s.stable:
        return f"not verified: closed loop unstable (spectral radius {s.spectral_radius:.6g})"
    norm = 1.0 / s.alpha if s.alpha > 0 else math.inf
    if not norm <= level * (1.0 + lmi.VERIFY_RTOL):
        return f"not verified: closed-loop norm {norm:.6g} exceeds the SDP's bound {level:.6g}"
    out["m_d_max"], out["m_d_max_attained"] = m_d_of(1.0 / level), s.m_d
    return "verified"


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
        # The H2 channel is normalised by sqrt(J_LQG). Scaling d by c and e by 1/c leaves
        # ||S_i - I/2|| unchanged but changes how the common Lyapunov variable fits both
        # channels; the conservatism is reduced by trying a few c and keeping the cheapest
        # controller that the shared scorer finds meeting the target.
        T = lqg_balancing(problem) if _BALANCE else np.eye(problem.n_states)
        P2s = h2_channel(problem).scaled({"": 1.0}, {"": 1.0 / math.sqrt(j_ref)}).transformed(T).without_feedthrough()
        best, iters, tried = None, 0, []
        for c in _SCALINGS:
            Pd = disk_channel(problem).scaled({"": c}, {"": 1.0 / c}).transformed(T).without_feedthrough()
            v = lmi.variables(P2s, form)
            cons, tr = lmi.h2_constraint(P2s, v)
            cons += lmi.hinf_constraint(Pd, v, gamma_t)
            prob = cp.Problem(cp.Minimize(tr), cons)
            try:
                lmi.run_clarabel(prob)
            except cp.error.SolverError:
                tried.append((c, "solver_error"))
                continue
            iters += int(prob.solver_stats.num_iters or 0) if prob.solver_stats else 0
            if prob.status not in lmi.SOLUTION_STATUSES or tr.value is None:
                tried.append((c, prob.status))
                continue
            try:  # the SDP's controller reads y - D u; shifted back, it reads y
                K = lmi.reconstruct(P2s, v).reading_measurement_with_feedthrough(problem.D)
            except (MethodError, InvalidControllerError) as exc:
                tried.append((c, f"{prob.status}, {exc}"))
                continue
            bound = float(tr.value) * j_ref
            s = score(problem, K)
            verdict = _verdict(s, bound, target)
            tried.append((c, f"{prob.status}, {verdict}"))
            if verdict == "verified" and (best is None or s.cost < best[0]):
                best = (s.cost, K, bound, c, prob.status)
        if best is None:
            raise MethodError(f"mixed H2/H-inf LMI: no scaling gave a controller meeting m_d >= {target} "
                              f"within its SDP's cost bound (statuses {tried})")
        _, K, bound, c_best, status = best
        info = {"cost_bound": bound, "m_d_target": target, "alpha_target": alpha_t, "gamma_target": gamma_t, "form": form,
                "disk_scaling": c_best, "sdp_status": status}
        info.update(largest_disk_margin(problem, form))
        return Synthesis(controller=K, iterations=iters, converged=status == cp.OPTIMAL,
                         solver_status=f"{status}, verified (disk scaling {c_best:g})", info=info)


def _verdict(s: Any, bound: float, target: float) -> str:
    """``"verified"`` when the scored controller is stable, meets the margin target and costs at most the
    SDP's bound ``(1 + VERIFY_RTOL)``; otherwise what failed, with the numbers."""
    if not s.stable:
        return f"not verified: closed loop unstable (spectral radius {s.spectral_radius:.6g})"
    if not s.m_d >= target:
        return f"not verified: scored m_d {s.m_d:.6g} below the target {target:.6g}"
    if not s.cost <= bound * (1.0 + lmi.VERIFY_RTOL):
        return f"not verified: exact cost {s.cost:.6g} exceeds the SDP's bound {bound:.6g}"
    return "verified"


ENTRY = H2HinfLmi
