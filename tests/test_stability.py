"""The stability certificate against known spectra: Lyapunov proofs, inertia proofs and honest refusals.

The matrices are built with a known spectrum (triangular, then hidden by a random orthogonal
similarity), so the true spectral radius is known exactly while the computed eigenvalues are not:
for a k-fold cluster the QR algorithm's eigenvalues are off by about ``(u c^(k-1))^(1/k)``.
"""

import numpy as np
import pytest

import problems
from bench import score
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import SchurForm
from bench.kernel.stability import certify_stability
from bench.report.tables import COLUMNS, Group
from bench.toolkit.youla import Basis


def hidden(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``Q T Q'`` for a random orthogonal ``Q``: the same spectrum, no visible structure."""
    Q, _ = np.linalg.qr(rng.standard_normal(T.shape))
    return Q @ T @ Q.T


def jordan(a: float, k: int, coupling: float) -> np.ndarray:
    return a * np.eye(k) + coupling * np.eye(k, k=1)


def test_random_spectra_are_proved_both_ways():
    rng = np.random.default_rng(0)
    for trial in range(40):
        n = int(rng.integers(2, 40))
        radii = rng.uniform(0.1, 0.97, n)
        radii[0] = rng.choice([0.98, 1.03])  # the spectral radius, well away from 1
        T = np.triu(rng.standard_normal((n, n)) * 0.3, 1) + np.diag(radii * rng.choice([-1.0, 1.0], n))
        A = hidden(T, rng)
        c = certify_stability(SchurForm(A, 1.0))
        true_rho = float(np.max(np.abs(radii)))
        assert c.certified
        assert c.verdict == ("stable" if true_rho < 1 else "unstable")
        assert c.stable == (true_rho < 1)
        if c.verdict == "stable":
            # The certified bound is an upper bound on the true spectral radius, and below 1.
            assert true_rho <= c.radius_bound < 1.0
            assert c.q_min > 0 and c.p_min > c.p_error
        else:
            assert np.isnan(c.radius_bound) and c.p_min < -c.p_error
        # The proof needs P - A P A' > 0 after its rounding bound, not a small residual; for an
        # unstable A, P grows like 1 / (1 - lambda_i lambda_j) and the residual with it.
        assert c.q_min > 0 and np.isfinite(c.residual)


def test_a_sixteen_fold_cluster_is_proved_stable_despite_its_eigenvalue_error():
    """Youla's Takenaka-Malmquist basis with one pole repeated 16 times (the realisation a youla-frontier
    controller with 64 basis functions and four poles carries): eigenvalues off by ~1e-3, proof intact."""
    a = 0.9968
    A0, *_ = Basis(poles=(a,) * 16).realisation()
    A = hidden(A0, np.random.default_rng(1))
    c = certify_stability(SchurForm(A, 1.0))
    assert abs(c.spectral_radius - a) > 1e-4  # the computed eigenvalues are visibly off ...
    assert c.verdict == "stable"  # ... and the verdict does not rest on them
    assert a <= c.radius_bound < 1.0


def test_a_cluster_within_rounding_of_instability_is_not_certified():
    """A 12-fold Jordan block at 0.999 with coupling 0.1: a perturbation of 1e-25 reaches the unit
    circle, so no computation in double precision can prove either verdict."""
    A = hidden(jordan(0.999, 12, 0.1), np.random.default_rng(2))
    c = certify_stability(SchurForm(A, 1.0))
    assert c.verdict == "uncertified" and not c.certified
    # The verdict to act on then falls back to the computed eigenvalues, and says so.
    assert c.stable == (c.spectral_radius < 1.0)


def test_a_badly_scaled_realisation_is_proved_after_balancing():
    """States scaled over eight decades (as a controller's realisation can be): ``||A||`` ~ 1e6, and the
    rounding bound of the Stein check on ``A`` itself swamps the proof; on the balanced matrix it holds."""
    rng = np.random.default_rng(3)
    n = 12
    T = np.triu(rng.standard_normal((n, n)) * 0.3, 1) + np.diag(rng.uniform(0.5, 0.995, n))
    d = np.logspace(0, 8, n)
    A = (hidden(T, rng) * d[:, None]) / d[None, :]
    form = SchurForm(A, 1.0)
    c = certify_stability(form)
    assert c.verdict == "stable" and c.balanced
    assert c.radius_bound >= float(np.max(np.diag(T)))


def test_eigenvalues_on_the_unit_circle_are_not_certified():
    c = certify_stability(SchurForm(np.diag([1.0, 0.5]), 1.0))  # a sampled integrator
    assert not c.certified and not c.stable


def test_the_scorer_carries_the_certificate():
    p = problems.get("doyle")
    s = score(p, lqg_solution(p).controller)
    assert s.stable and s.stability_certified
    assert s.spectral_radius <= s.spectral_radius_bound < 1.0
    assert s.stein_residual < 1e-6
    row = s.to_dict()
    assert row["stability_certified"] is True and row["minimal_order"] == 2


@pytest.mark.parametrize("n", [0, 1])
def test_tiny_orders(n):
    c = certify_stability(SchurForm(np.full((n, n), 0.5), 1.0))
    assert c.verdict == "stable" and c.radius_bound <= 0.5 + 1e-12 or n == 0


def test_the_results_table_marks_verdicts_no_certificate_proves():
    rows = [{"status": "ok", "stable": True, "stability_certified": True},
            {"status": "ok", "stable": True, "stability_certified": False},
            {"status": "failed", "stable": False, "stability_certified": True}]
    assert COLUMNS["stable"].cell(Group(rows)) == "2/3 (1 not certified)"
    assert COLUMNS["stable"].cell(Group(rows[:1] + rows[2:])) == "1/2"
