"""The plant-controller interconnection: closed-loop matrices, noise inputs, cost output, S_i.

With ``y = C x + D u + v`` and ``u = CK z + DK y + d`` (``d`` a test input at the plant input,
where the loop ``L = -K P`` is broken), ``u = Ud (DK C x + CK z + DK v + d)`` where
``Ud = (I - DK D)^-1``. On the stacked state ``xi = [x; z]`` this gives
``xi+ = Acl xi + Bw_cl w + Bv_cl v + Bd_cl d`` and ``u = Ux xi + Uv v + Ud d``; the map ``d -> u`` is
the input sensitivity ``S_i = (I + L)^-1 = (Acl, Bd_cl, Ux, Ud)``. Everything the scorer needs is
read off these matrices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidControllerError


@dataclass(frozen=True)
class ClosedLoop:
    """Closed-loop matrices on ``xi = [x; z]`` (see module docstring)."""

    Acl: np.ndarray
    Bw_cl: np.ndarray
    Bv_cl: np.ndarray
    Bd_cl: np.ndarray
    Ux: np.ndarray
    Uv: np.ndarray
    Ud: np.ndarray
    n_plant: int

    def state_noise(self, W: np.ndarray, V: np.ndarray, S: np.ndarray | None = None) -> np.ndarray:
        """Covariance of the closed-loop state increment, ``Bw W Bw' + Bv V Bv' + Bw S Bv' + Bv S' Bw'``
        (``S = E[w v']``; zero when omitted)."""
        out = self.Bw_cl @ W @ self.Bw_cl.T + self.Bv_cl @ V @ self.Bv_cl.T
        if S is not None and np.any(S):
            cross = self.Bw_cl @ S @ self.Bv_cl.T
            out += cross + cross.T
        return out

    def cost_weight(self, Q: np.ndarray, R: np.ndarray, N: np.ndarray | None = None) -> np.ndarray:
        """The closed-loop stage-cost weight ``Q_cl`` with ``x'Qx + 2x'Nu + u'Ru = xi' Q_cl xi`` when
        ``v = 0`` (seed appendix, Eq. SSCost); ``N`` zero when omitted."""
        n = self.n_plant
        Q_cl = self.Ux.T @ R @ self.Ux
        Q_cl[:n, :n] += Q
        if N is not None and np.any(N):
            NU = N @ self.Ux
            Q_cl[:n, :] += NU
            Q_cl[:, :n] += NU.T
        return Q_cl

    def spectral_radius(self) -> float:
        """Largest eigenvalue modulus of ``Acl``; the loop is stable iff it is < 1."""
        if self.Acl.size == 0:
            return 0.0
        return float(np.max(np.abs(np.linalg.eigvals(self.Acl))))


def interconnect(A: np.ndarray, B: np.ndarray, Bw: np.ndarray, C: np.ndarray, D: np.ndarray,
                 K: Controller) -> ClosedLoop:
    """Close the loop of plant ``(A, B, Bw, C, D)`` with controller ``K``.

    Raises
    ------
    InvalidControllerError
        If the controller's sizes do not fit the plant, or ``I - DK D`` is singular.
    """
    n, m = B.shape
    p = C.shape[0]
    if K.n_inputs != m:
        raise InvalidControllerError("controller.CK", f"drives {K.n_inputs} inputs; the plant has {m}")
    if K.n_outputs != p:
        raise InvalidControllerError("controller.BK", f"reads {K.n_outputs} measurements; the plant has {p}")
    k = K.order
    if np.any(D) and np.any(K.DK):
        IDD = np.eye(m) - K.DK @ D
        if np.linalg.cond(IDD) > 1e12:
            raise InvalidControllerError("controller.DK", "I - DK D is singular: the loop is ill-posed")
        Ud = np.linalg.inv(IDD)
    else:
        Ud = np.eye(m)
    Ux = Ud @ np.hstack([K.DK @ C, K.CK])
    Uv = Ud @ K.DK
    Yx = np.hstack([C, np.zeros((p, k))]) + D @ Ux
    Yv = np.eye(p) + D @ Uv
    Yd = D @ Ud
    Bx = np.vstack([B, np.zeros((k, m))])
    Bz = np.vstack([np.zeros((n, p)), K.BK])
    Acl = np.block([[A, np.zeros((n, k))], [np.zeros((k, n)), K.AK]]) + Bx @ Ux + Bz @ Yx
    return ClosedLoop(
        Acl=Acl,
        Bw_cl=np.vstack([Bw, np.zeros((k, Bw.shape[1]))]),
        Bv_cl=Bx @ Uv + Bz @ Yv,
        Bd_cl=Bx @ Ud + Bz @ Yd,
        Ux=Ux,
        Uv=Uv,
        Ud=Ud,
        n_plant=n,
    )
