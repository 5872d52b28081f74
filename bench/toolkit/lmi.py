"""LMI building blocks for full-order discrete-time output-feedback synthesis (cvxpy + Clarabel).

Change of variables of Scherer, Gahinet & Chilali, 'Multiobjective output-feedback control via
LMI optimization', IEEE TAC 42(7), 1997 (Section IV; written here for discrete time as in
Scherer & Weiland, 'Linear Matrix Inequalities in Control', lecture notes, Sec. 4.2). With the
closed-loop Lyapunov matrix partitioned as ``Xcl = [[Y, N], [N', *]]``,
``Xcl^-1 = [[X, M], [M', *]]`` and ``Pi1 = [[X, I], [M', 0]]``, the congruence by ``Pi1`` turns

* the discrete bounded-real lemma ``||T||_inf < gamma`` (with ``Acl'XclAcl - Xcl + ... < 0``)
  ``[[Xcl, Xcl Acl, Xcl Bcl, 0], [*, Xcl, 0, Ccl'], [*, *, gamma I, Dcl'], [*, *, *, gamma I]] > 0``
* and the discrete H2 bound ``||T||_2^2 < trace(Z)`` (``Xcl^-1`` above the controllability Gramian)
  ``[[Xcl, Xcl Acl, Xcl Bcl], [*, Xcl, 0], [*, *, I]] > 0``, ``[[Z, Ccl, Dcl], [*, Xcl^-1, 0], [*, *, I]] > 0``

into LMIs in ``X, Y, Ahat, Bhat, Chat, Dhat`` (the ``outer`` blocks below). Fixing ``Dhat = 0``
gives a strictly proper (delayed-form) controller, the benchmark's convention. The controller
is recovered from ``N M' = I - Y X`` (`reconstruct`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import cvxpy as cp
import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import SOLVER_FAILED, InvalidDataError, MethodError
from bench.kernel.generalized_plant import GeneralizedPlant
from bench.kernel.lti import hinf_norm

FORMS = ("delayed", "current")
#: Largest plant order at which the LMI route runs by default (``solver="auto"``'s cross-check, the mixed
#: design's default limit). The SDPs have O(n^2) variables and LMIs of size O(n): one H-infinity solve
#: took 1.3 s at order 4 (HE1) and 87 s at order 20 (CM1) on the 2-core reference machine, so a default
#: grid of 4-7 solves per plant stays in minutes only up to about order 10.
MAX_PLANT_ORDER = 10
#: Most memory an SDP may need before it is attempted: Clarabel stores the Hessian block of a
#: ``L x L`` semidefinite cone densely, ``d = L (L + 1)/2`` squared doubles (`sdp_bytes`). Order 120
#: (CM3) would need about 110 GB and abort the process; the limit leaves room for two workers on 24 GiB.
MAX_SDP_BYTES = 4 * 2**30


def sdp_bytes(cone_sizes: Sequence[int]) -> int:
    """Memory Clarabel needs for semidefinite cones of the given sizes ``L``: ``8 d^2`` bytes per cone,
    ``d = L (L + 1)/2`` (the dense Hessian block of the cone's scaling in its KKT system)."""
    return sum(8 * (L * (L + 1) // 2) ** 2 for L in cone_sizes)


def hinf_cone_sizes(P: GeneralizedPlant) -> tuple[int]:
    """The size of `hinf_constraint`'s LMI for ``P``: ``4 n + nw + nz``."""
    n, nw, _, nz, _ = P.sizes
    return (4 * n + nw + nz,)


def lmi_size_reason(P: GeneralizedPlant, what: str, cone_sizes: Sequence[int] | None = None) -> str | None:
    """Why an SDP of `hinf_constraint`'s shape (or of ``cone_sizes``) for ``P`` is not attempted: its
    memory (`sdp_bytes`) above `MAX_SDP_BYTES`. None when it fits."""
    need = sdp_bytes(hinf_cone_sizes(P) if cone_sizes is None else cone_sizes)
    if need <= MAX_SDP_BYTES:
        return None
    return (f"the {what} SDP at plant order {P.A.shape[0]} would need about {need / 2**30:.3g} GiB "
            f"(limit {MAX_SDP_BYTES / 2**30:g} GiB, bench.toolkit.lmi.MAX_SDP_BYTES)")


@dataclass
class LmiVariables:
    """The linearising variables (cvxpy expressions); ``Dh`` is a constant zero in the delayed form."""

    X: cp.Variable
    Y: cp.Variable
    Ah: cp.Variable
    Bh: cp.Variable
    Ch: cp.Variable
    Dh: Any
    form: str


def variables(P: GeneralizedPlant, form: str = "delayed") -> LmiVariables:
    """Fresh variables sized for ``P`` (``form``: ``"delayed"`` fixes ``Dhat = 0``)."""
    if form not in FORMS:
        raise InvalidDataError("form", f"must be one of {FORMS}, got {form!r}")
    n, m, p = P.A.shape[0], P.B2.shape[1], P.C2.shape[0]
    Dh = cp.Variable((m, p)) if form == "current" else np.zeros((m, p))
    return LmiVariables(X=cp.Variable((n, n), symmetric=True), Y=cp.Variable((n, n), symmetric=True),
                        Ah=cp.Variable((n, n)), Bh=cp.Variable((n, p)), Ch=cp.Variable((m, n)), Dh=Dh, form=form)


def outer(P: GeneralizedPlant, v: LmiVariables) -> tuple[Any, Any, Any, Any, Any]:
    """``Pi1' Xcl Pi1``, ``Pi1' Xcl Acl Pi1``, ``Pi1' Xcl Bcl``, ``Ccl Pi1``, ``Dcl`` as affine expressions.

    Raises
    ------
    InvalidDataError
        If ``P.D22 != 0``: the change of variables is linear only for ``D22 = 0``; synthesise for
        ``P.without_feedthrough()`` and shift the controller back (`bench.toolkit.hinf.hinf_synthesis`).
    """
    if np.any(P.D22):
        raise InvalidDataError("D22", "the LMI change of variables needs D22 = 0: synthesise for "
                               "P.without_feedthrough() and shift the controller (bench.hinf_synthesis does)")
    A, B1, B2, C1, C2 = P.A, P.B1, P.B2, P.C1, P.C2
    D11, D12, D21 = P.D11, P.D12, P.D21
    n = A.shape[0]
    eye = np.eye(n)
    XX = cp.bmat([[v.X, eye], [eye, v.Y]])
    AA = cp.bmat([[A @ v.X + B2 @ v.Ch, A + B2 @ v.Dh @ C2], [v.Ah, v.Y @ A + v.Bh @ C2]])
    BB = cp.bmat([[B1 + B2 @ v.Dh @ D21], [v.Y @ B1 + v.Bh @ D21]])
    CC = cp.hstack([C1 @ v.X + D12 @ v.Ch, C1 + D12 @ v.Dh @ C2])
    DD = D11 + D12 @ v.Dh @ D21
    return XX, AA, BB, CC, DD


def _sym(M: Any) -> Any:
    return 0.5 * (M + M.T)


def delta_scale(P: GeneralizedPlant) -> float:
    """``s = 1/sqrt(tau)`` with ``tau = ||A - I||_2`` clipped to ``[1e-8, 1]``: the weight of the
    delta-form blocks of `hinf_constraint` and `h2_constraint` (1 when ``A`` is not near the identity)."""
    n = P.A.shape[0]
    tau = float(np.linalg.norm(P.A - np.eye(n), 2)) if n else 1.0
    return 1.0 / math.sqrt(min(max(tau, 1e-8), 1.0))


def _lyapunov_blocks(XX: Any, AA: Any, s: float) -> tuple[Any, Any, Any]:
    """The first two diagonal blocks of the Lyapunov part ``[[XX, AA], [AA', XX]]`` after the congruence
    ``T = [[I, -s I], [0, s I]]`` (delta form): ``XX``, ``s (AA - XX)``, ``s^2 (2 XX - AA - AA')``.

    For a sampled plant with ``A = I + Ts A_delta`` and ``Ts`` small, ``XX`` and ``AA`` nearly cancel in the
    Schur complement ``XX - AA' XX^-1 AA``; after the congruence the second block is
    ``-s^2 Ts (X A_delta + A_delta' X) + O(Ts^2)``, of order 1 for ``s^2 ~ 1/Ts``, so the conic solver does
    not have to resolve a difference of nearly equal numbers (the delta-operator form of Middleton &
    Goodwin, 'Digital Control and Estimation: A Unified Approach', 1990). The LMI is the same set."""
    return XX, s * (AA - XX), s * s * (2 * XX - AA - AA.T)


def hinf_constraint(P: GeneralizedPlant, v: LmiVariables, gamma: Any, eps: float = 0.0,
                    delta: bool = True) -> list[Any]:
    """``||T_zw||_inf <= gamma`` for the closed loop of ``P`` (``gamma`` a float or scalar variable),
    in delta form (`_lyapunov_blocks`, with `delta_scale`) unless ``delta`` is False."""
    XX, AA, BB, CC, DD = outer(P, v)
    nw, nz, n2 = P.B1.shape[1], P.C1.shape[0], 2 * P.A.shape[0]
    s = delta_scale(P) if delta else None
    if s is None:
        M = cp.bmat([
            [XX, AA, BB, np.zeros((n2, nz))],
            [AA.T, XX, np.zeros((n2, nw)), CC.T],
            [BB.T, np.zeros((nw, n2)), gamma * np.eye(nw), DD.T],
            [np.zeros((nz, n2)), CC, DD, gamma * np.eye(nz)],
        ])
        return [_sym(M) >> eps * np.eye(M.shape[0])]
    M11, M12, M22 = _lyapunov_blocks(XX, AA, s)
    M = cp.bmat([
        [M11, M12, BB, np.zeros((n2, nz))],
        [M12.T, M22, -s * BB, s * CC.T],
        [BB.T, -s * BB.T, gamma * np.eye(nw), DD.T],
        [np.zeros((nz, n2)), s * CC, DD, gamma * np.eye(nz)],
    ])
    return [_sym(M) >> eps * np.eye(M.shape[0])]


def h2_constraint(P: GeneralizedPlant, v: LmiVariables, eps: float = 0.0,
                  delta: bool = True) -> tuple[list[Any], Any]:
    """Constraints and the bound ``trace(Z) >= ||T_zw||_2^2`` (the LQG cost for `h2_channel`), the
    Gramian LMI in delta form (`_lyapunov_blocks`) unless ``delta`` is False."""
    XX, AA, BB, CC, DD = outer(P, v)
    nw, nz, n2 = P.B1.shape[1], P.C1.shape[0], 2 * P.A.shape[0]
    Z = cp.Variable((nz, nz), symmetric=True)
    if delta:
        s = delta_scale(P)
        M11, M12, M22 = _lyapunov_blocks(XX, AA, s)
        M1 = cp.bmat([[M11, M12, BB], [M12.T, M22, -s * BB], [BB.T, -s * BB.T, np.eye(nw)]])
    else:
        M1 = cp.bmat([[XX, AA, BB], [AA.T, XX, np.zeros((n2, nw))], [BB.T, np.zeros((nw, n2)), np.eye(nw)]])
    M2 = cp.bmat([[Z, CC, DD], [CC.T, XX, np.zeros((n2, nw))], [DD.T, np.zeros((nw, n2)), np.eye(nw)]])
    return [_sym(M1) >> eps * np.eye(M1.shape[0]), _sym(M2) >> eps * np.eye(M2.shape[0])], cp.trace(Z)


def run_clarabel(problem: cp.Problem) -> None:
    """``problem.solve(solver=CLARABEL)`` without cvxpy's "may be inaccurate" warning: every caller
    checks ``problem.status`` itself and reports an inaccurate solve as such."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
        problem.solve(solver=cp.CLARABEL)


#: Solver statuses whose values are read and then certified by the closed loop (`certify_hinf`);
#: any other status (infeasible, unbounded, solver error) is a failure (cvxpy's ``SOLUTION_PRESENT``).
SOLUTION_STATUSES = tuple(cp.settings.SOLUTION_PRESENT)
#: Relative tolerance of the closed-loop certificate ``||T||_inf <= bound (1 + VERIFY_RTOL)``. The
#: exact norm (`bench.kernel.lti.hinf_norm`) is certified to 2e-10 relative; the rest absorbs the
#: conic solver's feasibility tolerance (Clarabel's default 1e-8, on problems scaled to gamma ~ 1).
#: Reconstructions at ``1.002 gamma_opt`` have come out 0.06-0.2% below the level on the built-in
#: problems, so the tolerance is not what makes them pass.
VERIFY_RTOL = 1e-6


@dataclass(frozen=True)
class GammaSolution:
    """Result of `min_gamma` (not yet certified: see `certify_hinf`).

    Attributes
    ----------
    gamma_opt : float
        The least ``gamma`` found (rescaled re-solve).
    gamma_used : float
        ``margin * gamma_opt``, the level at which the controller was reconstructed.
    controller : Controller
        The reconstructed controller.
    iterations : int
        Clarabel iterations of the three solves together.
    statuses : tuple of str
        cvxpy's status of each solve: gamma minimisation, rescaled re-solve, reconstruction.
    """

    gamma_opt: float
    gamma_used: float
    controller: Controller
    iterations: int
    statuses: tuple[str, str, str]

    @property
    def status(self) -> str:
        """The statuses as one string, e.g. ``"optimal_inaccurate, optimal, optimal"``."""
        return ", ".join(self.statuses)


def solve(problem: cp.Problem, what: str) -> tuple[int, str]:
    """Solve with Clarabel and return ``(iterations, status)``.

    Any status with a solution (``optimal``, ``optimal_inaccurate``, ``user_limit``) is returned for
    the caller to certify by the closed loop; the word of the solver is not the guarantee.

    Raises
    ------
    MethodError
        If Clarabel fails, or the status has no solution (infeasible, unbounded and their
        inaccurate variants).
    """
    try:
        run_clarabel(problem)
    except cp.error.SolverError as exc:
        raise MethodError(f"{what}: Clarabel failed ({exc})", verdict=SOLVER_FAILED) from exc
    if problem.status not in SOLUTION_STATUSES:
        raise MethodError(f"{what}: SDP status {problem.status!r} (no solution)", verdict=SOLVER_FAILED)
    stats = problem.solver_stats
    iters = int(stats.num_iters) if stats is not None and stats.num_iters is not None else 0
    return iters, str(problem.status)


def certify_hinf(P: GeneralizedPlant, controller: Controller, bound: float, status: str,
                 rtol: float = VERIFY_RTOL) -> float:
    """The exact closed-loop norm ``||T_zw||_inf`` of ``P`` with ``controller``, checked against ``bound``.

    Parameters
    ----------
    P : GeneralizedPlant
        The plant the controller is for (``D22`` included).
    controller : Controller
        The controller reading ``P``'s measurement ``y``.
    bound : float
        The level the SDP claims (``gamma_used``).
    status : str
        The solver's statuses, quoted in the error.
    rtol : float
        Accepted when the loop is stable and the norm is ``<= bound (1 + rtol)``.

    Returns
    -------
    float
        The norm (`bench.kernel.lti.hinf_norm`, certified to ``2e-10`` relative).

    Raises
    ------
    MethodError
        If the closed loop is unstable or its norm exceeds the bound, with the numbers.
    """
    cl = P.close(controller)
    rho = float(np.max(np.abs(np.linalg.eigvals(cl[0])))) if cl[0].size else 0.0
    if not rho < 1.0:
        raise MethodError(f"closed loop unstable (spectral radius {rho:.6g} >= 1) with the SDP's controller "
                          f"(status {status})", verdict=SOLVER_FAILED)
    norm = hinf_norm(*cl, P.dt).value
    if not norm <= bound * (1.0 + rtol):
        raise MethodError(f"closed-loop norm {norm:.6g} exceeds the SDP's bound {bound:.6g} (status {status})",
                          verdict=SOLVER_FAILED)
    return norm


def reconstruct(P: GeneralizedPlant, v: LmiVariables) -> Controller:
    """The controller ``(AK, BK, CK, DK)`` from solved variables (inverting the change of variables).

    ``N M' = I - Y X`` is split by an SVD (balanced factors); then ``DK = Dhat``,
    ``CK = (Chat - DK C2 X) M'^-1``, ``BK = N^-1 (Bhat - Y B2 DK)`` and
    ``AK = N^-1 (Ahat - N BK C2 X - Y B2 CK M' - Y (A + B2 DK C2) X) M'^-1``.
    """
    A, B2, C2 = P.A, P.B2, P.C2
    X, Y = _value(v.X), _value(v.Y)
    X, Y = 0.5 * (X + X.T), 0.5 * (Y + Y.T)
    Ah, Bh, Ch = _value(v.Ah), _value(v.Bh), _value(v.Ch)
    DK = _value(v.Dh) if isinstance(v.Dh, cp.Expression) else np.asarray(v.Dh, dtype=float)
    U, s, Vt = np.linalg.svd(np.eye(A.shape[0]) - Y @ X)
    if s[-1] <= 1e-12 * max(1.0, s[0]):
        raise MethodError("LMI reconstruction: I - Y X is singular (controller of reduced order needed)")
    N = U * np.sqrt(s)
    Mt = np.sqrt(s)[:, None] * Vt  # M'
    Ninv = (U / np.sqrt(s)).T
    Mtinv = Vt.T / np.sqrt(s)
    CK = (Ch - DK @ C2 @ X) @ Mtinv
    BK = Ninv @ (Bh - Y @ B2 @ DK)
    AK = Ninv @ (Ah - N @ BK @ C2 @ X - Y @ B2 @ CK @ Mt - Y @ (A + B2 @ DK @ C2) @ X) @ Mtinv
    return Controller(AK=AK, BK=BK, CK=CK, DK=DK, dt=P.dt)


def _value(expr: Any) -> np.ndarray:
    val = expr.value
    if val is None:
        raise MethodError("LMI reconstruction: the SDP returned no value")
    return np.atleast_2d(np.asarray(val, dtype=float))


def min_gamma(P: GeneralizedPlant, form: str = "delayed", *, margin: float = 1.002,
              extra: Any = None) -> GammaSolution:
    """Minimise ``gamma`` with ``||T_zw||_inf <= gamma`` and reconstruct a controller at ``margin * gamma``.

    Steps (numerical care): (1) minimise ``gamma``; (2) rescale the exogenous channels by
    ``1/sqrt(gamma_1)`` so that the optimum is near 1 and minimise again, which is what is
    reported; (3) solve the feasibility problem at ``margin * gamma_opt`` (strictly inside the
    feasible set, so well posed) and reconstruct. ``extra(P, v)`` may return further constraints on
    the variables (used by the mixed design). Inaccurate solves are kept: the caller certifies the
    controller by its closed loop (`certify_hinf`), whatever the statuses say.

    Parameters
    ----------
    P : GeneralizedPlant
        With ``D22 = 0`` (see `outer`).
    form : {"delayed", "current"}
        ``"delayed"`` fixes ``DK = 0``.
    margin : float
        Reconstruction level relative to ``gamma_opt``.

    Returns
    -------
    GammaSolution

    Raises
    ------
    MethodError
        If a solve fails or ends without a solution (`solve`), or ``gamma`` is not positive.
    """
    def _minimise(plant: GeneralizedPlant, what: str) -> tuple[float, int, str]:
        v = variables(plant, form)
        g = cp.Variable()
        cons = hinf_constraint(plant, v, g) + (extra(plant, v) if extra else [])
        prob = cp.Problem(cp.Minimize(g), cons)
        iters, status = solve(prob, what)
        if g.value is None:
            raise MethodError(f"{what}: the SDP returned no value (status {status!r})")
        return float(g.value), iters, status

    g1, it1, st1 = _minimise(P, "H-infinity LMI (gamma minimisation)")
    if not g1 > 0:
        raise MethodError(f"H-infinity LMI: non-positive gamma {g1!r}")
    s = 1.0 / np.sqrt(g1)
    Ps = P.scaled({"": s}, {"": s})
    g2, it2, st2 = _minimise(Ps, "H-infinity LMI (rescaled gamma minimisation)")
    if not g2 > 0:
        raise MethodError(f"H-infinity LMI: non-positive rescaled gamma {g2!r}")
    gamma_opt = g2 * g1
    v = variables(Ps, form)
    cons = hinf_constraint(Ps, v, margin * g2) + (extra(Ps, v) if extra else [])
    feasibility = cp.Problem(cp.Minimize(0), cons)
    it3, st3 = solve(feasibility, "H-infinity LMI (reconstruction at margin * gamma)")
    return GammaSolution(gamma_opt, margin * gamma_opt, reconstruct(Ps, v), it1 + it2 + it3, (st1, st2, st3))
