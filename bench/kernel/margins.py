"""Robustness margins at the plant input: disk margins and classical gain/phase margins.

Conventions (python-control's): the loop broken at the plant input is ``L = -K P`` with
negative feedback, ``S = (I + L)^-1``. The disk margin for skew ``sigma`` is
``alpha = 1 / ||S + (sigma - 1)/2 I||_inf`` (``sigma = 0``: symmetric, ``||S - I/2||``), the
seed's ``m_d = (2 + alpha) / (2 - alpha)`` and the disk phase margin ``2 atan(alpha / 2)``.
Norms are exact (`bench.kernel.lti.hinf_norm`), so a reported ``alpha`` never exceeds the true one by
more than the norm's ``1e-10`` relative certificate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

from bench.kernel.lti import bilinear_to_continuous, freqresp, hinf_norm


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
    shift = 0.5 * (skew - 1.0) * np.eye(D.shape[0])
    norm = hinf_norm(A, B, C, D + shift, dt)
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
    m = D.shape[0]
    base = sensitivity_disk_margin(A, B, C, D, dt, skew)
    if m == 1:
        return base
    shift = 0.5 * (skew - 1.0) * np.eye(m)

    def scaled(logd: np.ndarray) -> float:
        d = np.exp(np.concatenate([[0.0], logd]))
        return hinf_norm(A, B * (1.0 / d)[None, :], d[:, None] * C, d[:, None] * (D + shift) / d[None, :], dt,
                         tol=1e-8).value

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
    d = np.exp(np.concatenate([[0.0], x_best]))
    norm = hinf_norm(A, B * (1.0 / d)[None, :], d[:, None] * C, d[:, None] * (D + shift) / d[None, :], dt)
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
    ``L`` is the loop-at-a-time loop transfer there. Crossings are found exactly: gain crossovers
    are the imaginary-axis eigenvalues of the Hamiltonian of ``L`` at level 1, phase crossovers
    the imaginary-axis zeros of ``L(s) - L(-s)``; discrete loops are mapped by the bilinear map.
    """
    D = float(np.asarray(D).reshape(()))
    A, B, C = np.atleast_2d(A), np.asarray(B).reshape(-1, 1), np.asarray(C).reshape(1, -1)
    if dt is not None:
        A, B, C, Dm = bilinear_to_continuous(A, B, C, np.array([[D]]))
        D = float(Dm[0, 0])
    # L = S^-1 - 1 = (A - B C / D, B / D, -C / D, 1/D - 1)
    AL = A - B @ C / D
    BL = B / D
    CL = -C / D
    DL = 1.0 / D - 1.0
    n = AL.shape[0]

    def L_at(w: np.ndarray) -> np.ndarray:
        return freqresp(AL, BL, CL, np.array([[DL]]), 1j * np.atleast_1d(w))[:, 0, 0]

    def to_rad_s(w: float) -> float:
        if dt is None:
            return w
        return 2.0 * np.arctan(w) / dt if np.isfinite(w) else np.pi / dt

    # Phase crossovers: zeros of L(s) - L(-s) = CL (sI - AL)^-1 BL + CL (sI + AL)^-1 BL.
    Ap = scipy.linalg.block_diag(AL, -AL)
    Bp = np.vstack([BL, BL])
    Cp = np.hstack([CL, CL])
    big = np.block([[Ap, Bp], [Cp, np.zeros((1, 1))]])
    Emat = scipy.linalg.block_diag(np.eye(2 * n), np.zeros((1, 1)))
    zeros = scipy.linalg.eigvals(big, Emat)
    zeros = zeros[np.isfinite(zeros)]
    scale = max(1.0, np.max(np.abs(AL)) if n else 1.0)
    w_phase = [abs(z.imag) for z in zeros if abs(z.real) < 1e-7 * max(scale, abs(z))]
    w_phase = np.unique(np.concatenate([[0.0], np.asarray(w_phase, dtype=float)]))
    Lw = L_at(w_phase)
    lows, highs = [(0.0, np.nan)], [(np.inf, np.nan)]
    cands = list(zip(Lw, w_phase)) + [(DL + 0j, np.inf)]
    for val, w in cands:
        if abs(val.imag) > 1e-6 * max(1.0, abs(val)) or val.real >= 0 or not np.isfinite(val.real):
            continue
        k = -1.0 / val.real
        if k < 1e-12:  # |L| -> inf at a pole on the axis (e.g. an integrator): no lower limit
            continue
        (highs if k > 1.0 else lows).append((k, w))
    k_low, w_low = max(lows, key=lambda t: t[0])
    k_high, w_high = min(highs, key=lambda t: t[0])

    # Gain crossovers: Hamiltonian of L at gamma = 1 (|L(jw)| = 1).
    pm, w_pm = np.inf, np.nan
    if abs(abs(DL) - 1.0) > 1e-12:
        R = np.array([[1.0 - DL * DL]])
        Rinv = np.linalg.inv(R)
        F = AL + BL @ Rinv * DL @ CL
        H = np.block([[F, BL @ Rinv @ BL.T], [-CL.T @ (1.0 + DL * Rinv * DL) @ CL, -F.T]])
        eigs = np.linalg.eigvals(H)
        sc = max(1.0, np.max(np.abs(eigs)))
        w_gain = np.unique(np.abs(eigs[np.abs(eigs.real) < 1e-7 * sc].imag))
        if w_gain.size:
            vals = L_at(w_gain)
            ok = np.abs(np.abs(vals) - 1.0) < 1e-5
            for val, w in zip(vals[ok], w_gain[ok]):
                # phase distance from -1: |angle(L) - 180|
                dist = abs(np.degrees(np.angle(-val)))
                if dist < pm:
                    pm, w_pm = dist, w
    return ClassicalMargins(float(k_low), float(k_high), float(pm), float(to_rad_s(w_low)),
                            float(to_rad_s(w_high)), float(to_rad_s(w_pm)) if np.isfinite(w_pm) else np.nan)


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
