"""Generalised plants built from a problem's own data, for H2 / H-infinity synthesis.

One interconnection carries every channel the model-based baselines use. Exogenous inputs
``[w_hat; v_hat; d]`` and performance outputs ``[z_x; z_u; e]``::

    x+ = A x + B (u + d) + Bw G_w [w_hat; v_hat]
    y  = C x + D (u + d) + G_v [w_hat; v_hat]
    [z_x; z_u] = H [x; u],   e = (u + d) - d/2

with ``[G_w; G_v]`` the symmetric square root of the joint noise covariance ``[[W, S], [S', V]]``
and ``H`` that of the joint cost weight ``[[Q, N], [N', R]]`` (so ``z_x = Q^(1/2) x``,
``z_u = R^(1/2) u`` and ``G_w = [W^(1/2), 0]``, ``G_v = [0, V^(1/2)]`` when ``N = 0``, ``S = 0``).
``w_hat, v_hat`` are unit white noises, so with ``d = 0`` the squared H2 norm of
``[w_hat; v_hat] -> [z_x; z_u]`` is the exact LQG cost ``J`` of the closed loop (seed Eq. 2).
``d`` is a disturbance at the plant input; ``u + d`` is the plant input, which the loop maps to
``S_i d`` (``S_i = (I + K P)^-1`` in the loop's negative-feedback convention, with ``K`` the
controller of `bench.kernel.controller` and the loop ``-K P``). So ``d -> e`` is ``S_i - I/2`` and
``||S_i - I/2||_inf = 1/alpha`` (symmetric disk margin, `bench.kernel.margins`).

A plant feedthrough ``D`` (``y = C x + D u_plant + v`` with ``u_plant = u + d``) gives ``D22 = D`` and
the block ``D`` in ``D21``'s ``d`` columns; the LMI synthesis handles ``D22 != 0`` by loop shifting
(`bench.toolkit.hinf`). The type `GeneralizedPlant` itself is the kernel's
(`bench.kernel.generalized_plant`), re-exported here.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from bench.kernel.errors import InvalidDataError
from bench.kernel.generalized_plant import GeneralizedPlant
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.riccati import stabilising_dare

__all__ = ["GeneralizedPlant", "channel_balanced", "disk_channel", "h2_balancing", "h2_channel", "lqg_balancing",
           "lqg_plant", "psd_sqrt", "riccati_balancing", "state_scale", "tradeoff_plant"]


def psd_sqrt(M: np.ndarray) -> np.ndarray:
    """Symmetric square root of a positive semidefinite matrix."""
    vals, vecs = np.linalg.eigh(0.5 * (M + M.T))
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def lqg_plant(problem: "Problem") -> GeneralizedPlant:  # noqa: F821
    """The generalised plant of the module docstring for ``problem`` (all channels, unscaled).

    Labels: inputs ``w0.., v0.., d0..``, outputs ``zx0.., zu0.., e0..``. A feedthrough ``D`` of the
    problem becomes ``D22 = D`` and ``D21``'s ``d`` block (the plant input is ``u + d``).
    """
    A, B, Bw, C, D = problem.A, problem.B, problem.Bw, problem.C, problem.D
    n, m = B.shape
    p, q = C.shape[0], Bw.shape[1]
    # Unit noises through the symmetric square root of the joint covariance [[W, S], [S', V]] and
    # outputs through that of the joint weight [[Q, N], [N', R]]: block diagonal (w and v, x and u
    # apart) when S = 0 and N = 0, mixed channels otherwise.
    noise = psd_sqrt(problem.noise_covariance)
    weight = psd_sqrt(problem.cost_weight)
    B1 = np.hstack([Bw @ noise[:q], B])
    D21 = np.hstack([noise[q:], D])
    C1 = np.vstack([weight[:, :n], np.zeros((m, n))])
    D12 = np.vstack([weight[:, n:], np.eye(m)])
    D11 = np.zeros((n + 2 * m, q + p + m))
    D11[n + m:, q + p:] = 0.5 * np.eye(m)  # e = u + d - d/2
    inputs = tuple(f"w{i}" for i in range(q)) + tuple(f"v{i}" for i in range(p)) + tuple(f"d{i}" for i in range(m))
    outputs = tuple(f"zx{i}" for i in range(n)) + tuple(f"zu{i}" for i in range(m)) + tuple(f"e{i}" for i in range(m))
    return GeneralizedPlant(A=A, B1=B1, B2=B, C1=C1, C2=C, D11=D11, D12=D12, D21=D21, D22=D, dt=problem.Ts,
                            inputs=inputs, outputs=outputs)


def h2_channel(problem: "Problem") -> GeneralizedPlant:  # noqa: F821
    """``[w_hat; v_hat] -> [z_x; z_u]``: its squared H2 norm is the LQG cost."""
    return lqg_plant(problem).select(("w", "v"), ("zx", "zu"))


def disk_channel(problem: "Problem") -> GeneralizedPlant:  # noqa: F821
    """``d -> e = S_i - I/2``: its H-infinity norm is ``1/alpha``."""
    return lqg_plant(problem).select("d", "e")


def lqg_balancing(problem: "Problem") -> np.ndarray:  # noqa: F821
    """State transformation ``T`` that makes the LQG Riccati solutions equal and diagonal.

    LQG balancing (Jonckheere & Silverman, IEEE TAC 28(10), 1983) of the problem's own Riccati
    solutions (`riccati_balancing`). Used to condition the LMIs (plants with modes near the unit
    circle fail in raw coordinates).
    """
    sol = lqg_solution(problem)
    return riccati_balancing(sol.Pc, sol.Pe)


def riccati_balancing(Pc: np.ndarray, Pe: np.ndarray) -> np.ndarray:
    """``T`` with ``T^-1 Pe T^-' = T' Pc T = S`` diagonal, for a control and a filter Riccati solution.

    With ``Pe = Lc Lc'`` and ``Lc' Pc Lc = U S^2 U'``, ``T = Lc U S^(-1/2)`` (Jonckheere & Silverman,
    IEEE TAC 28(10), 1983). Singular solutions are regularised by ``1e-8 * trace / n``.
    """
    n = Pc.shape[0]

    def reg(M: np.ndarray) -> np.ndarray:
        M = 0.5 * (M + M.T)
        return M + (1e-8 * max(np.trace(M), 1e-300) / n) * np.eye(n)

    Lc = np.linalg.cholesky(reg(Pe))
    U, s, _ = np.linalg.svd(Lc.T @ reg(Pc) @ Lc)
    return Lc @ U @ np.diag(s ** -0.25)


def h2_balancing(P: GeneralizedPlant) -> np.ndarray:
    """A state transformation ``T`` that conditions ``P`` for the LMIs (``x = T x_new``; ``D22`` ignored).

    Two steps: (1) a diagonal similarity ``Ds`` that balances the rows and columns of ``A``
    (`scipy.linalg.matrix_balance`, powers of 2, so exact; it undoes a realisation scaled over many
    decades); (2) `riccati_balancing` of the H2 Riccati solutions of the diagonally balanced plant:
    the control DARE of ``(A, B2, C1'C1, D12'D12, C1'D12)`` and the filter DARE of
    ``(A', C2', B1 B1', D21 D21', B1 D21')`` (for `lqg_plant` these are the problem's LQG equations with
    the ``d`` and ``e`` channels added). ``T = Ds`` alone when either DARE has no stabilising solution
    (``D12`` or ``D21`` rank deficient, or a unit-circle mode) or the product is ill-conditioned.
    """
    _, (scale, _) = scipy.linalg.matrix_balance(P.A, permute=False, separate=True)
    Ds = np.diag(scale)
    Pd = P.transformed(Ds)
    A, B1, B2, C1, C2, D12, D21 = Pd.A, Pd.B1, Pd.B2, Pd.C1, Pd.C2, Pd.D12, Pd.D21
    try:
        Pc, _ = stabilising_dare(A, B2, C1.T @ C1, D12.T @ D12, C1.T @ D12)
        Pe, _ = stabilising_dare(A.T, C2.T, B1 @ B1.T, D21 @ D21.T, B1 @ D21.T)
        T = Ds @ riccati_balancing(np.asarray(Pc), np.asarray(Pe))
    except (ValueError, np.linalg.LinAlgError):
        return Ds
    return T if np.all(np.isfinite(T)) and np.linalg.cond(T) < 1e12 else Ds


def state_scale(P: GeneralizedPlant) -> float:
    """The scalar ``k`` with ``||[B1 B2]|| / k = k ||[C1; C2]||`` (Frobenius norms): the state change
    ``x = k x_new`` (`GeneralizedPlant.transformed` with ``k I``) that gives inputs and outputs equal weight."""
    nb = float(np.linalg.norm(np.hstack([P.B1, P.B2])))
    nc = float(np.linalg.norm(np.vstack([P.C1, P.C2])))
    return math.sqrt(nb / nc) if nb > 0 and nc > 0 else 1.0


def channel_balanced(P: GeneralizedPlant) -> GeneralizedPlant:
    """``P`` with every exogenous input divided and every performance output multiplied by one ``c``,
    ``||[B1; D21]|| / c = c ||[C1 D12]||``: each closed-loop map ``z <- w`` is multiplied by ``c / c``,
    so its H2 and H-infinity norms and the controller are unchanged, and the LMIs see channels of
    comparable size (in LQG-balanced coordinates AC4's ``B1`` is 3e2 and its ``C1`` 6e-5, and Clarabel fails)."""
    nw = float(np.linalg.norm(np.vstack([P.B1, P.D21])))
    nz = float(np.linalg.norm(np.hstack([P.C1, P.D12])))
    c = math.sqrt(nw / nz) if nw > 0 and nz > 0 else 1.0
    return P.scaled({"": 1.0 / c}, {"": c})


def tradeoff_plant(problem: "Problem", weight: float, j_ref: float) -> GeneralizedPlant:  # noqa: F821
    """The weighted stack used by ``hinf-lmi``: noise inputs times ``weight``, LQG outputs times ``weight/sqrt(j_ref)``.

    The closed loop is ``[[weight^2 T_zw / sqrt(j_ref), weight T_zd / sqrt(j_ref)], [weight T_ew, S_i - I/2]]``:
    ``weight -> 0`` leaves the disk-margin channel alone, ``weight -> inf`` the (normalised) LQG channels.
    ``j_ref`` (the optimal LQG cost) makes ``T_zw / sqrt(j_ref)`` have unit H2 norm at the LQG optimum.
    """
    if not (np.isfinite(weight) and weight > 0):
        raise InvalidDataError("weight", f"must be a positive finite number, got {weight!r}")
    out = weight / np.sqrt(j_ref)
    return lqg_plant(problem).scaled({"w": weight, "v": weight}, {"zx": out, "zu": out})
