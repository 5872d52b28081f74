"""Shared numerics against independent references: scipy Lyapunov, dense-grid and slycot H-inf norms."""

import numpy as np
import pytest
import scipy.linalg

from bench.kernel.lti import (
    HINF_TOL,
    SchurForm,
    bilinear_to_continuous,
    dlyap,
    dlyap_schur,
    freqresp,
    hinf_norm,
    resolvent,
    schur_system,
    shifted_solve,
)


def _random_stable(rng, n, m, p, discrete):
    A = rng.standard_normal((n, n))
    if discrete:
        A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    else:
        A -= (max(np.linalg.eigvals(A).real) + 0.3) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))


def test_dlyap_matches_scipy():
    rng = np.random.default_rng(0)
    for _ in range(8):
        A = _random_stable(rng, 5, 1, 1, True)[0]
        W = (lambda M: M @ M.T)(rng.standard_normal((5, 5)))
        ref = scipy.linalg.solve_discrete_lyapunov(A, W)
        # The same Bartels-Stewart solve, symmetrised: agreement to rounding.
        np.testing.assert_allclose(dlyap(A, W), ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_bilinear_map_preserves_frequency_response():
    rng = np.random.default_rng(1)
    A, B, C, D = _random_stable(rng, 4, 2, 3, True)
    Ac, Bc, Cc, Dc = bilinear_to_continuous(A, B, C, D)
    theta = np.linspace(0.01, 3.1, 50)
    Gd = freqresp(A, B, C, D, np.exp(1j * theta))
    Gc = freqresp(Ac, Bc, Cc, Dc, 1j * np.tan(theta / 2))
    np.testing.assert_allclose(Gc, Gd, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_hinf_norm_is_certified_against_a_dense_grid(discrete, seed):
    rng = np.random.default_rng(seed)
    A, B, C, D = _random_stable(rng, 6, 2, 2, discrete)
    dt = 0.1 if discrete else None
    res = hinf_norm(A, B, C, D, dt)
    if discrete:
        w = np.linspace(0, np.pi / dt, 20001)
        pts = np.exp(1j * w * dt)
    else:
        w = np.concatenate([[0], np.logspace(-3, 3, 20001)])
        pts = 1j * w
    grid = np.linalg.svd(freqresp(A, B, C, D, pts), compute_uv=False)[:, 0].max()
    # The norm is a computed gain (<= true) with the certified upper bound value (1 + 2 HINF_TOL),
    # so it is at least the dense-grid maximum divided by that factor.
    assert res.value >= grid / (1 + 2 * HINF_TOL)
    assert res.value <= grid * 1.05  # the grid is dense: it cannot miss more than a few percent


@pytest.mark.parametrize("seed", range(4))
def test_hinf_norm_agrees_with_slycot_ab13dd(seed):
    control = pytest.importorskip("control")
    pytest.importorskip("slycot")
    rng = np.random.default_rng(10 + seed)
    A, B, C, D = _random_stable(rng, 5, 2, 3, True)
    ref = control.norm(control.ss(A, B, C, D, 0.1), p="inf", method="slycot")
    # ab13dd's default tolerance is 1e-10 relative (SLICOT documentation).
    assert hinf_norm(A, B, C, D, 0.1).value == pytest.approx(ref, rel=1e-8)


def test_hinf_norm_reports_the_peak_frequency():
    # A lightly damped continuous resonance at 10 rad/s: |G| peaks near 10.
    wn, zeta = 10.0, 0.01
    A = np.array([[0.0, 1.0], [-wn**2, -2 * zeta * wn]])
    res = hinf_norm(A, np.array([[0.0], [wn**2]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    assert res.frequency == pytest.approx(wn * np.sqrt(1 - 2 * zeta**2), rel=1e-6)
    assert res.value == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta**2)), rel=1e-9)


# ------------------------------------------------------------------ Schur-form machinery at larger orders
@pytest.mark.parametrize("n,points", [(7, 3), (150, 40), (150, 1)])
def test_shifted_solves_match_dense_solves(n, points):
    # n = 150 crosses the block size of the blocked back substitution; 3 and 1 points on small n take
    # the pointwise path of `resolvent`. Each point against numpy's dense solve of (p I - T) x = r.
    rng = np.random.default_rng(n + points)
    form = SchurForm(_random_stable(rng, n, 1, 1, True)[0], 1.0)
    T = form.T
    assert np.allclose(np.tril(T, -1), 0) and np.allclose(form.Z @ T @ form.Z.conj().T, form.A)
    p = np.exp(1j * np.linspace(0.1, 3.0, points))
    R = rng.standard_normal((n, 2)) + 0j
    for X in (shifted_solve(T, p, R), resolvent(form, p, R)):
        for k in range(points):
            ref = np.linalg.solve(p[k] * np.eye(n) - T, R)
            np.testing.assert_allclose(X[:, k, :], ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())


def test_freqresp_of_a_larger_system_in_chunks_matches_dense_solves():
    rng = np.random.default_rng(3)
    A, B, C, D = _random_stable(rng, 90, 2, 3, True)
    z = np.exp(1j * np.linspace(0.0, np.pi, 600))  # more points than one chunk
    G = freqresp(A, B, C, D, z)
    for k in (0, 255, 256, 599):
        ref = C @ np.linalg.solve(z[k] * np.eye(90) - A, B) + D
        np.testing.assert_allclose(G[k], ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())


@pytest.mark.parametrize("n", [6, 150])
def test_dlyap_through_the_schur_form_matches_scipy(n):
    # n = 6: the Kronecker solve; n = 150: the recursive blocked solver on the quasi-triangular
    # bilinear image of the real Schur form (2x2 blocks are never split).
    rng = np.random.default_rng(n)
    A = _random_stable(rng, n, 1, 1, True)[0]
    F = rng.standard_normal((n, 3))
    W = F @ F.T
    X = dlyap_schur(SchurForm(A, 1.0), W)
    ref = scipy.linalg.solve_discrete_lyapunov(A, W)
    np.testing.assert_allclose(X, ref, rtol=1e-9, atol=1e-10 * np.abs(ref).max())
    assert np.abs(A @ X @ A.T + W - X).max() <= 1e-11 * np.abs(X).max()


def test_schur_system_channels_scalings_and_feedthrough_are_those_of_the_matrices():
    rng = np.random.default_rng(4)
    A, B, C, D = _random_stable(rng, 12, 3, 3, True)
    form = SchurForm(A, 0.1)
    S = schur_system(form, B, C, D)
    d = np.array([1.0, 2.0, 0.5])
    w = np.array([0.0, 0.3, 2.0, np.inf])
    cases = [(S.channel(1), (B[:, [1]], C[[1], :], D[[1]][:, [1]])),
             (S.scaled(d), (B / d, d[:, None] * C, d[:, None] * D / d)),
             (S.with_feedthrough(D - 0.5 * np.eye(3)), (B, C, D - 0.5 * np.eye(3)))]
    for derived, (Bx, Cx, Dx) in cases:
        fresh = schur_system(form, Bx, Cx, Dx)
        np.testing.assert_allclose(derived.response(w), fresh.response(w), rtol=1e-12, atol=1e-12)
        for got, ref in zip(derived.continuous, bilinear_to_continuous(A, Bx, Cx, Dx)):
            np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("discrete", [False, True])
def test_response_slope_matches_finite_differences(discrete):
    rng = np.random.default_rng(5)
    A, B, C, D = _random_stable(rng, 10, 1, 1, discrete)
    S = schur_system(SchurForm(A, 0.1 if discrete else None), B, C, D)
    w = np.array([0.05, 0.7, 3.0])
    G, dG = S.response_slope(w)
    h = 1e-6 * w
    fd = (S.response(w + h) - S.response(w - h)) / (2 * h)[:, None, None]
    np.testing.assert_allclose(G, S.response(w), rtol=1e-12)
    np.testing.assert_allclose(dG, fd, rtol=1e-6)
