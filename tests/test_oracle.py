"""The exact policy oracle against an independent adjoint formula, finite differences and the scorer."""

import math

import numpy as np
import pytest
import scipy.linalg

import problems
from bench.kernel.scoring import exact_cost
from bench.toolkit.oracle import PolicyOracle, adjoint_gradient, closed_loop_data
from bench.toolkit.policies import make

# Well-conditioned points: closed-loop spectral radius <= ~0.95, so J is smooth on the FD scale.
# (Near theta_LQG on Doyle the loop has poles at 0.998 and FD needs h < 1e-6 to converge.)
CASES = [
    ("doyle", make("companion", 2), [-0.1095, -0.0491, -21.02, 23.21]),
    ("flexible", make("controllable", 3), None),
]


def _stable_point(p, par, lo, hi, seed=0):
    rng = np.random.default_rng(seed)
    while True:
        th = rng.uniform(lo, hi)
        Acl, _, _ = closed_loop_data(p, par, th)
        if np.max(np.abs(np.linalg.eigvals(Acl))) < 0.97:
            return th


@pytest.fixture(scope="module", params=["doyle", "flexible"])
def case(request):
    p = problems.get(request.param)
    if request.param == "doyle":
        par = make("companion", 2)
        th = _stable_point(p, par, [-0.2, -0.2, -40, 0], [0, 0, 0, 40], seed=3)
    else:
        par = make("controllable", 3)
        th = _stable_point(p, par, [0, -2, 0, -0.1, 0, -0.3], [1, 0, 2, 0, 0.3, 0])
    return p, par, th


@pytest.mark.parametrize("jit", [False, True])
def test_cost_and_gradient_match_adjoint_and_scorer(case, jit):
    p, par, th = case
    res = PolicyOracle(p, par, jit=jit)(th)
    J, g = adjoint_gradient(p, par, th)
    # Both are exact formulas solved in double precision; 1e-8 leaves room for the
    # conditioning of the Lyapunov solves (kappa ~ 1e3..1e5 here).
    assert res.cost[0] == pytest.approx(exact_cost(p, par.controller(th, p.Ts)), rel=1e-9)
    assert res.cost[0] == pytest.approx(J, rel=1e-9)
    np.testing.assert_allclose(res.gradient[0], g, rtol=1e-6, atol=1e-9 * np.abs(g).max())


def test_adjoint_matches_central_differences(case):
    p, par, th = case
    _, g = adjoint_gradient(p, par, th)
    fd = np.empty_like(g)
    for i in range(th.size):
        h = 1e-6 * max(1.0, abs(th[i]))
        e = np.zeros_like(th)
        e[i] = h
        fd[i] = (adjoint_gradient(p, par, th + e)[0] - adjoint_gradient(p, par, th - e)[0]) / (2 * h)
    # Central differences with h = 1e-6: truncation O(h^2 J''') and rounding O(eps J / h) are below 1e-6
    # relative to |g|_max at these well-conditioned points.
    np.testing.assert_allclose(fd, g, rtol=1e-6, atol=1e-6 * np.abs(g).max())


def test_input_gain_matches_scorer_on_perturbed_plant():
    from dataclasses import replace

    p = problems.get("doyle")
    par = make("companion", 2)
    th = np.array(p.reference["theta_lqg"])
    oracle = PolicyOracle(p, par)
    for gval in (0.999, 1.0005):
        res = oracle(th, gain=[gval])
        ref = exact_cost(replace(p, B=p.B * gval), par.controller(th, p.Ts))
        assert res.cost[0] == pytest.approx(ref, rel=1e-8) if math.isfinite(ref) else res.cost[0] == math.inf


def test_step_perturbation_is_the_generalised_lyapunov_equation():
    p = problems.get("flexible")
    par = make("controllable", 3)
    th = _stable_point(p, par, [0, -2, 0, -0.1, 0, -0.3], [1, 0, 2, 0, 0.3, 0])
    s = 0.2 ** 2 / 3
    res = PolicyOracle(p, par)(th, var=[s])
    # Reference: vec(X) = (I - A(x)A - s E(x)E)^-1 vec(W) with E = [B; 0][0 CK].
    Acl, Wcl, M = closed_loop_data(p, par, th)
    _, _, CK = par.matrices(th)
    n = p.A.shape[0]
    E = np.vstack([p.B, np.zeros((par.order, 1))]) @ np.hstack([np.zeros((1, n)), CK])
    N = Acl.shape[0]
    X = np.linalg.solve(np.eye(N * N) - np.kron(Acl, Acl) - s * np.kron(E, E), Wcl.ravel()).reshape(N, N)
    assert res.cost[0] == pytest.approx(np.trace(M @ X), rel=1e-9)
    assert res.cost[0] > PolicyOracle(p, par)(th).cost[0]


def test_unstable_rows_are_inf_with_zero_gradient_and_batch_matches_single():
    p = problems.get("doyle")
    par = make("companion", 2)
    rng = np.random.default_rng(0)
    theta = rng.uniform([-0.2, -0.2, -40, 0], [0, 0, 0, 40], size=(3000, 4))
    oracle = PolicyOracle(p, par)
    res = oracle(theta)
    rho = np.array([np.max(np.abs(np.linalg.eigvals(closed_loop_data(p, par, t)[0]))) for t in theta])
    np.testing.assert_array_equal(res.stable, rho < 1)
    assert np.all(np.isinf(res.cost[~res.stable])) and np.all(res.gradient[~res.stable] == 0)
    assert not np.any(np.isnan(res.cost)) and not np.any(np.isnan(res.gradient))
    i = int(np.flatnonzero(res.stable)[0])
    single = oracle(theta[i])
    assert single.cost[0] == pytest.approx(res.cost[i], rel=1e-12)


def test_adjoint_with_scipy_lyapunov_agrees():
    p = problems.get("doyle")
    par = make("companion", 2)
    th = np.array(p.reference["theta_lqg"])
    J1, g1 = adjoint_gradient(p, par, th)
    J2, g2 = adjoint_gradient(p, par, th, lyap=scipy.linalg.solve_discrete_lyapunov)
    assert J1 == pytest.approx(J2, rel=1e-10)
    np.testing.assert_allclose(g1, g2, rtol=1e-8)
