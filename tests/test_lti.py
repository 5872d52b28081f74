"""Shared numerics against independent references: scipy Lyapunov, dense-grid and slycot H-inf norms."""

import numpy as np
import pytest
import scipy.linalg

from bench.kernel.lti import (
    bilinear_to_continuous,
    dlyap,
    dlyap_batch,
    freqresp,
    hinf_norm,
)


def _random_stable(rng, n, m, p, discrete):
    A = rng.standard_normal((n, n))
    if discrete:
        A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    else:
        A -= (max(np.linalg.eigvals(A).real) + 0.3) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))


def test_dlyap_batch_matches_scipy():
    rng = np.random.default_rng(0)
    A = np.stack([_random_stable(rng, 5, 1, 1, True)[0] for _ in range(8)])
    W = np.stack([(lambda M: M @ M.T)(rng.standard_normal((5, 5))) for _ in range(8)])
    X = dlyap_batch(A, W)
    for i in range(8):
        ref = scipy.linalg.solve_discrete_lyapunov(A[i], W[i])
        # Kronecker solve vs Bartels-Stewart: both backward stable, 1e-9 relative is far above rounding.
        np.testing.assert_allclose(X[i], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        np.testing.assert_allclose(dlyap(A[i], W[i]), ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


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
    # The norm is a computed gain (<= true) within 2e-10 of a certified upper bound, so it must be
    # at least the dense-grid maximum, up to rounding.
    assert res.value >= grid * (1 - 1e-9)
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
