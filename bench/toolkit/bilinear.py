"""The bilinear (Tustin) map between discrete and continuous time, as a pair of realisation maps.

With ``s = w (z - 1)/(z + 1)`` (and back, ``z = (w + s)/(w - s)``) the unit circle maps onto the
imaginary axis, ``z = e^(j theta)`` onto ``s = j w tan(theta/2)``: a transfer function keeps every value
it takes on the boundary, so stability and the H-infinity norm are the same on both sides, and a linear
fractional interconnection commutes with the map. ``w = 2/dt`` makes the continuous system the usual
Tustin equivalent (frequencies well below Nyquist are nearly unchanged). The realisations split
``sqrt(2 w)`` between ``B`` and ``C``, so that neither is scaled by ``w`` alone (the continuous-to-discrete
map is the transfer function of `scipy.signal.cont2discrete` with ``method="bilinear"``, ``dt = 2/w``)::

    discrete -> continuous:  F = (A + I)^-1,   Ac = w F (A - I),  Bc = sqrt(2w) F B,  Cc = sqrt(2w) C F,  Dc = D - C F B
    continuous -> discrete:  G = (w I - Ac)^-1, A = G (w I + Ac),  B = sqrt(2w) G Bc,  C = sqrt(2w) Cc G,  D = Dc + Cc G Bc
"""

from __future__ import annotations

import numpy as np

from bench.kernel.errors import InvalidDataError

#: Largest condition number of ``A + I`` (or ``w I - Ac``) the map accepts: a discrete pole at
#: ``z = -1`` maps to ``s = infinity``.
MAX_CONDITION = 1e10

Realisation = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def to_continuous(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, w: float) -> Realisation:
    """The continuous-time realisation of ``G(s) = Gd((w + s)/(w - s))`` (module docstring).

    Raises
    ------
    InvalidDataError
        If ``A`` has an eigenvalue at (or numerically near) ``-1``.
    """
    n = A.shape[0]
    F = _inverse(A + np.eye(n), "A", "has an eigenvalue at z = -1, which the bilinear map sends to infinity")
    r = np.sqrt(2.0 * w)
    return w * F @ (A - np.eye(n)), r * F @ B, r * C @ F, D - C @ F @ B


def to_discrete(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, w: float) -> Realisation:
    """The discrete-time realisation of ``Gd(z) = G(w (z - 1)/(z + 1))`` (module docstring).

    Raises
    ------
    InvalidDataError
        If ``A`` has an eigenvalue at (or numerically near) ``s = w``.
    """
    n = A.shape[0]
    G = _inverse(w * np.eye(n) - A, "A", f"has an eigenvalue at s = {w:g}, which the bilinear map sends to infinity")
    r = np.sqrt(2.0 * w)
    return G @ (w * np.eye(n) + A), r * G @ B, r * C @ G, D + C @ G @ B


def _inverse(M: np.ndarray, field: str, reason: str) -> np.ndarray:
    if M.size and np.linalg.cond(M) > MAX_CONDITION:
        raise InvalidDataError(field, reason)
    return np.linalg.inv(M)
