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
e.g. ``"optimal_inaccurate, verified (disk scaling 10)"``). A plant feedthrough ``D`` is loop-shifted:
the SDPs are posed for ``y - D u`` and the controller shifted back to read ``y``.

The SDPs are posed in LQG-balanced coordinates first (`bench.toolkit.generalized_plant.lqg_balancing`);
where no disk scaling gives a certified controller there, in a conditioned basis (H2 balancing of the full
interconnection, `h2_balancing`, and a scalar `state_scale`) with the Lyapunov blocks in delta form
(`bench.toolkit.lmi.hinf_constraint`), neither of which changes the feasible set, and then with each
channel balanced (`channel_balanced`; with one Lyapunov matrix for both constraints a channel's scale
changes the relaxation, which is what the disk scalings explore).

``info["m_d_max"]`` is the largest disk margin any controller of the form achieves against the
unstructured bound: infinite for a stable plant (``K = 0`` gives ``S_i = I``; ``alpha <= 2`` always), otherwise
from the pure H-infinity problem on ``S_i - I/2``, solved by the Riccati route
(`bench.toolkit.hinf_riccati`): ``m_d_max_attained`` is the margin the scorer measures on its controller.
A cell that gives no certified controller fails with one of two verdicts in ``solver_status``:

* ``infeasible``, with the certificate: the target needs ``||S_i - I/2|| <= g_t`` and the Riccati route
  refuses every level up to ``g_ref > g_t`` on a regular problem (no controller of the form reaches it), or
  Clarabel returns a certificate of infeasibility of the mixed LMI at every disk scaling (the target is
  reachable, but not with one Lyapunov matrix for both channels: `youla-frontier` solves the trade-off
  over all LTI controllers);
* ``solver failed``, with each scaling's status: a defect of the solver, not a fact about the plant.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping

import cvxpy as cp
import numpy as np

from bench.kernel.errors import INFEASIBLE, SOLVER_FAILED, InvalidControllerError, MethodError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import is_schur
from bench.kernel.margins import alpha_of, m_d_of
from bench.kernel.scoring import score
from bench.toolkit import lmi
from bench.toolkit.generalized_plant import (
    channel_balanced,
    disk_channel,
    h2_balancing,
    h2_channel,
    lqg_balancing,
    lqg_plant,
    state_scale,
)
from bench.toolkit.hinf_riccati import riccati_hinf
from bench.toolkit.method import ModelBasedMethod, Series, Synthesis
from bench.toolkit.parameters import Param
from bench.toolkit.targets import (
    RELATIVE_TARGETS,
    TARGET_PARAMETERS,
    disk_margin_target,
)

_SCALINGS = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)
_FALLBACK = (0.1, 1.0, 10.0)
_MAX_CACHE: dict[tuple[str, str], dict[str, float]] = {}


def largest_disk_margin(problem: Any, form: str = "delayed") -> dict[str, Any]:
    """The largest disk margin against the unstructured bound ``||S_i - I/2||_inf`` over controllers of the
    form: ``m_d_max`` (from the certified norm of the Riccati route's controller on the disk channel),
    ``m_d_max_attained`` (the scorer's margin of that controller), ``m_d_max_status`` and
    ``disk_level_refused``: the largest level the route refused, a lower bound on the least norm when
    ``m_d_max_regular`` (no regularisation was needed), else nan.

    A stable plant's supremum is infinite (``K = 0``). Where the route gives no controller, both margins
    are nan and the status says why (a fact about the plant reported beside the cell, never a failure)."""
    key = (problem.fingerprint(), form)
    if key in _MAX_CACHE:
        return _MAX_CACHE[key]
    if is_schur(problem.A, margin=1e-9):  # K = 0 needs a strictly stable plant, not a sampled integrator
        out = {"m_d_max": math.inf, "m_d_max_attained": math.inf, "m_d_max_status": "stable plant",
               "disk_level_refused": math.nan, "m_d_max_regular": False}
    else:
        out = {"m_d_max": math.nan, "m_d_max_attained": math.nan, "disk_level_refused": math.nan,
               "m_d_max_regular": False}
        try:
            sol = riccati_hinf(disk_channel(problem), form)
        except MethodError as exc:
            out["m_d_max_status"] = f"{exc.verdict or SOLVER_FAILED}: {exc}"
        else:
            s = score(problem, sol.controller)
            alpha = 1.0 / sol.verified_norm  # <= 2: S_i(inf) = I for a strictly proper plant
            out.update(m_d_max=m_d_of(alpha) if alpha < 2.0 else math.inf,
                       m_d_max_attained=s.m_d, m_d_max_status=sol.status,
                       m_d_max_regular=sol.regularisation == 0.0,
                       disk_level_refused=sol.refused if sol.regularisation == 0.0 else math.nan)
    _MAX_CACHE[key] = out
    return out


