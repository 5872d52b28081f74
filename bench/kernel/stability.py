"""A closed-loop stability verdict with a certificate: the Stein (discrete Lyapunov) equation.

The eigenvalues of a computed Schur form are exact for a nearby matrix ``A + E``,
``||E|| ~ n u ||A||`` (backward stability of the QR algorithm), but for an eigenvalue of
multiplicity ``k`` in a non-normal cluster they can be off by ``(u ||A||)^(1/k)`` (a 16-fold
cluster: ~1e-3). So the verdict does not rest on ``max |lambda|``. It rests on ``P``, the computed
solution of ``P = A P A' + I``, and two facts checked with rounding bounds:

- **stable**: ``P > 0`` and ``Q = P - A P A' > 0`` (Lyapunov's theorem, discrete form); then every
  eigenvalue of ``A`` has ``|lambda|^2 <= 1 - lambda_min(Q) / lambda_max(P)``, a certified upper
  bound on the spectral radius;
- **unstable**: ``Q > 0`` and ``P`` has a negative eigenvalue; by the inertia theorem for the Stein
  equation ``A`` then has as many eigenvalues outside the unit circle as ``P`` has negative
  eigenvalues, and none on it (H. K. Wimmer, 'On the Ostrowski-Schneider inertia theorem',
  J. Math. Anal. Appl. 41, 1973; P. Lancaster & M. Tismenetsky, The Theory of Matrices, 2nd ed.,
  1985, Sec. 13.2).

``P`` need not solve the equation exactly: any symmetric ``P`` with those properties is a proof, so
only the check is done with care. A badly scaled ``A`` (a controller realised with states of very
different sizes: ``||A|| ~ 1e5`` with a balanced norm of 10) makes the rounding bound useless; where the
first attempt proves nothing, it is repeated on ``D^-1 A D`` with ``D`` the diagonal of powers of 2
that balances ``A`` (LAPACK ``gebal``, exact in binary arithmetic, the same eigenvalues). ``fl(P - A P A')`` differs from ``P - A P A'`` elementwise by at
most ``gamma_{2n+1} (|P| + |A| |P| |A'|)`` (``gamma_k = k u / (1 - k u)``, Higham, Accuracy and
Stability of Numerical Algorithms, 2nd ed., 2002, Sec. 3.5), bounded in norm by its Frobenius
norm; a symmetric eigenvalue solver returns the eigenvalues of a matrix within
``EIGENVALUE_ERROR n u ||.||_F`` of its input. A loop where neither fact survives its bound
(``rho`` within rounding of 1, or a Stein solution too large to check) is ``uncertified``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import scipy.linalg

from bench.kernel.lti import SchurForm, dlyap_schur

#: Unit roundoff of IEEE double precision.
_U = float(np.finfo(float).eps) / 2.0
#: Safety factor on the symmetric eigensolver's backward error ``n u ||M||_F`` (LAPACK's bound
#: carries a modest constant; this is generous).
EIGENVALUE_ERROR = 10.0

Verdict = Literal["stable", "unstable", "uncertified"]


@dataclass(frozen=True)
class StabilityCertificate:
    """The verdict on a closed-loop state matrix ``A`` and what proves it.

    Attributes
    ----------
    verdict : {"stable", "unstable", "uncertified"}
        ``stable``/``unstable``: proved as the module says; ``uncertified``: neither proof holds
        after its rounding bound.
    spectral_radius : float
        ``max |T_ii|`` of the computed Schur form: exactly the spectral radius of some ``A + E``
        with ``||E|| ~ n u ||A||``, not necessarily of ``A`` to more than ``(u ||A||)^(1/k)`` for a
        ``k``-fold eigenvalue.
    radius_bound : float
        Certified upper bound on the spectral radius of ``A`` (``stable`` only; ``nan`` otherwise).
    residual : float
        ``||fl(P - A P A') - I||_2`` of the computed Stein solution (``inf`` where none was found).
    q_min : float
        Certified lower bound on ``lambda_min(P - A P A')``: the proof needs it positive.
    p_min : float
        Computed ``lambda_min(P)``; ``p_error`` is its rounding bound.
    p_error : float
        The bound ``EIGENVALUE_ERROR n u ||P||_F`` within which ``p_min`` is known.
    balanced : bool
        The proof is on the balanced matrix ``D^-1 A D`` (see the module notes).
    """

    verdict: Verdict
    spectral_radius: float
    radius_bound: float = math.nan
    residual: float = math.inf
    q_min: float = -math.inf
    p_min: float = math.nan
    p_error: float = math.nan
    balanced: bool = False

    @property
    def certified(self) -> bool:
        """True when the verdict is proved (``stable`` or ``unstable``)."""
        return self.verdict != "uncertified"

    @property
    def stable(self) -> bool:
        """The verdict to act on: proved stable, or unproved with ``spectral_radius < 1``."""
        return self.verdict == "stable" or (self.verdict == "uncertified" and self.spectral_radius < 1.0)


def certify_stability(form: SchurForm) -> StabilityCertificate:
    """Prove ``form``'s (discrete-time) state matrix stable or unstable through the Stein equation.

    Parameters
    ----------
    form : SchurForm
        The Schur form of the closed-loop state matrix ``A`` (reused for the Stein solve).

    Returns
    -------
    StabilityCertificate

    Examples
    --------
    A Jordan block at 0.99 with a large coupling: stable, with a certified radius bound above 0.99.

    >>> import numpy as np
    >>> c = certify_stability(SchurForm(np.array([[0.99, 50.0], [0.0, 0.99]]), 1.0))
    >>> c.verdict, 0.99 <= c.radius_bound < 1.0
    ('stable', True)
    >>> certify_stability(SchurForm(np.array([[1.01, 1.0], [0.0, 0.5]]), 1.0)).verdict
    'unstable'
    """
    rho = form.spectral_radius
    if form.order == 0:
        return StabilityCertificate("stable", 0.0, radius_bound=0.0, residual=0.0, q_min=1.0, p_min=1.0, p_error=0.0)
    first = _stein_proof(form, rho)
    if first.certified:
        return first
    balanced, _ = scipy.linalg.matrix_balance(form.A, permute=False, separate=True)
    if np.array_equal(balanced, form.A):
        return first
    second = _stein_proof(SchurForm(balanced, form.dt), rho)
    return replace(second, balanced=True) if second.certified else first


def _stein_proof(form: SchurForm, rho: float) -> StabilityCertificate:
    """The certificate from ``form``'s own Stein solution (``rho``: the spectral radius reported)."""
    n = form.order
    A = form.A
    with np.errstate(all="ignore"):
        try:
            P = dlyap_schur(form, np.eye(n))
        except (np.linalg.LinAlgError, ValueError):
            return StabilityCertificate("uncertified", rho)
        if not np.all(np.isfinite(P)):
            return StabilityCertificate("uncertified", rho)
        Q = P - A @ P @ A.T
        Q = 0.5 * (Q + Q.T)
        absA = np.abs(A)
        gamma = (2 * n + 1) * _U / (1.0 - (2 * n + 1) * _U)
        q_error = (gamma * float(np.linalg.norm(np.abs(P) + absA @ np.abs(P) @ absA.T))
                   + EIGENVALUE_ERROR * n * _U * float(np.linalg.norm(Q)))
        q_eig = np.linalg.eigvalsh(Q)
        p_eig = np.linalg.eigvalsh(P)
    if not (np.all(np.isfinite(q_eig)) and np.all(np.isfinite(p_eig)) and math.isfinite(q_error)):
        return StabilityCertificate("uncertified", rho)
    residual = float(np.max(np.abs(q_eig - 1.0)))
    q_min = float(q_eig[0]) - q_error
    p_error = EIGENVALUE_ERROR * n * _U * float(np.linalg.norm(P))
    p_min, p_max = float(p_eig[0]), float(p_eig[-1]) + p_error
    facts = dict(residual=residual, q_min=q_min, p_min=p_min, p_error=p_error)
    if q_min > 0.0 and p_min - p_error > 0.0:
        bound = min(1.0, math.sqrt(max(0.0, 1.0 - q_min / p_max)) * (1.0 + 4.0 * _U))
        return StabilityCertificate("stable", rho, radius_bound=bound, **facts)
    if q_min > 0.0 and p_min + p_error < 0.0:
        return StabilityCertificate("unstable", rho, **facts)
    return StabilityCertificate("uncertified", rho, **facts)
