"""Robustness margins at the plant input: disk margins and classical gain/phase margins.

Conventions (python-control's): the loop broken at the plant input is ``L = -K P`` with
negative feedback, ``S = (I + L)^-1``. The disk margin for skew ``sigma`` is
``alpha = 1 / ||S + (sigma - 1)/2 I||_inf`` (``sigma = 0``: symmetric, ``||S - I/2||``), the
seed's ``m_d = (2 + alpha) / (2 - alpha)`` and the disk phase margin ``2 atan(alpha / 2)``.
Norms are exact (`bench.kernel.lti.hinf_norm_of`): the norm ``g`` comes with the certificate
``g <= ||S + (sigma-1)/2 I||_inf <= g (1 + 2 tol)``, ``tol = 1e-10``, so a reported ``alpha = 1/g``
never exceeds the true one, nor any gridded value, by more than ``2e-10`` relative. Every
computation on one closed loop shares one Schur form of its state matrix
(`bench.kernel.lti.SchurSystem`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

from bench.kernel.lti import (
    SchurForm,
    SchurSystem,
    eigenvalues,
    hinf_norm_of,
    schur_system,
)


@dataclass(frozen=True)
class DiskMargin:
    """A disk margin and what it guarantees.

    Attributes
    ----------
    alpha : float
        Disk size; 0 for an unstable loop.
    skew : float
        Disk skew sigma.
    frequency : float
        Frequency (rad/s) of the worst case.
    """

    alpha: float
    skew: float = 0.0
    frequency: float = float("nan")

    @property
    def m_d(self) -> float:
        """The seed's symmetric disk gain margin ``(2 + alpha)/(2 - alpha)`` (inf for alpha >= 2)."""
        return disk_gain_range(self.alpha, self.skew)[1]

    @property
    def gain_range(self) -> tuple[float, float]:
        """Simultaneous gain variations ``[low, high]`` tolerated by the disk."""
        return disk_gain_range(self.alpha, self.skew)

    @property
    def phase_margin_deg(self) -> float:
        """Phase variation (degrees) tolerated by the disk."""
        return disk_phase_margin_deg(self.alpha, self.skew)


def alpha_of(m_d: float) -> float:
    """Disk size ``alpha = 2 (m_d - 1)/(m_d + 1)`` of the seed's symmetric gain margin ``m_d`` (2 for ``m_d = inf``).

    Examples
    --------
    >>> round(alpha_of(1.2), 6), round(m_d_of(alpha_of(1.2)), 12)
    (0.181818, 1.2)
    """
    return 2.0 if math.isinf(m_d) else 2.0 * (m_d - 1.0) / (m_d + 1.0)


def m_d_of(alpha: float) -> float:
    """Inverse of `alpha_of`: ``m_d = (2 + alpha)/(2 - alpha)`` (``inf`` for ``alpha >= 2``)."""
    return math.inf if alpha >= 2.0 else (2.0 + alpha) / (2.0 - alpha)


def disk_gain_range(alpha: float, skew: float = 0.0) -> tuple[float, float]:
    """Gain interval ``[(2 - a(1 - s))/(2 + a(1 + s)), (2 + a(1 - s))/(2 - a(1 + s))]`` of a disk.

    Follows Seiler, Packard & Gahinet, 'An introduction to disk margins', IEEE CSM 2020, eq. (9).
    """
    if alpha <= 0:
        return (1.0, 1.0)
    low = (2.0 - alpha * (1.0 - skew)) / (2.0 + alpha * (1.0 + skew))
    den = 2.0 - alpha * (1.0 + skew)
    high = (2.0 + alpha * (1.0 - skew)) / den if den > 0 else np.inf
    return (max(low, 0.0), high)


def disk_phase_margin_deg(alpha: float, skew: float = 0.0) -> float:
    """Disk-based phase margin in degrees (Seiler, Packard & Gahinet 2020, eq. (10)).

    For ``skew = 0`` this is ``2 atan(alpha / 2)``.
    """
    if alpha <= 0:
        return 0.0
    if skew == 0.0:
        return float(np.degrees(2.0 * np.arctan(alpha / 2.0)))
    lo, hi = disk_gain_range(alpha, skew)
    # The disk's boundary circle: centre c, radius r on the real axis through [lo, hi].
    hi = hi if np.isfinite(hi) else 1e12
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    if r >= c:  # disk contains 0 ... unbounded phase variation
        return 180.0
    cosang = (1.0 + c * c - r * r) / (2.0 * c)
    if abs(cosang) > 1.0:
        return 180.0 if c < 1 else 0.0
    return float(np.degrees(np.arccos(cosang)))


