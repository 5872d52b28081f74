"""The DARE of lqgbench (`bench.kernel.riccati`): python-control's answer, and scipy's unbalanced fallback."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg

import problems
from bench.kernel import riccati
from bench.kernel.riccati import stabilising_dare


def _data(name: str):
    p = problems.get(name)
    return p.A, p.B, p.Q, p.R, p.N


@pytest.mark.parametrize("name", ["doyle", "AC4", "HE1"])
def test_first_attempt_is_python_controls_dlqr_to_the_last_bit(name):
    A, B, Q, R, N = _data(name)
    X, G = stabilising_dare(A, B, Q, R, N)
    K, S, _ = control.dlqr(A, B, Q, R, N, method="scipy")
    assert np.array_equal(G, np.asarray(K)) and np.array_equal(X, np.asarray(S))


def _failing_first(*args, **kwargs):
    raise ValueError("Reordering of (A, B) failed because the transformed matrix pair (A, B) would be too far "
                     "from generalized Schur form")


@pytest.mark.parametrize("name", ["doyle", "AC4", "HE1"])
def test_unbalanced_fallback_solves_the_same_equation(name, monkeypatch):
    A, B, Q, R, N = _data(name)
    X0, G0 = stabilising_dare(A, B, Q, R, N)
    monkeypatch.setattr(riccati, "_control_dare", _failing_first)
    X, G = stabilising_dare(A, B, Q, R, N)
    # The DARE residual relative to Q's size, and agreement with the balanced solve (both backward
    # stable; 1e-8 relative leaves room for the conditioning of these plants, up to 1e5 for Doyle).
    res = A.T @ X @ A - (A.T @ X @ B + N) @ np.linalg.solve(B.T @ X @ B + R, B.T @ X @ A + N.T) + Q - X
    assert np.linalg.norm(res) <= 1e-9 * max(np.linalg.norm(X), np.linalg.norm(Q))
    np.testing.assert_allclose(X, X0, rtol=1e-8, atol=1e-8 * np.abs(X0).max())
    np.testing.assert_allclose(G, G0, rtol=1e-8, atol=1e-8 * np.abs(G0).max())
    assert np.max(np.abs(np.linalg.eigvals(A - B @ G))) < 1.0


def test_a_fallback_that_does_not_stabilise_raises_the_first_error(monkeypatch):
    A, B, Q, R, N = _data("doyle")  # open-loop unstable: X = 0 (G = 0) does not stabilise
    monkeypatch.setattr(riccati, "_control_dare", _failing_first)
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", lambda *a, **k: np.zeros_like(A))
    with pytest.raises(ValueError, match="generalized Schur form"):
        stabilising_dare(A, B, Q, R, N)
