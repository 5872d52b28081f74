"""H-infinity synthesis for any discrete-time generalised plant, certified by its closed loop.

`hinf_synthesis` minimises the closed-loop norm ``||T_zw||_inf`` over full-order controllers with the
LMIs of `bench.toolkit.lmi` (change of variables of Scherer, Gahinet & Chilali, IEEE TAC 42(7), 1997;
the discrete bounded-real lemma in the form of Gahinet & Apkarian, 'A linear matrix inequality
approach to H-infinity control', IJRNC 4(4), 1994). A feedthrough ``D22 != 0`` is removed first by
loop shifting (Safonov, Limebeer & Chiang, IJC 50(6), 1989): the controller is designed for
``y - D22 u`` (`GeneralizedPlant.without_feedthrough`) and shifted back for ``y``
(`Controller.reading_measurement_with_feedthrough`). The result is accepted on its closed loop,
not on the solver's status: the returned controller is stable on the original plant and its exact
norm is at most the reconstruction level (`bench.toolkit.lmi.certify_hinf`).
"""

from __future__ import annotations

from dataclasses import dataclass

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidControllerError, MethodError
from bench.kernel.generalized_plant import GeneralizedPlant
from bench.toolkit import lmi
from bench.toolkit.generalized_plant import h2_balancing

#: Default controller form of `hinf_synthesis`: DK free, the standard H-infinity problem that
#: Riccati solvers (slycot ``sb10dd``, MATLAB's ``hinfsyn``) solve.
DEFAULT_FORM = "current"


@dataclass(frozen=True)
class HinfSynthesis:
    """A certified H-infinity design (`hinf_synthesis`).

    Attributes
    ----------
    gamma : float
        The least level the SDP found (``gamma_opt`` of `bench.toolkit.lmi.min_gamma`).
    gamma_used : float
        The level the controller was reconstructed at (``1.002 gamma``); the certificate's bound.
    controller : Controller
        For the plant's measurement ``y`` (``D22`` included).
    verified_norm : float
        Exact ``||T_zw||_inf`` of the original plant closed by ``controller``
        (`bench.kernel.lti.hinf_norm`); ``<= gamma_used (1 + tolerance)``.
    tolerance : float
        The certificate's relative tolerance (`bench.toolkit.lmi.VERIFY_RTOL`).
    solver_status : str
        The three solves' statuses and the certificate, e.g. ``"optimal, optimal_inaccurate, optimal, verified"``.
    statuses : tuple of str
        cvxpy's status of each solve: gamma minimisation, rescaled re-solve, reconstruction.
    iterations : int
        Clarabel iterations of the three solves together.
    form : str
        ``"current"`` (DK free) or ``"delayed"`` (DK = 0 before the shift).
    balanced : bool
        Whether the SDPs ran in H2-balanced coordinates (see `hinf_synthesis`).
    """

    gamma: float
    gamma_used: float
    controller: Controller
    verified_norm: float
    tolerance: float
    solver_status: str
    statuses: tuple[str, str, str]
    iterations: int
    form: str
    balanced: bool

    @property
    def converged(self) -> bool:
        """True when the rescaled re-solve and the reconstruction ended ``optimal`` (the first solve
        only sets the scaling; the result is certified either way)."""
        return all(s == "optimal" for s in self.statuses[1:])


def hinf_synthesis(plant: GeneralizedPlant, form: str = DEFAULT_FORM, *, balance: bool = True,
                   margin: float = 1.002) -> HinfSynthesis:
    """Full-order H-infinity controller for ``plant``, certified by the exact closed-loop norm.

    Parameters
    ----------
    plant : GeneralizedPlant
        Any discrete-time generalised plant; ``D22 != 0`` allowed. The usual conditions of output
        feedback H-infinity synthesis apply ((A, B2) stabilisable, (C2, A) detectable); the LMIs
        need no rank conditions on ``D12``, ``D21``.
    form : {"current", "delayed"}
        ``"current"`` (default): DK free, the standard problem (what ``sb10dd`` solves).
        ``"delayed"``: DK = 0 for the plant ``y - D22 u``, a strictly proper controller when ``D22 = 0``.
    balance : bool
        Solve the SDPs in conditioned state coordinates (`bench.toolkit.generalized_plant.h2_balancing`:
        diagonal balancing of ``A``, then the H2 Riccati balancing where the H2 Riccati equations have
        stabilising solutions). A state change leaves every transfer function, hence the controller,
        unchanged; without it Clarabel fails on plants with modes near the unit circle
        (spinning-satellite, boeing747-lateral, two-mass-spring) and on realisations scaled over many
        decades.
    margin : float
        The controller is reconstructed at ``margin * gamma`` (strictly feasible, so well posed).

    Returns
    -------
    HinfSynthesis

    Raises
    ------
    InvalidDataError
        If ``form`` is unknown.
    MethodError
        If a solve fails or ends without a solution, or the controller does not pass the
        certificate (unstable loop, or norm above ``gamma_used (1 + tolerance)``), with the numbers.

    Examples
    --------
    >>> import numpy as np
    >>> from bench import GeneralizedPlant, hinf_synthesis
    >>> P = GeneralizedPlant(A=[[1.1]], B1=[[1.0, 0.0]], B2=[[1.0]], C1=[[1.0], [0.0]], C2=[[1.0]],
    ...                      D11=np.zeros((2, 2)), D12=[[0.0], [1.0]], D21=[[0.0, 1.0]], D22=[[0.5]], dt=0.1)
    >>> res = hinf_synthesis(P)
    >>> bool(res.verified_norm <= res.gamma_used * (1 + res.tolerance)), res.solver_status.endswith("verified")
    (True, True)
    """
    shifted = plant.without_feedthrough()
    T = h2_balancing(shifted) if balance else None
    sol = lmi.min_gamma(shifted if T is None else shifted.transformed(T), form, margin=margin)
    try:
        controller = sol.controller.reading_measurement_with_feedthrough(plant.D22)
    except InvalidControllerError as exc:
        raise MethodError(f"H-infinity LMI: the controller cannot be shifted for D22 ({exc.reason}; "
                          f"status {sol.status})") from exc
    norm = lmi.certify_hinf(plant, controller, sol.gamma_used, sol.status)
    return HinfSynthesis(gamma=sol.gamma_opt, gamma_used=sol.gamma_used, controller=controller, verified_norm=norm,
                         tolerance=lmi.VERIFY_RTOL, solver_status=f"{sol.status}, verified", statuses=sol.statuses,
                         iterations=sol.iterations, form=form, balanced=T is not None)