def sensitivity_disk_margin(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                            dt: float | None, skew: float = 0.0) -> DiskMargin:
    """Disk margin from a stable realisation of the sensitivity ``S`` (square)."""
    return sensitivity_margin(schur_system(SchurForm(A, dt), B, C, D), skew)


def sensitivity_margin(S: SchurSystem, skew: float = 0.0) -> DiskMargin:
    """Disk margin ``1/||S + (sigma-1)/2 I||_inf`` of a stable sensitivity held as a `SchurSystem`."""
    shift = 0.5 * (skew - 1.0) * np.eye(S.D.shape[0])
    norm = hinf_norm_of(S.with_feedthrough(S.D + shift))
    return DiskMargin(alpha=1.0 / norm.value if norm.value > 0 else np.inf, skew=skew,
                      frequency=float(norm.frequency))


def multiloop_disk_margin(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float | None,
                          skew: float = 0.0) -> DiskMargin:
    """All-channels-at-once disk margin, certified from below by constant diagonal scaling.

    ``alpha = 1 / min_d ||diag(d) (S + (sigma-1)/2 I) diag(d)^-1||_inf`` over positive ``d``. The
    scaled norm upper-bounds the structured singular value for independent complex perturbations of
    every channel, so this ``alpha`` is a guaranteed lower bound on the multiloop disk margin (and
    at least the unstructured ``1/||S + (sigma-1)/2 I||``).
    """
    return multiloop_margin(schur_system(SchurForm(A, dt), B, C, D), skew)


def multiloop_margin(S: SchurSystem, skew: float = 0.0, base: DiskMargin | None = None) -> DiskMargin:
    """`multiloop_disk_margin` of a sensitivity held as a `SchurSystem` (every scaling shares its
    Schur form); ``base`` is its unstructured `sensitivity_margin` when already known."""
    m = S.D.shape[0]
    base = base if base is not None else sensitivity_margin(S, skew)
    if m == 1:
        return base
    shifted = S.with_feedthrough(S.D + 0.5 * (skew - 1.0) * np.eye(m))

    def scaled(logd: np.ndarray) -> float:
        return hinf_norm_of(shifted.scaled(np.exp(np.concatenate([[0.0], logd]))), tol=1e-8).value

    # sigma_max(e^L M e^-L) is convex in the log-scaling L (Safonov 1982), and so is its sup over
    # frequency: one dimension -> bounded Brent, more -> Nelder-Mead, both from d = 1.
    if m == 2:
        res = scipy.optimize.minimize_scalar(lambda t: scaled(np.array([t])), bounds=(-12.0, 12.0),
                                             method="bounded", options={"xatol": 1e-7})
        x_best, f_best = np.array([res.x]), float(res.fun)
    else:
        res = scipy.optimize.minimize(scaled, np.zeros(m - 1), method="Nelder-Mead",
                                      options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 400 * m})
        x_best, f_best = res.x, float(res.fun)
    if f_best >= 1.0 / base.alpha:
        return base
    # Re-certify the optimum with the tight tolerance so the bound is exact for that scaling.
    norm = hinf_norm_of(shifted.scaled(np.exp(np.concatenate([[0.0], x_best]))))
    return DiskMargin(alpha=1.0 / norm.value, skew=skew, frequency=norm.frequency)


@dataclass(frozen=True)
class ClassicalMargins:
    """Classical margins of one SISO loop.

    ``gain_low``/``gain_high`` bound the real gains ``k`` (multiplying the loop) that keep it
    stable: ``0 <= gain_low <= 1 <= gain_high``; ``gain_low = 0`` and ``gain_high = inf`` mean no
    limit. ``phase_deg`` is the smallest |phase| change to instability at a gain crossover
    (``inf`` when ``|L| != 1`` everywhere). Frequencies in rad/s (``nan`` where no crossing).
    """

    gain_low: float
    gain_high: float
    phase_deg: float
    freq_gain_low: float
    freq_gain_high: float
    freq_phase: float


