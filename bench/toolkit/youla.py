"""Youla (Q) parametrisation of every stabilising controller, with closed-loop maps affine in ``Q``.

Central controller
------------------
For a generalised plant (`bench.toolkit.generalized_plant.GeneralizedPlant`, ``D22 = 0``) and any
gains ``F``, ``H`` with ``A - B2 F`` and ``A - H C2`` Schur (the LQR and Kalman predictor gains of
LQG by default, docs/conventions.md), the observer-based controller with a Youla parameter ``Q``
(a stable transfer function, not the state weight)::

    xh+ = A xh + B2 u + H r,    r = y - C2 xh,    u = -F xh + Q r

stabilises the plant for every stable ``Q``, and every stabilising controller arises this way
(Youla, Jabr & Bongiorno 1976; Zhou, Doyle & Glover, *Robust and Optimal Control*, 1996, Thm 12.8,
discrete time alike). ``Q`` strictly proper gives a strictly proper (delayed) controller. With
``e = x - xh`` the loop is::

    e+ = (A - H C2) e + (B1 - H D21) w,      r = C2 e + D21 w                          (T3: w -> r)
    x+ = (A - B2 F) x + B2 F e + B2 Q r + B1 w,
    z  = (C1 - D12 F) x + D12 F e + D12 Q r + D11 w                                   (T2: Q r -> z)

so ``T_zw(Q) = T1 + T2 Q T3`` with ``T1`` the central loop (`YoulaMaps`): affine in ``Q``.

Finite basis
------------
``Q(z) = sum_k Q_k phi_k(z)`` over the real-pole Takenaka-Malmquist functions
``phi_k(z) = sqrt(1 - a_k^2)/(z - a_k) prod_{j<k} (1 - a_j z)/(z - a_j)`` (`Basis`; Heuberger, Van den
Hof & Wahlberg, *Modelling and Identification with Rational Orthogonal Basis Functions*, Springer
2005, Ch. 2): orthonormal in H2, and nested (the first ``N`` functions of a longer list are the
shorter list). All ``a_k = 0`` is the finite impulse response ``z^-k``; all equal ``a`` is the
Laguerre basis. The current form adds a constant ``phi_0 = 1`` (a feedthrough ``Q_0``). The
coefficients are stacked as ``q = [vec Q_0; vec Q_1; ...]`` (``vec`` column-major).

Exact quadratic cost
--------------------
``vec(T2 Q_k T3) = (T3^T kron T2) vec Q_k``, so ``vec T(q) = vec T1 + G q`` with the fixed stable
system ``G = (I kron T2)(T3^T kron I_m)(Phi^T kron I_pm)`` and the squared H2 norm is the quadratic
``J(q) = j0 + 2 d'q + q' Hq q`` whose coefficients are the blocks of the input Gram matrix
``D'D + B' Wo B`` of the system ``[G, vec T1]`` (one discrete Lyapunov equation for its
observability Gramian ``Wo``; `h2_quadratic`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError
from bench.kernel.lti import dlyap, freqresp, is_schur
from bench.toolkit.generalized_plant import GeneralizedPlant

Realisation = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Basis:
    """Real-pole Takenaka-Malmquist basis ``phi_1..phi_N`` (plus ``phi_0 = 1`` in the current form).

    Attributes
    ----------
    poles : tuple of float
        ``a_1..a_N`` in ``[0, 1)`` (all zero: FIR; all equal: Laguerre).
    current : bool
        Include the constant function (``Q_0``, a controller feedthrough).
    """

    poles: tuple[float, ...]
    current: bool = False

    def __post_init__(self) -> None:
        a = np.asarray(self.poles, dtype=float)
        if a.ndim != 1 or a.size == 0:
            raise InvalidDataError("poles", f"need at least one basis pole, got {self.poles!r}")
        if not np.all((a >= 0.0) & (a < 1.0)):
            raise InvalidDataError("poles", f"basis poles must lie in [0, 1), got {a.tolist()}")

    @property
    def size(self) -> int:
        """Number of basis functions (``N``, plus one in the current form)."""
        return len(self.poles) + int(self.current)

    def realisation(self) -> Realisation:
        """``(A, B, C, D)`` of the column ``Phi(z) = [phi_0;] phi_1 .. phi_N`` (state ``N``, one input).

        Section ``k`` has one state ``x_k = phi_k r``, driven by ``psi_k = prod_{j<k} G_j r`` with the
        all-pass ``G_j = (1 - a_j z)/(z - a_j) = -a_j + (1 - a_j^2)/(z - a_j)``:
        ``x_k+ = a_k x_k + sqrt(1 - a_k^2) psi_k`` and ``psi_{k+1} = sqrt(1 - a_k^2) x_k - a_k psi_k``.
        """
        a = np.asarray(self.poles, dtype=float)
        n = a.size
        A, B = np.zeros((n, n)), np.zeros((n, 1))
        c, d = np.zeros(n), 1.0  # psi_k = c' x + d r
        for k in range(n):
            s = np.sqrt(1.0 - a[k] ** 2)
            A[k] = s * c
            A[k, k] += a[k]
            B[k, 0] = s * d
            c = -a[k] * c
            c[k] += s
            d = -a[k] * d
        C, D = np.eye(n), np.zeros((n, 1))
        if self.current:
            C = np.vstack([np.zeros((1, n)), C])
            D = np.vstack([np.ones((1, 1)), D])
        return A, B, C, D

    def response(self, points: np.ndarray) -> np.ndarray:
        """``Phi`` at complex ``points``: shape ``(len(points), size)``."""
        return freqresp(*self.realisation(), points)[:, :, 0]


def laguerre(n: int, pole: float, current: bool = False) -> Basis:
    """``n`` Laguerre functions with pole ``pole`` (``pole = 0``: the FIR ``z^-1 .. z^-n``)."""
    if int(n) != n or n < 1:
        raise InvalidDataError("n", f"the basis needs a positive integer length, got {n!r}")
    return Basis(poles=(float(pole),) * int(n), current=current)


@dataclass(frozen=True)
class YoulaMaps:
    """``T(Q) = T1 + T2 Q T3`` of one generalised-plant channel around a central controller."""

    T1: Realisation
    T2: Realisation
    T3: Realisation
    dt: float

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """``(n_z, n_w, m, p)``: outputs and inputs of the channel, rows and columns of ``Q``."""
        return self.T1[2].shape[0], self.T1[1].shape[1], self.T2[1].shape[1], self.T3[2].shape[0]


def youla_maps(P: GeneralizedPlant, F: np.ndarray, H: np.ndarray) -> YoulaMaps:
    """The affine closed-loop maps of ``P`` around the central controller with gains ``F``, ``H``.

    Raises
    ------
    InvalidDataError
        Naming ``F`` or ``H`` when ``A - B2 F`` or ``A - H C2`` is not Schur (the central
        controller must stabilise for the parametrisation to hold).
    """
    A, B1, B2, C1, C2, D11, D12, D21 = P.A, P.B1, P.B2, P.C1, P.C2, P.D11, P.D12, P.D21
    AF, AH = A - B2 @ F, A - H @ C2
    if not is_schur(AF):
        raise InvalidDataError("F", "A - B2 F must be Schur (the central state feedback must stabilise)")
    if not is_schur(AH):
        raise InvalidDataError("H", "A - H C2 must be Schur (the central observer must be stable)")
    n = A.shape[0]
    A1 = np.block([[AF, B2 @ F], [np.zeros((n, n)), AH]])
    T1 = (A1, np.vstack([B1, B1 - H @ D21]), np.hstack([C1 - D12 @ F, D12 @ F]), D11)
    T2 = (AF, B2, C1 - D12 @ F, D12)
    T3 = (AH, B1 - H @ D21, C2, D21)
    return YoulaMaps(T1=T1, T2=T2, T3=T3, dt=P.dt)


def _kron_identity_left(r: int, G: Realisation) -> Realisation:
    """``I_r kron G``."""
    I = np.eye(r)
    return tuple(np.kron(I, M) for M in G)  # type: ignore[return-value]


def _kron_identity_right(G: Realisation, r: int) -> Realisation:
    """``G kron I_r``."""
    I = np.eye(r)
    return tuple(np.kron(M, I) for M in G)  # type: ignore[return-value]


def _transpose(G: Realisation) -> Realisation:
    A, B, C, D = G
    return A.T, C.T, B.T, D.T


def _series(first: Realisation, second: Realisation) -> Realisation:
    """``second(first(u))``."""
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    A = np.block([[A1, np.zeros((A1.shape[0], A2.shape[0]))], [B2 @ C1, A2]])
    return A, np.vstack([B1, B2 @ D1]), np.hstack([D2 @ C1, C2]), D2 @ D1


def _vec_columns(G: Realisation) -> Realisation:
    """The one-input system ``vec G(z)`` (columns of ``G`` stacked)."""
    A, B, C, D = G
    k = B.shape[1]
    Bv = np.zeros((k * A.shape[0], 1))
    for j in range(k):
        Bv[j * A.shape[0]:(j + 1) * A.shape[0], 0] = B[:, j]
    return np.kron(np.eye(k), A), Bv, np.kron(np.eye(k), C), D.reshape(-1, 1, order="F")


def coefficient_system(maps: YoulaMaps, basis: Basis) -> Realisation:
    """``G`` with ``vec(T(q) - T1) = G q``: ``(I kron T2)(T3^T kron I_m)(Phi^T kron I_pm)``."""
    n_z, n_w, m, p = maps.shape
    phi_row = _transpose(basis.realisation())
    G = _kron_identity_right(phi_row, p * m)
    G = _series(G, _kron_identity_right(_transpose(maps.T3), m))
    return _series(G, _kron_identity_left(n_w, maps.T2))


@dataclass(frozen=True)
class QuadraticCost:
    """``J(q) = j0 + 2 d'q + q' Hq q``: the exact squared H2 norm of ``T(q)``."""

    j0: float
    d: np.ndarray
    Hq: np.ndarray

    def __call__(self, q: np.ndarray) -> float:
        q = np.asarray(q, dtype=float)
        return float(self.j0 + 2.0 * self.d @ q + q @ self.Hq @ q)

    def least_squares(self, rel_cut: float = 1e-13) -> tuple[np.ndarray, np.ndarray, float]:
        """``(R, c, floor)`` with ``J(q) = floor + ||R q + c||^2`` (``Hq = R'R`` by eigendecomposition;
        eigenvalues below ``rel_cut`` times the largest are dropped, and with them the part of ``d``
        outside the range, which is zero in exact arithmetic)."""
        lam, V = np.linalg.eigh(0.5 * (self.Hq + self.Hq.T))
        keep = lam > rel_cut * max(lam.max(), 1e-300)
        lam, V = lam[keep], V[:, keep]
        R = np.sqrt(lam)[:, None] * V.T
        c = (V.T @ self.d) / np.sqrt(lam)
        return R, c, float(self.j0 - c @ c)


def h2_quadratic(maps: YoulaMaps, basis: Basis) -> QuadraticCost:
    """The exact quadratic ``||T1 + T2 Q T3||_2^2`` in the basis coefficients ``q``.

    The input Gram matrix ``D'D + B' Wo B`` of ``[G, vec T1]`` (``Wo = A' Wo A + C'C``, one
    discrete Lyapunov solve, `bench.kernel.lti.dlyap`) has the blocks
    ``[[Hq, d], [d', j0]]``: ``Hq_ab = <G_a, G_b>`` and ``d_a = <G_a, vec T1>`` (H2 inner products,
    ``sum_t g_a(t)' g_b(t)`` of the impulse responses).
    """
    G = coefficient_system(maps, basis)
    F = _vec_columns(maps.T1)
    A = scipy.linalg.block_diag(G[0], F[0])
    B = scipy.linalg.block_diag(G[1], F[1])
    C = np.hstack([G[2], F[2]])
    D = np.hstack([G[3], F[3]])
    Wo = dlyap(A.T, C.T @ C)
    gram = D.T @ D + B.T @ Wo @ B
    gram = 0.5 * (gram + gram.T)
    return QuadraticCost(j0=float(gram[-1, -1]), d=gram[:-1, -1].copy(), Hq=gram[:-1, :-1].copy())


def frequency_coefficients(maps: YoulaMaps, basis: Basis, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(a, M)`` with ``vec T(q)(e^{j w}) = a + M q`` at normalised frequencies ``w`` (rad/sample).

    Shapes ``(len(w), n_z n_w)`` and ``(len(w), n_z n_w, n_q)``; ``vec`` is column-major.
    """
    z = np.exp(1j * np.asarray(w, dtype=float))
    T1 = freqresp(*maps.T1, z)
    T2 = freqresp(*maps.T2, z)
    T3 = freqresp(*maps.T3, z)
    phi = basis.response(z)
    a = T1.transpose(0, 2, 1).reshape(len(z), -1)  # column-major vec
    kern = np.einsum("fjw,fzi->fwzji", T3, T2).reshape(len(z), a.shape[1], -1)  # kron(T3^T, T2)
    M = np.einsum("fk,frc->frkc", phi, kern).reshape(len(z), a.shape[1], -1)
    return a, M


def q_matrices(q: np.ndarray, basis: Basis, m: int, p: int) -> np.ndarray:
    """The coefficients ``Q_k`` (shape ``(size, m, p)``) of the stacked vector ``q``."""
    q = np.asarray(q, dtype=float)
    if q.shape != (basis.size * m * p,):
        raise InvalidDataError("q", f"expected {basis.size * m * p} coefficients, got shape {q.shape}")
    return q.reshape(basis.size, p, m).transpose(0, 2, 1)


def controller(A: np.ndarray, B2: np.ndarray, C2: np.ndarray, F: np.ndarray, H: np.ndarray, basis: Basis,
               q: np.ndarray, dt: float) -> Controller:
    """The controller of the central gains ``F``, ``H`` and ``Q = sum_k Q_k phi_k`` (order ``n + N p``).

    With ``Q = CQ (zI - AQ)^-1 BQ + DQ`` (``AQ = A_phi kron I_p``, ``BQ = B_phi kron I_p``,
    ``[CQ, DQ] = [Q_0 .. Q_N] [C_phi kron I_p, D_phi kron I_p]``) and ``r = y - C2 xh``, the state
    ``[xh; xi]`` obeys ``xh+ = (A - H C2 - B2 F - B2 DQ C2) xh + B2 CQ xi + (H + B2 DQ) y``,
    ``xi+ = -BQ C2 xh + AQ xi + BQ y`` and ``u = (-F - DQ C2) xh + CQ xi + DQ y``.
    """
    m, p = B2.shape[1], C2.shape[0]
    Qk = q_matrices(q, basis, m, p)
    Aphi, Bphi, Cphi, Dphi = basis.realisation()
    Ip = np.eye(p)
    stack = np.hstack(list(Qk))  # [Q_0 .. Q_N], m x size p
    AQ, BQ = np.kron(Aphi, Ip), np.kron(Bphi, Ip)
    CQ, DQ = stack @ np.kron(Cphi, Ip), stack @ np.kron(Dphi, Ip)
    Ax = A - H @ C2 - B2 @ F - B2 @ DQ @ C2
    AK = np.block([[Ax, B2 @ CQ], [-BQ @ C2, AQ]])
    BK = np.vstack([H + B2 @ DQ, BQ])
    CK = np.hstack([-F - DQ @ C2, CQ])
    return Controller(AK=AK, BK=BK, CK=CK, DK=DQ, dt=dt)
