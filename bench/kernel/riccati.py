"""The stabilising solution of a discrete algebraic Riccati equation, with scipy's unbalanced solve as fallback.

Every DARE of lqgbench is solved by python-control with ``method="scipy"`` (``control.dlqr`` or
``control.dare``), which calls `scipy.linalg.solve_discrete_are` with its default balancing. On
some large, lightly damped plants sampled fast (COMPleib CBM, order 348, at ``Ts = 5e-4``) the
balanced symplectic pencil cannot be reordered in floating point ("too far from generalized Schur
form"), depending even on how many BLAS threads run. The same solver without balancing then
succeeds; its answer is accepted only if it is finite and stabilising (``rho(A - B G) < 1``), so a
fallback can never return a wrong controller silently.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def _control_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                  S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import control

    X, _, G = control.dare(A, B, Q, R, S, method="scipy")
    return np.asarray(X), np.asarray(G)


def stabilising_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                     S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(X, G)`` of ``X = A'XA - (A'XB + S)(B'XB + R)^-1 (B'XA + S') + Q``, ``G = (B'XB + R)^-1 (B'XA + S')``.

    Parameters
    ----------
    A, B, Q, R, S : numpy.ndarray
        The equation's data (``S`` the cross term, ``(n, m)``). The first attempt is python-control's
        ``dare(A, B, Q, R, S, method="scipy")``, whose gain is ``control.dlqr``'s to the last bit.

    Returns
    -------
    X, G : numpy.ndarray

    Raises
    ------
    ValueError, numpy.linalg.LinAlgError
        The first attempt's error, when the unbalanced solve fails too or does not stabilise.
    """
    try:
        return _control_dare(A, B, Q, R, S)
    except (ValueError, np.linalg.LinAlgError) as first:
        try:
            X = scipy.linalg.solve_discrete_are(A, B, Q, R, s=S, balanced=False)
        except (ValueError, np.linalg.LinAlgError):
            raise first from None
        G = np.linalg.solve(B.T @ X @ B + R, B.T @ X @ A + S.T)
        if not (np.all(np.isfinite(X)) and np.max(np.abs(np.linalg.eigvals(A - B @ G))) < 1.0):
            raise first from None
        return X, G


__all__ = ["stabilising_dare"]