def conditioning(problem: Any) -> np.ndarray:
    """The state change shared by both channels' SDPs: `h2_balancing` of the whole interconnection, then
    the scalar `state_scale` of the result."""
    full = lqg_plant(problem).without_feedthrough()
    T = h2_balancing(full)
    return T * state_scale(full.transformed(T))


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
        n = spec.n_states
        if n <= lmi.MAX_PLANT_ORDER:
            return None
        return (f"plant order {n} > {lmi.MAX_PLANT_ORDER}: the mixed LMI solves {len(_SCALINGS)} SDPs per cell, "
                f"each one 70 s at order 20 (CM1) on 2 cores against 9 s at order 11, and its memory grows as O(n^4) "
                f"(bench.toolkit.lmi.MAX_PLANT_ORDER); youla-frontier solves the same trade-off, least LQG cost at a "
                f"disk-margin target, over all LTI controllers at any order")

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        target = disk_margin_target(problem, params["m_d"], params["m_d_factor"])
        form = params["form"]
        alpha_t = alpha_of(target)
        # 0.1% inside the target so that solver tolerance cannot leave the scored margin below it.
        gamma_t = (1.0 / alpha_t) * (1.0 - 1e-3) if math.isfinite(target) else 0.5
        reach = largest_disk_margin(problem, form)
        if gamma_t < reach["disk_level_refused"]:
            raise MethodError(f"{INFEASIBLE}: m_d >= {target:.6g} needs ||S_i - I/2||_inf <= {gamma_t:.6g}, and the "
                              f"Riccati route refuses every level up to {reach['disk_level_refused']:.6g} on this "
                              f"(regular) problem: no controller of the form reaches it (m_d_max "
                              f"{reach['m_d_max']:.6g})", verdict=INFEASIBLE)

        j_ref = lqg_solution(problem).cost
        # The H2 channel is normalised by sqrt(J_LQG). Scaling d by c and e by 1/c leaves
        # ||S_i - I/2|| unchanged but changes how the common Lyapunov variable fits both
        # channels; the conservatism is reduced by trying a few c and keeping the cheapest
        # controller that the shared scorer finds meeting the target.
        H2 = h2_channel(problem).scaled({"": 1.0}, {"": 1.0 / math.sqrt(j_ref)})
        disk = disk_channel(problem)
        best, iters, tried = None, 0, []
        # Passes, the next only if no scaling of the one before gave a certified controller: (1) LQG-balanced
        # coordinates, the plain LMIs, six disk scalings; (2) the conditioned basis (`conditioning`) with the
        # Lyapunov blocks in delta form, three scalings; (3) the same with each channel balanced
        # (`channel_balanced`: with one Lyapunov matrix for both constraints, a channel's scale changes the
        # relaxation, so this is another relative weight, not a no-op). (2) and (3) rescue AC4, AC7 and AC9.
        for label, T, delta, balanced, scalings in (("", lqg_balancing(problem), False, False, _SCALINGS),
                                                    ("conditioned ", conditioning(problem), True, False, _FALLBACK),
                                                    ("balanced ", conditioning(problem), True, True, _FALLBACK)):
            P2s = H2.transformed(T).without_feedthrough()
            if balanced:
                P2s = channel_balanced(P2s)
            for c in scalings:
                if balanced:
                    Pd = channel_balanced(disk.transformed(T).without_feedthrough()).scaled({"": c}, {"": 1.0 / c})
                else:
                    Pd = disk.scaled({"": c}, {"": 1.0 / c}).transformed(T).without_feedthrough()
                v = lmi.variables(P2s, form)
                cons, tr = lmi.h2_constraint(P2s, v, delta=delta)
                cons += lmi.hinf_constraint(Pd, v, gamma_t, delta=delta)
                prob = cp.Problem(cp.Minimize(tr), cons)
                key = f"{label}{c:g}"
                try:
                    lmi.run_clarabel(prob)
                except cp.error.SolverError:
                    tried.append((key, "solver_error"))
                    continue
                iters += int(prob.solver_stats.num_iters or 0) if prob.solver_stats else 0
                if prob.status not in lmi.SOLUTION_STATUSES or tr.value is None:
                    tried.append((key, prob.status))
                    continue
                try:  # the SDP's controller reads y - D u; shifted back, it reads y
                    K = lmi.reconstruct(P2s, v).reading_measurement_with_feedthrough(problem.D)
                except (MethodError, InvalidControllerError) as exc:
                    tried.append((key, f"{prob.status}, {exc}"))
                    continue
                bound = float(tr.value) * j_ref
                s = score(problem, K)
                verdict = _verdict(s, bound, target)
                tried.append((key, f"{prob.status}, {verdict}"))
                if verdict == "verified" and (best is None or s.cost < best[0]):
                    best = (s.cost, K, bound, key, prob.status)
            if best is not None:
                break
        if best is None:
            statuses = ", ".join(f"scaling {c}: {st}" for c, st in tried)
            if all(st == cp.INFEASIBLE for _, st in tried):
                raise MethodError(f"{INFEASIBLE}: the mixed LMI (one Lyapunov matrix for both channels) has no solution "
                                  f"at m_d >= {target:.6g}: Clarabel's certificate of infeasibility at every disk "
                                  f"scaling; the target itself is reachable up to m_d_max {reach['m_d_max']:.6g} "
                                  f"(youla-frontier solves the trade-off over all LTI controllers)", verdict=INFEASIBLE)
            raise MethodError(f"{SOLVER_FAILED}: mixed H2/H-inf LMI: no scaling gave a controller meeting m_d >= "
                              f"{target:.6g} within its SDP's cost bound ({statuses})", verdict=SOLVER_FAILED)
        _, K, bound, c_best, status = best
        info = {"cost_bound": bound, "m_d_target": target, "alpha_target": alpha_t, "gamma_target": gamma_t, "form": form,
                "disk_scaling": c_best, "sdp_status": status}
        info.update(reach)
        return Synthesis(controller=K, iterations=iters, converged=status == cp.OPTIMAL,
                         solver_status=f"{status}, verified (disk scaling {c_best})", info=info)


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
