"""H-infinity synthesis for any discrete-time generalised plant, by two routes, certified by its closed loop.

`hinf_synthesis` minimises the closed-loop norm ``||T_zw||_inf`` over full-order controllers by

* the **Riccati route** (`bench.toolkit.hinf_riccati`): the bilinear map to continuous time, slycot's
  ``sb10fd`` in a gamma bisection, regularisation of singular problems; any order up to
  `bench.toolkit.hinf_riccati.MAX_ORDER`, seconds per design at order 100;
* the **LMI route** (`bench.toolkit.lmi`): change of variables of Scherer, Gahinet & Chilali, IEEE TAC
  42(7), 1997, with the discrete bounded-real lemma of Gahinet & Apkarian, IJRNC 4(4), 1994, solved by
  Clarabel; its SDP grows as O(n^4) in memory, so it runs only where `bench.toolkit.lmi.lmi_size_reason`
  allows.

``solver="auto"`` runs the Riccati route, and the LMI route beside it up to order
`bench.toolkit.lmi.MAX_PLANT_ORDER` as a cross-check; the design with the least certified norm is
returned, and ``routes`` says what each gave. A feedthrough ``D22 != 0`` is removed first by loop shifting
(Safonov, Limebeer & Chiang, IJC 50(6), 1989). Every route's result is accepted on its closed loop, not on
a solver's status: the returned controller is stable on the original plant and ``verified_norm`` is its
exact norm (`bench.kernel.lti.hinf_norm`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import CANNOT, SOLVER_FAILED, InvalidControllerError, InvalidDataError, MethodError
from bench.kernel.generalized_plant import GeneralizedPlant
from bench.toolkit import lmi
from bench.toolkit.generalized_plant import channel_balanced, h2_balancing, state_scale
from bench.toolkit.hinf_riccati import riccati_hinf

#: Default controller form of `hinf_synthesis`: DK free, the standard H-infinity problem that
#: Riccati solvers (slycot ``sb10dd``, MATLAB's ``hinfsyn``) solve.
DEFAULT_FORM = "current"
#: The routes `hinf_synthesis` takes: ``"auto"`` (Riccati, and the LMI as a cross-check where it is
#: cheap), ``"riccati"``, ``"lmi"``.
SOLVERS = ("auto", "riccati", "lmi")


@dataclass(frozen=True)
class HinfSynthesis:
    """A certified H-infinity design (`hinf_synthesis`).

    Attributes
    ----------
    gamma : float
        The route's least level: the SDP's ``gamma_opt`` (LMI) or the bisection's edge (Riccati).
        Not a certificate; ``verified_norm`` is.
    gamma_used : float
        The level the controller was built at (``1.002 gamma`` for the LMI).
    controller : Controller
        For the plant's measurement ``y`` (``D22`` included).
    verified_norm : float
        Exact ``||T_zw||_inf`` of the original plant closed by ``controller``
        (`bench.kernel.lti.hinf_norm`).
    tolerance : float
        The LMI certificate's relative tolerance (`bench.toolkit.lmi.VERIFY_RTOL`): an LMI design is
        accepted only with ``verified_norm <= gamma_used (1 + tolerance)``.
    solver_status : str
        The route taken and its statuses, ending in ``verified``; with ``auto``, the other route's outcome.
    statuses : tuple of str
        cvxpy's status of each LMI solve (gamma minimisation, rescaled re-solve, reconstruction); empty
        for the Riccati route.
    iterations : int
        Clarabel iterations (LMI) or ``sb10fd`` solves (Riccati).
    form : str
        ``"current"`` (DK free) or ``"delayed"`` (DK = 0 before the shift).
    balanced : bool
        Whether the LMI ran in H2-balanced coordinates (the Riccati route always balances ``A``).
    route : str
        ``"riccati"`` or ``"lmi"``: whose controller this is.
    routes : dict of str to str
        Each route tried and what it gave (``"verified norm 0.5791"`` or its error).
    regularisation : float
        The Riccati route's ``eps`` (0 when the plant was regular or the LMI's design was kept).
    """

    gamma: float
    gamma_used: float
    controller: Controller
    verified_norm: float
    tolerance: float
    solver_status: str
    statuses: tuple[str, ...]
    iterations: int
    form: str
    balanced: bool
    route: str = "lmi"
    routes: dict[str, str] = field(default_factory=dict)
    regularisation: float = 0.0

    @property
    def converged(self) -> bool:
        """True for the Riccati route, and for the LMI when the rescaled re-solve and the reconstruction
        ended ``optimal`` (the first solve only sets the scaling; the result is certified either way)."""
        return self.route == "riccati" or all(s == "optimal" for s in self.statuses[1:])


def hinf_synthesis(plant: GeneralizedPlant, form: str = DEFAULT_FORM, *, solver: str = "auto",
                   balance: bool = True, margin: float = 1.002) -> HinfSynthesis:
    """Full-order H-infinity controller for ``plant``, certified by the exact closed-loop norm.

    Parameters
    ----------
    plant : GeneralizedPlant
        Any discrete-time generalised plant; ``D22 != 0`` allowed. The usual conditions of output
        feedback H-infinity synthesis apply ((A, B2) stabilisable, (C2, A) detectable); neither route
        needs rank conditions on ``D12``, ``D21`` (the Riccati route regularises).
    form : {"current", "delayed"}
        ``"current"`` (default): DK free, the standard problem (what ``sb10dd`` solves).
        ``"delayed"``: DK = 0 for the plant ``y - D22 u``, a strictly proper controller when ``D22 = 0``.
    solver : {"auto", "riccati", "lmi"}
        The route (module docstring). ``"auto"`` returns the better certified design of the routes that
        answer, and fails only when both fail.
    balance : bool
        Solve the SDPs of the LMI route on a conditioned plant: `bench.toolkit.generalized_plant.h2_balancing`
        (diagonal balancing of ``A``, then the H2 Riccati balancing where the H2 Riccati equations have
        stabilising solutions), a scalar state scaling that weighs inputs against outputs (`state_scale`) and
        one factor between the exogenous channels and the rest (`channel_balanced`). None of these changes a
        closed-loop norm or the controller; without them Clarabel fails on plants with modes near the unit
        circle (spinning-satellite, boeing747-lateral, two-mass-spring), on realisations scaled over many
        decades and on sampled plants with small ``Ts`` (AC4, DIS1).
    margin : float
        The LMI's controller is reconstructed at ``margin * gamma`` (strictly feasible, so well posed).

    Returns
    -------
    HinfSynthesis

    Raises
    ------
    InvalidDataError
        If ``form`` or ``solver`` is unknown.
    MethodError
        With ``verdict`` ``"cannot"`` when the route asked for does not apply (the LMI's SDP above its
        size limit; the Riccati route above its order limit), otherwise ``"solver failed"`` with each
        route's reason: a solve failed or ended without a solution, or the controller did not pass its
        certificate (unstable loop, or an LMI norm above ``gamma_used (1 + tolerance)``).

    Examples
    --------
    >>> import numpy as np
    >>> from bench import GeneralizedPlant, hinf_synthesis
    >>> P = GeneralizedPlant(A=[[1.1]], B1=[[1.0, 0.0]], B2=[[1.0]], C1=[[1.0], [0.0]], C2=[[1.0]],
    ...                      D11=np.zeros((2, 2)), D12=[[0.0], [1.0]], D21=[[0.0, 1.0]], D22=[[0.5]], dt=0.1)
    >>> res = hinf_synthesis(P)
    >>> res.route, sorted(res.routes), res.solver_status.endswith("verified")
    ('riccati', ['lmi', 'riccati'], True)
    """
    if solver not in SOLVERS:
        raise InvalidDataError("solver", f"must be one of {SOLVERS}, got {solver!r}")
    n = plant.A.shape[0]
    wanted = {"auto": ("riccati", "lmi") if n <= lmi.MAX_PLANT_ORDER else ("riccati",),
              "riccati": ("riccati",), "lmi": ("lmi",)}[solver]
    designs: dict[str, HinfSynthesis] = {}
    outcomes: dict[str, str] = {}
    errors: dict[str, MethodError] = {}
    for route in wanted:
        try:
            designs[route] = _riccati(plant, form) if route == "riccati" else _lmi(plant, form, balance, margin)
            outcomes[route] = f"verified norm {designs[route].verified_norm:.6g}"
        except MethodError as exc:
            errors[route] = exc
            outcomes[route] = f"failed: {exc}"
    if not designs:
        verdict = CANNOT if all(e.verdict == CANNOT for e in errors.values()) else SOLVER_FAILED
        raise MethodError("; ".join(f"{route} route: {exc}" for route, exc in errors.items()), verdict=verdict)
    best = min(designs.values(), key=lambda d: d.verified_norm)
    others = [f"{route}: {text}" for route, text in outcomes.items() if route != best.route]
    status = best.solver_status + (f" (cross-check {'; '.join(others)})" if others else "")
    return dataclasses.replace(best, solver_status=status, routes=outcomes)


def _riccati(plant: GeneralizedPlant, form: str) -> HinfSynthesis:
    sol = riccati_hinf(plant, form)
    return HinfSynthesis(gamma=sol.edge, gamma_used=sol.level, controller=sol.controller,
                         verified_norm=sol.verified_norm, tolerance=lmi.VERIFY_RTOL, solver_status=sol.status,
                         statuses=(), iterations=sol.solves, form=form, balanced=False, route="riccati",
                         regularisation=sol.regularisation)


def _lmi(plant: GeneralizedPlant, form: str, balance: bool, margin: float) -> HinfSynthesis:
    shifted = plant.without_feedthrough()
    reason = lmi.lmi_size_reason(shifted, "H-infinity")
    if reason:
        raise MethodError(f"LMI route: {reason}", verdict=CANNOT)
    if balance:  # H2 balancing, then inputs against outputs and exogenous channels against the rest
        conditioned = shifted.transformed(h2_balancing(shifted))
        conditioned = channel_balanced(conditioned.transformed(state_scale(conditioned) * np.eye(shifted.A.shape[0])))
    else:
        conditioned = shifted
    sol = lmi.min_gamma(conditioned, form, margin=margin)
    try:
        controller = sol.controller.reading_measurement_with_feedthrough(plant.D22)
    except InvalidControllerError as exc:
        raise MethodError(f"H-infinity LMI: the controller cannot be shifted for D22 ({exc.reason}; "
                          f"status {sol.status})", verdict=SOLVER_FAILED) from exc
    norm = lmi.certify_hinf(plant, controller, sol.gamma_used, sol.status)
    return HinfSynthesis(gamma=sol.gamma_opt, gamma_used=sol.gamma_used, controller=controller, verified_norm=norm,
                         tolerance=lmi.VERIFY_RTOL, solver_status=f"lmi: {sol.status}, verified",
                         statuses=sol.statuses, iterations=sol.iterations, form=form, balanced=balance,
                         route="lmi")
