"""Shared LTI numerics: Lyapunov solves (single and batched), frequency responses, exact H-infinity norms.

Everything here is a pure function of matrices. Discrete-time systems are handled through the
bilinear map ``z = (1 + s) / (1 - s)``, which sends the unit circle onto the imaginary axis
(``z = e^{j theta}`` <-> ``s = j tan(theta / 2)``) and so preserves the H-infinity norm exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

# Batched Kronecker solves are used up to this order; beyond it, scipy's Bartels-Stewart per item.
_KRON_MAX_ORDER = 12


def dlyap(A: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Solve ``X = A X A' + W`` (discrete Lyapunov; ``A`` must be Schur). Symmetrised result."""
    X = scipy.linalg.solve_discrete_lyapunov(A, W)
    return 0.5 * (X + X.T)


def dlyap_batch(A: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Solve ``X_i = A_i X_i A_i' + W_i`` for a stack ``A`` of shape (N, n, n).

    Uses one batched linear solve of ``(I - A kron A) vec X = vec W`` for small ``n`` and
    `dlyap` per item otherwise. ``W`` may be (n, n) (shared) or (N, n, n).
    """
    A = np.asarray(A, dtype=float)
    N, n, _ = A.shape
    W = np.broadcast_to(np.asarray(W, dtype=float), (N, n, n))
    if n > _KRON_MAX_ORDER:
        return np.stack([dlyap(A[i], W[i]) for i in range(N)])
    kron = np.einsum("bij,bkl->bikjl", A, A).reshape(N, n * n, n * n)
    lhs = np.eye(n * n)[None] - kron
    X = np.linalg.solve(lhs, W.reshape(N, n * n, 1)).reshape(N, n, n)
    return 0.5 * (X + np.swapaxes(X, 1, 2))


def freqresp(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``G(p) = C (p I - A)^-1 B + D`` at complex points ``p`` (``s`` or ``z``); shape (len(p), ny, nu).

    All points are solved in one batched LAPACK call.
    """
    points = np.atleast_1d(np.asarray(points, dtype=complex))
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (points.size,) + D.shape).copy()
    # One batched solve over all points (a stack of (n, n) systems) is far cheaper than a Python loop.
    lhs = points[:, None, None] * np.eye(n)[None] - A[None].astype(complex)
    X = np.linalg.solve(lhs, np.broadcast_to(B.astype(complex), (points.size,) + B.shape))
    return C @ X + D


def bilinear_to_continuous(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, ...]:
    """Continuous realisation of ``G_c(s) = G_d((1 + s)/(1 - s))``; needs no eigenvalue of ``A`` at -1."""
    n = A.shape[0]
    M = np.linalg.inv(np.eye(n) + A)
    Ac = M @ (A - np.eye(n))
    Bc = np.sqrt(2.0) * M @ B
    Cc = np.sqrt(2.0) * C @ M
    Dc = D - C @ M @ B
    return Ac, Bc, Cc, Dc


@dataclass(frozen=True)
class HinfNorm:
    """An H-infinity norm and where it peaks.

    Attributes
    ----------
    value : float
        The norm (a lower bound within relative ``tol`` of the true value).
    frequency : float
        Peak frequency in rad/s (for discrete systems: in ``[0, pi/dt]``); ``inf`` at ``s = inf``.
    """

    value: float
    frequency: float


