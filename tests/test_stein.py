"""Batched Stein pairs against scipy's Schur-based solver and the dense Kronecker form."""

import numpy as np
import pytest
import scipy.linalg

from bench.kernel.errors import InvalidDataError
from bench.kernel.stein import solve_stein_pair


def _stack(rng, N, n, rho=0.95):
    A = rng.standard_normal((N, n, n))
    return A * (rho / np.max(np.abs(np.linalg.eigvals(A)), axis=1))[:, None, None]


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.mark.parametrize("n", [4, 7, 20, 40])
def test_ordinary_pair_matches_scipy(n):
    rng = np.random.default_rng(n)
    A = _stack(rng, 6, n)
    F, H = rng.standard_normal((6, n, 2)), rng.standard_normal((6, 3, n))
    sol = solve_stein_pair(A, F, H)
    assert sol.stable.all() and not sol.fallback.any()
    for i in range(6):
        X = scipy.linalg.solve_discrete_lyapunov(A[i], F[i] @ F[i].T)
        Y = scipy.linalg.solve_discrete_lyapunov(A[i].T, H[i].T @ H[i])
        # Both solvers are backward stable; at spectral radius 0.95 the equations' condition numbers
        # are ~1e2, so 1e-10 relative is far above rounding and far below any formula error.
        assert _rel(sol.X[i], X) < 1e-10 and _rel(sol.Y[i], Y) < 1e-10
        # The factored Y A X (what the gradient reads).
        YAX = sol.R[i].conj().T @ sol.core[i] @ sol.L[i].conj().T
        assert _rel(YAX.real, Y @ A[i] @ X) < 1e-10 and np.max(np.abs(YAX.imag)) < 1e-10 * np.max(np.abs(YAX))


def test_noise_channels_match_the_kronecker_form_and_its_mean_square_stability():
    rng = np.random.default_rng(1)
    N, n, m = 40, 5, 2
    A = _stack(rng, N, n, rho=0.9)
    F, H = rng.standard_normal((N, n, 2)), rng.standard_normal((N, 2, n))
    b, c = rng.standard_normal((N, n, m)), 0.25 * rng.standard_normal((N, n, m))
    s = rng.uniform(0.0, 1.0, (N, m))
    sol = solve_stein_pair(A, F, H, b, c, s)
    stable_seen = 0
    for i in range(N):
        E = [np.outer(b[i][:, j], c[i][:, j]) for j in range(m)]
        T = np.kron(A[i], A[i]) + sum(s[i, j] * np.kron(E[j], E[j]) for j in range(m))
        ms_stable = np.max(np.abs(np.linalg.eigvals(T))) < 1.0  # mean-square stability, by definition
        assert sol.stable[i] == ms_stable
        if ms_stable:
            stable_seen += 1
            X = np.linalg.solve(np.eye(n * n) - T, (F[i] @ F[i].T).ravel()).reshape(n, n)
            Ts = np.kron(A[i].T, A[i].T) + sum(s[i, j] * np.kron(E[j].T, E[j].T) for j in range(m))
            Y = np.linalg.solve(np.eye(n * n) - Ts, (H[i].T @ H[i]).ravel()).reshape(n, n)
            # Dense LU on n^2 = 25 unknowns against the m x m reduction: both exact, 1e-9 relative
            # allows for the growth of ||(I - T)^-1|| near the mean-square boundary.
            assert _rel(sol.X[i], X) < 1e-9 and _rel(sol.Y[i], Y) < 1e-9
        else:
            assert np.all(sol.X[i] == 0) and np.all(sol.Y[i] == 0)
    assert 5 < stable_seen < N  # both branches exercised


def test_nearly_defective_matrices_take_the_schur_fallback():
    rng = np.random.default_rng(2)
    n = 6
    J = 0.8 * np.eye(n) + np.diag(np.ones(n - 1), 1)  # one Jordan block: eigenvectors all parallel
    A = np.stack([J, J + 1e-9 * rng.standard_normal((n, n)), _stack(rng, 1, n)[0]])
    F, H = rng.standard_normal((3, n, 1)), rng.standard_normal((3, 1, n))
    sol = solve_stein_pair(A, F, H)
    assert sol.fallback.tolist() == [True, True, False] and sol.stable.all()
    for i in range(3):
        X = scipy.linalg.solve_discrete_lyapunov(A[i], F[i] @ F[i].T)
        assert _rel(sol.X[i], X) < 1e-10


def test_unstable_and_non_finite_rows_are_flagged_not_raised():
    rng = np.random.default_rng(3)
    A = _stack(rng, 3, 4)
    A[1] *= 1.2 / 0.95
    A[2, 0, 0] = np.nan
    sol = solve_stein_pair(A, np.ones((3, 4, 1)), np.ones((3, 1, 4)))
    assert sol.stable.tolist() == [True, False, False]
    assert np.all(sol.X[1:] == 0) and np.all(np.isfinite(sol.X))


def test_bad_input_names_the_field():
    A = np.zeros((2, 3, 3))
    with pytest.raises(InvalidDataError, match="A"):
        solve_stein_pair(np.zeros((3, 3)), np.ones((1, 3, 1)), np.ones((1, 1, 3)))
    with pytest.raises(InvalidDataError, match="F"):
        solve_stein_pair(A, np.ones((2, 4, 1)), np.ones((2, 1, 3)))
    with pytest.raises(InvalidDataError, match="s"):
        solve_stein_pair(A, np.ones((2, 3, 1)), np.ones((2, 1, 3)), np.ones((2, 3, 1)), np.ones((2, 3, 1)),
                         -np.ones((2, 1)))
    with pytest.raises(InvalidDataError, match="b, c"):
        solve_stein_pair(A, np.ones((2, 3, 1)), np.ones((2, 1, 3)), s=np.ones((2, 1)))


def _two_parallel_eigenvectors(rng, n, t):
    """A Schur matrix whose first two eigenvectors differ by ``t`` (kappa(V) ~ 4 / t)."""
    U = np.linalg.qr(rng.standard_normal((n, n)))[0]
    S = U.copy()
    S[:, 1] = S[:, 0] + t * S[:, 1]
    lam = rng.uniform(-0.9, 0.85, n)
    lam[1] = lam[0] + t
    return S @ np.diag(lam) @ np.linalg.inv(S)


@pytest.mark.parametrize("t, eigen_route", [(1e-3, True), (1e-5, False)])
def test_condition_limit_keeps_the_eigen_route_accurate(t, eigen_route):
    rng = np.random.default_rng(5)
    n = 8
    A = np.stack([_two_parallel_eigenvectors(rng, n, t) for _ in range(10)])
    F, H = rng.standard_normal((10, n, 2)), rng.standard_normal((10, 2, n))
    sol = solve_stein_pair(A, F, H)
    assert np.all(sol.fallback != eigen_route) and sol.stable.all()
    for i in range(10):
        X = np.linalg.solve(np.eye(n * n) - np.kron(A[i], A[i]), (F[i] @ F[i].T).ravel()).reshape(n, n)
        # kappa ~ 4e3 on the eigen route (measured error ~1e-10) and the fallback beyond the limit.
        assert _rel(sol.X[i], X) < 1e-9