def classical_margins_from_sensitivity(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: float,
                                       dt: float | None) -> ClassicalMargins:
    """Gain and phase margins of the SISO loop ``L = 1/S - 1`` given a realisation of ``S``.

    ``S`` here is the sensitivity at one loop-breaking point with every other loop closed, so
    ``L`` is the loop-at-a-time loop transfer there. See `classical_margins`.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    return classical_margins(schur_system(SchurForm(A, dt), B, C, np.asarray(D, dtype=float).reshape(1, 1)))


def classical_margins(S: SchurSystem) -> ClassicalMargins:
    """Gain and phase margins of the SISO loop ``L = 1/S - 1``, ``S`` a stable SISO `SchurSystem`.

    Crossings are found exactly from ``S``'s continuous (bilinear) realisation ``(A, b, c, d)``.
    Since ``L = (1 - S)/S``, ``L(jw)`` is real exactly where ``S(jw)`` is, and ``|L(jw)| = 1``
    exactly where ``|1 - S| = |S|``, i.e. ``Re S(jw) = 1/2``. From
    ``(jw I - A)^-1 = -(A + jw I)(A^2 + w^2 I)^-1`` and ``mu = -w^2``:

    - ``Im S(jw) = w c (mu I - A^2)^-1 b``: phase crossovers are ``w = 0`` and the zeros on the
      negative real axis of ``(A^2, b, c, 0)``;
    - ``Re S(jw) - 1/2 = d - 1/2 + c A (mu I - A^2)^-1 b``: gain crossovers are the zeros on the
      negative real axis of ``(A^2, b, c A, d - 1/2)``;

    each the eigenvalues of one real n-by-n matrix (`_zeros`), where the equivalent imaginary-axis
    zeros of ``S(s) -+ S(-s)`` would need 2n-by-2n ones. A candidate whose ``L`` fails the crossing
    test (squaring costs accuracy at frequencies far below ``||A||``) is refined by Newton steps on
    ``Im S`` or ``Re S - 1/2`` before it is judged.
    """
    Ac, b, c, d_mat = S.continuous
    d = float(d_mat[0, 0])
    A2 = Ac @ Ac
    scale = max(1.0, float(np.max(np.abs(Ac)))) if Ac.size else 1.0
    w_phase = np.concatenate([[0.0], _negative_axis_roots(_zeros(A2, b, c, 0.0), scale)])
    w_gain = _negative_axis_roots(_zeros(A2, b, c @ Ac, d - 0.5), scale)
    L_phase, w_phase = _crossing_values(S, w_phase, _is_phase_crossing, np.imag, 0.0)
    L_gain, w_gain = _crossing_values(S, w_gain, _is_gain_crossing, np.real, 0.5)
    with np.errstate(divide="ignore"):
        DL = 1.0 / d - 1.0

    def to_rad_s(w: float) -> float:
        if S.dt is None:
            return w
        return 2.0 * np.arctan(w) / S.dt if np.isfinite(w) else np.pi / S.dt

    # Phase crossovers where L is real and negative: the loop is unstable for the gain k = -1/L.
    L_phase = np.append(L_phase, DL + 0j)
    w_phase = np.append(w_phase, np.inf)
    neg = _is_phase_crossing(L_phase) & (L_phase.real < 0)
    with np.errstate(divide="ignore"):
        k = -1.0 / L_phase.real
    # |L| -> inf at a pole on the axis (e.g. an integrator) gives k -> 0: no lower limit.
    low = neg & (k >= 1e-12) & (k <= 1.0)
    high = neg & (k > 1.0)
    k_low, w_low = (float(k[low].max()), float(w_phase[low][np.argmax(k[low])])) if low.any() else (0.0, np.nan)
    k_high, w_high = ((float(k[high].min()), float(w_phase[high][np.argmin(k[high])])) if high.any()
                      else (np.inf, np.nan))

    # Gain crossovers: the phase distance from -1 is |angle(-L)|.
    ok = _is_gain_crossing(L_gain)
    pm, w_pm = np.inf, np.nan
    if ok.any():
        dist = np.abs(np.degrees(np.angle(-L_gain[ok])))
        pm, w_pm = float(dist.min()), float(w_gain[ok][np.argmin(dist)])
    return ClassicalMargins(float(k_low), float(k_high), float(pm), float(to_rad_s(w_low)),
                            float(to_rad_s(w_high)), float(to_rad_s(w_pm)) if np.isfinite(w_pm) else np.nan)


def _is_phase_crossing(L: np.ndarray) -> np.ndarray:
    """``L`` finite and real to 1e-6 relative."""
    return np.isfinite(L) & (np.abs(L.imag) <= 1e-6 * np.maximum(1.0, np.abs(L)))


def _is_gain_crossing(L: np.ndarray) -> np.ndarray:
    """``|L| = 1`` to 1e-5."""
    return np.isfinite(L) & (np.abs(np.abs(L) - 1.0) < 1e-5)


def _crossing_values(S: SchurSystem, w: np.ndarray, is_crossing: Any, part: Any,
                     level: float) -> tuple[np.ndarray, np.ndarray]:
    """``L = 1/S - 1`` at the candidate frequencies ``w``, with up to three Newton steps on
    ``part(S(jw)) = level`` for the candidates that ``is_crossing`` rejects at first."""
    with np.errstate(divide="ignore", invalid="ignore"):
        L = 1.0 / S.response(w)[:, 0, 0] - 1.0
        bad = np.nonzero(~is_crossing(L) & (w > 0))[0]
        for _ in range(3 if bad.size else 0):
            G, dG = S.response_slope(w[bad])
            step = (part(G[:, 0, 0]) - level) / part(dG[:, 0, 0])
            w[bad] = np.abs(w[bad] - np.where(np.isfinite(step), step, 0.0))
            L[bad] = 1.0 / S.response(w[bad])[:, 0, 0] - 1.0
            bad = bad[~is_crossing(L[bad])]
            if not bad.size:
                break
    return L, w


def _negative_axis_roots(mu: np.ndarray, scale: float) -> np.ndarray:
    """``w = sqrt(-mu)`` for the ``mu`` on the negative real axis: ``mu = s^2`` with ``s = x + jw``
    and ``|x| < 1e-7 max(scale, |s|)`` (the imaginary-axis test applied to ``s``)."""
    r = np.sqrt(np.abs(mu))
    tol = 2e-7 * r * np.maximum(scale, r)
    keep = (np.abs(mu.imag) <= tol) & (mu.real <= tol)
    return np.sqrt(np.maximum(-mu[keep].real, 0.0))


def _zeros(A: np.ndarray, b: np.ndarray, c: np.ndarray, d: float) -> np.ndarray:
    """Finite zeros of the SISO system ``(A, b, c, d)``.

    With ``d != 0`` they are the eigenvalues of ``A - b c / d`` (the poles of the inverse system).
    With ``d = 0`` and ``c b != 0`` (relative degree one) they are the eigenvalues of the zero
    dynamics ``(I - b (c b)^-1 c) A`` other than one eigenvalue at 0, for which ``c`` is a left
    eigenvector (Isidori, Nonlinear Control Systems, 3rd ed. 1995, Sec. 4.3, linear case); callers
    treat 0 as a candidate anyway. When neither division is well conditioned, the generalised
    eigenvalues of the Rosenbrock pencil ``[[A, b], [c, d]] - s diag(I, 0)`` (QZ).
    """
    n = A.shape[0]
    if n == 0:
        return np.zeros(0, dtype=complex)
    size = float(np.linalg.norm(b) * np.linalg.norm(c))
    a_norm = max(float(np.max(np.abs(A))), 1e-300)
    cb = float((c @ b)[0, 0])
    if abs(d) * a_norm > 1e-6 * size:
        return eigenvalues(A - b @ (c / d))
    if abs(cb) > 1e-6 * size:
        return eigenvalues(A - b @ ((c @ A) / cb))
    big = np.block([[A, b], [c, np.array([[d]])]])
    E = np.zeros((n + 1, n + 1))
    E[:n, :n] = np.eye(n)
    zeros = scipy.linalg.eigvals(big, E)
    return zeros[np.isfinite(zeros)]


def disk_margin(L: Any, skew: float = 0.0) -> float:
    """Disk margin ``alpha`` of a SISO loop, computed exactly.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        The loop transfer function (negative-feedback convention), continuous or discrete.
    skew : float
        Disk skew sigma (0: symmetric, 1: ``S``-based, -1: ``T``-based).

    Returns
    -------
    float
        ``alpha = 1/||S + (sigma - 1)/2||_inf`` with ``S = 1/(1 + L)``; 0 if the closed loop is
        unstable. Compare with ``control.disk_margins(L, omega, skew)[0]``, which evaluates the
        same quantity on a frequency grid and so can only be larger.

    Examples
    --------
    >>> import control
    >>> from bench import disk_margin
    >>> round(disk_margin(control.tf([1], [1, 1])), 6)  # S = (s+1)/(s+2), peak |S - 1/2| = 1/2
    2.0
    """
    import control

    sys = control.ss(L)
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ValueError("L: disk_margin takes a SISO loop; got "
                         f"{sys.noutputs}x{sys.ninputs}")
    S = control.feedback(control.ss([], [], [], [[1.0]], sys.dt), sys)
    dt = sys.dt if sys.isdtime(strict=True) else None
    if dt is True:
        dt = 1.0
    A, B, C, D = (np.asarray(m, dtype=float) for m in (S.A, S.B, S.C, S.D))
    if A.size:
        eig = np.linalg.eigvals(A)
        unstable = np.any(np.abs(eig) >= 1.0) if dt is not None else np.any(eig.real >= 0)
        if unstable:
            return 0.0
    return sensitivity_disk_margin(A, B, C, D, dt, skew).alpha