def hinf_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float | None = None,
              *, tol: float = 1e-10) -> HinfNorm:
    """Exact H-infinity norm of a stable system by the Boyd-Balakrishnan / Bruinsma-Steinbuch algorithm.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        Realisation; ``A`` must be Hurwitz (continuous) or Schur (discrete).
    dt : float, optional
        Sample time for a discrete system; ``None`` for continuous time.
    tol : float
        Relative gap between the returned lower bound and the certified upper bound.

    Returns
    -------
    HinfNorm
        ``value`` satisfies ``value <= ||G||_inf <= value * (1 + 2 tol)`` up to rounding in the
        Hamiltonian eigenvalues. The value is attained at ``frequency`` (it is a computed gain).

    Notes
    -----
    Bruinsma & Steinbuch, Systems & Control Letters 15 (1990) 287-293. For each trial level
    ``gamma`` the imaginary-axis eigenvalues of the Hamiltonian (Zhou, Doyle & Glover 1996,
    Lemma 4.7) give the frequencies where a singular value crosses ``gamma``; the gain at the
    interval midpoints raises the lower bound until no crossing remains.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1) if A.size else np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    D = np.atleast_2d(np.asarray(D, dtype=float))
    discrete = dt is not None
    if A.size == 0:
        return HinfNorm(float(np.linalg.norm(D, 2)), 0.0)
    Ac, Bc, Cc, Dc = bilinear_to_continuous(A, B, C, D) if discrete else (A, B, C, D)

    def gain(w: np.ndarray) -> np.ndarray:
        G = freqresp(Ac, Bc, Cc, Dc, 1j * w)
        return np.linalg.svd(G, compute_uv=False)[:, 0]

    # Starting bound: the gain at 0, infinity, a log grid and the pole frequencies (BS heuristic).
    poles = np.linalg.eigvals(Ac)
    cand = [0.0] + [abs(p) for p in poles if abs(p) > 0]
    cand += [abs(p.imag) for p in poles if abs(p.imag) > 0]
    span = np.array([abs(p) for p in poles if abs(p) > 0] or [1.0])
    grid = np.logspace(np.log10(span.min()) - 2, np.log10(span.max()) + 2, 200)
    w_try = np.concatenate([np.array(cand), grid])
    g_try = gain(w_try)
    i = int(np.argmax(g_try))
    lb, w_peak = float(g_try[i]), float(w_try[i])
    d_norm = float(np.linalg.norm(Dc, 2))
    if d_norm > lb:
        lb, w_peak = d_norm, np.inf
    if lb == 0.0:
        return HinfNorm(0.0, 0.0)
    for _ in range(100):
        gamma = (1.0 + 2.0 * tol) * lb
        R = gamma ** 2 * np.eye(Dc.shape[1]) - Dc.T @ Dc
        Rinv = np.linalg.inv(R)
        F = Ac + Bc @ Rinv @ Dc.T @ Cc
        H = np.block([[F, Bc @ Rinv @ Bc.T],
                      [-Cc.T @ (np.eye(Dc.shape[0]) + Dc @ Rinv @ Dc.T) @ Cc, -F.T]])
        eigs = np.linalg.eigvals(H)
        scale = max(1.0, np.max(np.abs(eigs)))
        on_axis = eigs[(np.abs(eigs.real) < 1e-8 * scale) & (eigs.imag >= 0)]
        w_cross = np.sort(on_axis.imag)
        if w_cross.size == 0:
            break
        # Midpoints between consecutive crossings (a lone crossing is tested at itself).
        mids = 0.5 * (w_cross[:-1] + w_cross[1:]) if w_cross.size > 1 else w_cross
        g_mid = gain(mids)
        j = int(np.argmax(g_mid))
        if g_mid[j] <= lb * (1.0 + 1e-15):
            break
        lb, w_peak = float(g_mid[j]), float(mids[j])
    if discrete:
        w_peak = 2.0 * np.arctan(w_peak) / dt if np.isfinite(w_peak) else np.pi / dt
    return HinfNorm(lb, w_peak)


def psd_factor(M: np.ndarray) -> np.ndarray:
    """``F`` with ``F F' = M`` for a symmetric PSD ``M`` (eigen-decomposition, so singular ``M`` is fine)."""
    vals, vecs = np.linalg.eigh(0.5 * (M + M.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def is_schur(A: np.ndarray, margin: float = 0.0) -> bool:
    """True when every eigenvalue of ``A`` has modulus below ``1 - margin``.

    A positive ``margin`` treats modes on the unit circle that rounding put just inside it (a
    sampled integrator has ``|z| = 1 - 2e-16``) as not stable.
    """
    return A.size == 0 or float(np.max(np.abs(np.linalg.eigvals(A)))) < 1.0 - margin
