"""The one scorer: every method's controller becomes numbers here and nowhere else.

`score` checks closed-loop stability (a Stein-equation certificate, `bench.kernel.stability`),
computes the exact LQG cost from the
closed-loop Lyapunov equation (seed appendix: ``J = tr(Q_cl X)``), the disk margins at the plant
input (loop-at-a-time and, for several inputs, all channels at once) and the classical margins of
each input loop. An unstable loop is a result (``stable=False``, cost ``inf``, margins 0), never an
exception.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from bench.kernel import blas_threads
from bench.kernel.closed_loop import ClosedLoop, interconnect
from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidControllerError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import SchurForm, dlyap_schur, schur_system
from bench.kernel.margins import (
    ClassicalMargins,
    DiskMargin,
    MultiloopDiskMargin,
    classical_margins,
    multiloop_margin,
    sensitivity_margin,
)
from bench.kernel.minimal import minimal_order
from bench.kernel.simulate import simulate_cost
from bench.kernel.stability import certify_stability

#: Version of the scores `score` computes, stored with every row (``scorer_version``). Raised whenever
#: a stored score would come out differently; ``python -m bench rescore`` brings stored rows up to it.
SCORER_VERSION = 3


@dataclass(frozen=True)
class Scores:
    """Everything the benchmark reports about one controller on one problem.

    Attributes
    ----------
    stable : bool
        The closed loop's verdict: proved stable by its Stein certificate, or, where no proof holds
        (`stability_certified` False), spectral radius < 1.
    spectral_radius : float
        Largest eigenvalue modulus of the computed Schur form of the closed-loop matrix: exact for a
        matrix within rounding of it, and for a ``k``-fold eigenvalue cluster within about
        ``(1e-16)^(1/k)`` of the true value (`bench.kernel.stability.StabilityCertificate`).
    cost : float
        Exact average LQG cost ``lim 1/T E sum(x'Qx + 2x'Nu + u'Ru)``; ``inf`` if unstable.
    cost_ratio : float
        ``J / J_LQG`` with ``J_LQG`` the problem's optimal (delayed-form) LQG cost; ``inf`` if unstable.
    alpha, m_d : float
        Symmetric disk margin ``alpha`` at the plant input and the disk gain margin
        ``m_d = (2+alpha)/(2-alpha)`` (the seed's "disk margin"); 0 and 1 for an unstable loop.
        For several inputs: all channels varying at once, the certified lower bound
        ``alpha_multiloop_low`` (see `bench.kernel.margins.multiloop_disk_margin`).
    disk_gain_low, disk_gain_high, disk_phase_margin_deg : float
        What that disk guarantees.
    alpha_loop : tuple of float
        Loop-at-a-time disk margin of each input channel (others closed).
    gain_margin_low, gain_margin_high, phase_margin_deg : float
        Classical margins at the plant input; for several inputs the worst loop-at-a-time values.
    gain_margin_low_freq, gain_margin_high_freq, phase_margin_freq : float
        Where those margins occur (rad/s).
    disk_margin_freq : float
        Frequency (rad/s) of the worst disk perturbation.
    alpha_multiloop_low, alpha_multiloop_high : float
        The all-channels-at-once disk margin bracketed: certified lower bound (``= alpha``) and the
        size of a destabilising diagonal perturbation found (`bench.kernel.margins.MultiloopDiskMargin`);
        both ``alpha`` for one input, 0 for an unstable loop, ``nan`` in rows stored before they existed.
    alpha_multiloop_gap : float
        Relative width ``alpha_multiloop_high / alpha_multiloop_low - 1`` of that bracket (0 for one input).
    alpha_multiloop_gap_reason : str
        Empty when the bracket closed to `bench.kernel.margins.BRACKET_TOL` (1e-6); otherwise why not.
    stability_certified : bool
        The verdict ``stable`` is proved (Lyapunov: ``P > 0``, ``P - A P A' > 0``) or its negation is
        (inertia: ``P - A P A' > 0`` and ``P`` indefinite), with the rounding bounds of
        `bench.kernel.stability`; False marks a verdict taken from ``spectral_radius`` alone.
    spectral_radius_bound : float
        Certified upper bound on the closed-loop spectral radius (stable, certified loops; else ``nan``).
    stein_residual : float
        ``||P - A P A' - I||_2`` of the computed Stein solution behind the certificate.
    minimal_order : int
        Order of a minimal realisation of the controller (`bench.kernel.minimal.minimal_order`):
        the dimension of its controllable and observable part, ranks decided at the stated tolerance.
    cost_mc, cost_mc_halfwidth : float
        Monte Carlo cost estimate and its 95% half-width, when requested.
    """

    stable: bool
    spectral_radius: float
    cost: float
    cost_ratio: float
    alpha: float
    m_d: float
    disk_gain_low: float
    disk_gain_high: float
    disk_phase_margin_deg: float
    alpha_loop: tuple[float, ...]
    gain_margin_low: float
    gain_margin_high: float
    phase_margin_deg: float
    stability_certified: bool
    minimal_order: int
    gain_margin_low_freq: float = math.nan
    gain_margin_high_freq: float = math.nan
    phase_margin_freq: float = math.nan
    disk_margin_freq: float = math.nan
    alpha_multiloop_low: float = math.nan
    alpha_multiloop_high: float = math.nan
    alpha_multiloop_gap: float = math.nan
    alpha_multiloop_gap_reason: str = ""
    spectral_radius_bound: float = math.nan
    stein_residual: float = math.nan
    cost_mc: float = math.nan
    cost_mc_halfwidth: float = math.nan
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict (tuples as lists) for storage."""
        out = asdict(self)
        out["alpha_loop"] = list(self.alpha_loop)
        return out


def closed_loop(problem: "Problem", controller: Controller) -> ClosedLoop:  # noqa: F821
    """Interconnect ``problem``'s plant with ``controller`` (sizes and sample time checked)."""
    return perturbed_loop(problem, controller, None)


def perturbed_loop(problem: "Problem", controller: Controller,  # noqa: F821
                   input_gain: np.ndarray | None) -> ClosedLoop:
    """`closed_loop` with the plant input multiplied by ``input_gain`` (``B`` and ``D`` by column;
    ``None``: nominal)."""
    if not math.isclose(controller.dt, problem.Ts, rel_tol=1e-9):
        raise InvalidControllerError("controller.dt", f"is {controller.dt}, the problem samples at Ts = {problem.Ts}")
    B, D = problem.B, problem.D
    if input_gain is not None:
        g = np.asarray(input_gain, dtype=float).reshape(1, -1)
        B, D = B * g, D * g
    return interconnect(problem.A, B, problem.Bw, problem.C, D, controller)


def exact_cost(problem: "Problem", controller: Controller,  # noqa: F821
               input_gain: np.ndarray | None = None) -> float:
    """Exact average LQG cost of a controller (``inf`` if the loop is unstable).

    ``input_gain`` (one per input channel) multiplies the plant input, i.e. ``B`` and ``D`` by column
    (the seed's input perturbation ``Delta``); the cost weights still see the controller's ``u``.

    ``J = tr(Q_cl X) + tr(Uv' R Uv V)`` where ``X = Acl X Acl' + Bw W Bw' + Bv V Bv' + Bw S Bv' +
    Bv S' Bw'`` is the stationary closed-loop covariance (seed appendix, Eq. SSCost; ``S = E[w v']``),
    ``Q_cl`` the closed-loop stage-cost weight with the cross weight ``N`` (`ClosedLoop.cost_weight`), and the last
    term is the direct sensor-noise feedthrough of a non-delayed controller (the state ``xi_k`` is
    independent of ``v_k``, so ``N`` adds no direct term).
    """
    cl = perturbed_loop(problem, controller, input_gain)
    form = SchurForm(cl.Acl, problem.Ts)
    if form.spectral_radius >= 1.0:
        return math.inf
    return _cost_of(cl, problem, form)


def _cost_of(cl: ClosedLoop, problem: "Problem", form: SchurForm) -> float:  # noqa: F821
    X = dlyap_schur(form, cl.state_noise(problem.W, problem.V, problem.S))
    Q_cl = cl.cost_weight(problem.Q, problem.R, problem.N)
    # tr(Q_cl X) as an elementwise sum (X symmetric): O(n^2), not a matrix product.
    return float(np.sum(Q_cl * X) + np.trace(cl.Uv.T @ problem.R @ cl.Uv @ problem.V))


def input_sensitivity(cl: ClosedLoop) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Realisation ``(A, B, C, D)`` of ``S_i`` from a plant-input disturbance to the plant input."""
    return cl.Acl, cl.Bd_cl, cl.Ux, cl.Ud


def score(problem: "Problem", controller: Controller, *, monte_carlo: "MonteCarlo | None" = None) -> Scores:  # noqa: F821
    """Score ``controller`` on ``problem``.

    Parameters
    ----------
    problem : problems.Problem
        The LQG problem.
    controller : Controller
        Any discrete-time controller with the problem's sample time and sizes.
    monte_carlo : bench.kernel.simulate.MonteCarlo, optional
        If given, also estimate the cost by simulation (``cost_mc``, ``cost_mc_halfwidth``).

    Returns
    -------
    Scores

    Raises
    ------
    InvalidControllerError
        If sizes or sample time do not match the problem (a stability failure is not an error).

    Examples
    --------
    >>> import problems, bench
    >>> from bench.kernel.lqg_solution import lqg_solution
    >>> p = problems.get("doyle")
    >>> s = bench.score(p, lqg_solution(p).controller)
    >>> s.stable, round(s.cost_ratio, 12), round(s.m_d, 4)
    (True, 1.0, 1.0007)
    """
    cl = closed_loop(problem, controller)
    small = cl.Acl.shape[0] < blas_threads.SINGLE_THREAD_BELOW_ORDER
    with blas_threads.limited(1 if small else None):
        order = minimal_order(controller.AK, controller.BK, controller.CK)
        return _score(problem, cl, order, monte_carlo)


def _score(problem: "Problem", cl: ClosedLoop, order: int,  # noqa: F821
           monte_carlo: "MonteCarlo | None") -> Scores:  # noqa: F821
    # One Schur reduction of the closed loop serves the stability certificate, the Lyapunov equation
    # and every frequency response and Hamiltonian below.
    form = SchurForm(cl.Acl, problem.Ts)
    cert = certify_stability(form)
    rho = form.spectral_radius
    m = problem.n_inputs
    facts = dict(stability_certified=cert.certified, spectral_radius_bound=cert.radius_bound,
                 stein_residual=cert.residual, minimal_order=order)
    if not cert.stable:
        return Scores(stable=False, spectral_radius=rho, cost=math.inf, cost_ratio=math.inf, alpha=0.0, m_d=1.0,
                      disk_gain_low=1.0, disk_gain_high=1.0, disk_phase_margin_deg=0.0, alpha_loop=(0.0,) * m,
                      gain_margin_low=1.0, gain_margin_high=1.0, phase_margin_deg=0.0,
                      alpha_multiloop_low=0.0, alpha_multiloop_high=0.0, alpha_multiloop_gap=0.0, **facts)
    cost = _cost_of(cl, problem, form)
    _, B, C, D = input_sensitivity(cl)
    S = schur_system(form, B, C, D)
    channels = [S.channel(i) for i in range(m)] if m > 1 else [S]
    loops: list[DiskMargin] = [sensitivity_margin(Si) for Si in channels]
    classical: list[ClassicalMargins] = [classical_margins(Si) for Si in channels]
    disk: DiskMargin | MultiloopDiskMargin = loops[0] if m == 1 else multiloop_margin(S)
    multiloop = isinstance(disk, MultiloopDiskMargin)
    high = disk.alpha_high if multiloop else disk.alpha
    worst_low = max(classical, key=lambda c: c.gain_low)
    worst_high = min(classical, key=lambda c: c.gain_high)
    worst_pm = min(classical, key=lambda c: c.phase_deg)
    lo, hi = disk.gain_range
    mc, hw = math.nan, math.nan
    if monte_carlo is not None:
        mc, hw = simulate_cost(cl, problem, monte_carlo)
    return Scores(
        stable=True,
        spectral_radius=rho,
        cost=cost,
        cost_ratio=cost / lqg_solution(problem).cost,
        alpha=disk.alpha,
        m_d=disk.m_d,
        disk_gain_low=lo,
        disk_gain_high=hi,
        disk_phase_margin_deg=disk.phase_margin_deg,
        alpha_loop=tuple(d.alpha for d in loops),
        gain_margin_low=worst_low.gain_low,
        gain_margin_high=worst_high.gain_high,
        phase_margin_deg=worst_pm.phase_deg,
        gain_margin_low_freq=worst_low.freq_gain_low,
        gain_margin_high_freq=worst_high.freq_gain_high,
        phase_margin_freq=worst_pm.freq_phase,
        disk_margin_freq=disk.frequency,
        alpha_multiloop_low=disk.alpha,
        alpha_multiloop_high=high,
        alpha_multiloop_gap=disk.gap if multiloop else 0.0,
        alpha_multiloop_gap_reason=disk.gap_reason if multiloop else "",
        cost_mc=mc,
        cost_mc_halfwidth=hw,
        **facts,
    )


@dataclass(frozen=True)
class Reference:
    """The problem's optimal LQG controller as the scorer sees it: the reference every row carries.

    Attributes
    ----------
    cost : float
        ``J_LQG``, the optimal (delayed-form) LQG cost; ``cost_ratio`` is relative to it.
    m_d : float
        The optimal LQG controller's disk gain margin ``m_d`` at the plant input (scored by `score`).
    """

    cost: float
    m_d: float


_REFERENCES: dict[str, Reference] = {}


def lqg_reference(problem: "Problem") -> Reference:  # noqa: F821
    """The `Reference` of ``problem`` (cached per problem data): stored with every row so that the
    report draws the LQG lines and ratios without solving anything.

    Examples
    --------
    >>> import problems
    >>> ref = lqg_reference(problems.get("doyle"))
    >>> round(ref.m_d, 5)
    1.00065
    """
    key = problem.fingerprint()
    if key not in _REFERENCES:
        sol = lqg_solution(problem)
        _REFERENCES[key] = Reference(cost=float(sol.cost), m_d=float(score(problem, sol.controller).m_d))
    return _REFERENCES[key]
