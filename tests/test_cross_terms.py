"""Cross weight ``N`` and correlated noises ``S = E[w v']``: LQG, the exact cost, simulation, the
generalised plant and rollouts, each against an independent computation.

The problem is random (seeded) with a joint cost weight and a joint noise covariance that are
positive definite, so every cross term is active.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from bench.kernel.closed_loop import interconnect
from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidProblemError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import dlyap
from bench.kernel.scoring import closed_loop, exact_cost
from bench.kernel.simulate import MonteCarlo, simulate_cost
from bench.toolkit.generalized_plant import h2_channel
from bench.toolkit.rollout import LinearPlant, rollout_costs
from problems.problem import Problem


def _joint_psd(rng: np.random.Generator, size: int) -> np.ndarray:
    F = rng.standard_normal((size, size))
    return F @ F.T / size + 0.1 * np.eye(size)


def correlated_problem(seed: int = 3, n: int = 4, m: int = 2, p: int = 2, q: int = 3) -> Problem:
    """A stable random plant with N != 0 and S != 0 (both joint matrices positive definite)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.95 / np.max(np.abs(np.linalg.eigvals(A)))
    H = _joint_psd(rng, n + m)
    Sigma = _joint_psd(rng, q + p)
    return Problem(name="correlated", A=A, B=rng.standard_normal((n, m)), Bw=rng.standard_normal((n, q)),
                   C=rng.standard_normal((p, n)), Q=H[:n, :n], R=H[n:, n:], N=H[:n, n:],
                   W=Sigma[:q, :q], V=Sigma[q:, q:], S=Sigma[:q, q:], Ts=0.1)


@pytest.fixture(scope="module")
def problem() -> Problem:
    return correlated_problem()


def test_lqg_gains_match_python_control(problem):
    """The LQR gain F from ``control.dlqr`` with ``N``; the predictor gain from ``control.dlqe`` on the decorrelated
    plant ``A - Bw S V^-1 C`` with process noise ``W - S V^-1 S'``, plus the known-input term
    ``Bw S V^-1`` (python-control's ``dlqe`` has no cross covariance; this is the textbook reduction)."""
    sol = lqg_solution(problem)
    F, Pc, _ = control.dlqr(problem.A, problem.B, problem.Q, problem.R, problem.N)
    np.testing.assert_allclose(sol.F, F, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sol.Pc, Pc, rtol=1e-9, atol=1e-12)
    SV = problem.S @ np.linalg.inv(problem.V)
    A_dec = problem.A - problem.Bw @ SV @ problem.C
    W_dec = problem.W - SV @ problem.S.T
    Wx_dec = problem.Bw @ W_dec @ problem.Bw.T
    H_dec, Pe, _ = control.dlqe(A_dec, np.eye(problem.n_states), problem.C, 0.5 * (Wx_dec + Wx_dec.T), problem.V)
    np.testing.assert_allclose(sol.Pe, Pe, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sol.H, np.asarray(H_dec) + problem.Bw @ SV, rtol=1e-9, atol=1e-12)


def test_closed_form_cost_equals_the_lyapunov_cost(problem):
    """``tr(Q Pe) + tr(Pc H Omega H')`` (predictor orthogonality) and the scorer's ``tr(Q_cl X)`` agree."""
    sol = lqg_solution(problem)
    assert exact_cost(problem, sol.controller) == pytest.approx(sol.cost, rel=1e-10)


def test_lqg_is_a_local_minimum_with_cross_terms(problem):
    """Moving the LQG controller's matrices in random directions raises the exact cost at second order:
    a gain that ignored N or S would be off the minimum at first order (difference O(eps))."""
    sol = lqg_solution(problem)
    K0 = sol.controller
    rng = np.random.default_rng(0)
    J0 = sol.cost
    for _ in range(5):
        dA, dB, dC = (rng.standard_normal(x.shape) for x in (K0.AK, K0.BK, K0.CK))
        rises = []
        for eps in (1e-3, 2e-3):
            K = Controller(AK=K0.AK + eps * dA, BK=K0.BK + eps * dB, CK=K0.CK + eps * dC, dt=K0.dt)
            rises.append(exact_cost(problem, K) - J0)
        assert min(rises) > -1e-10 * J0
        # second order: doubling eps multiplies the rise by about 4 (not 2)
        assert rises[1] / rises[0] == pytest.approx(4.0, rel=0.05)


def test_monte_carlo_agrees_with_the_exact_cost(problem):
    """Simulation draws (w, v) jointly and adds 2 x'N u: the exact cost lies in its 99.9% interval."""
    sol = lqg_solution(problem)
    ctrl = Controller(AK=sol.controller.AK, BK=1.3 * sol.controller.BK, CK=0.8 * sol.controller.CK,
                      dt=problem.Ts)
    cl = closed_loop(problem, ctrl)
    mean, hw = simulate_cost(cl, problem, MonteCarlo(episodes=400, steps=3000, seed=1))
    exact = exact_cost(problem, ctrl)
    # hw is a 95% half-width; 3.29 / 1.96 of it is the 99.9% one (the test may fail 1 time in 1000)
    assert abs(mean - exact) < hw * 3.29 / 1.96


def test_rollouts_agree_with_the_exact_cost(problem):
    """The rollout loop draws w given v (conditional law) and weights 2 x'N u."""
    sol = lqg_solution(problem)
    plant = LinearPlant.from_problem(problem)
    costs = rollout_costs(plant, [sol.controller], episodes=400, steps=3000, seed=2, burn_in=200)[0]
    hw = 3.29 * costs.std(ddof=1) / math.sqrt(costs.size)
    assert abs(costs.mean() - sol.cost) < hw


def test_process_noise_needs_the_sensor_noise_when_correlated(problem):
    plant = LinearPlant.from_problem(problem)
    with pytest.raises(Exception, match="v"):
        plant.process_noise(np.random.default_rng(0), (3,))


def test_generalised_plant_h2_norm_is_the_exact_cost(problem):
    """The squared H2 norm of [w; v] -> [z_x; z_u] built from the joint square roots is the LQG cost."""
    ctrl = lqg_solution(problem).controller
    Acl, Bcl, Ccl, Dcl = h2_channel(problem).close(ctrl)
    X = dlyap(Acl, Bcl @ Bcl.T)
    h2_squared = float(np.trace(Ccl @ X @ Ccl.T) + np.trace(Dcl @ Dcl.T))
    assert h2_squared == pytest.approx(exact_cost(problem, ctrl), rel=1e-9)


def test_state_noise_and_cost_weight_with_cross_terms(problem):
    """ClosedLoop's covariance increment and weight against the stacked definitions."""
    ctrl = lqg_solution(problem).controller
    cl = interconnect(problem.A, problem.B, problem.Bw, problem.C, problem.D, ctrl)
    G = np.hstack([cl.Bw_cl, cl.Bv_cl])
    np.testing.assert_allclose(cl.state_noise(problem.W, problem.V, problem.S), G @ problem.noise_covariance @ G.T,
                               atol=1e-12)
    n = problem.n_states
    E = np.vstack([np.hstack([np.eye(n), np.zeros((n, ctrl.order))]), cl.Ux])
    np.testing.assert_allclose(cl.cost_weight(problem.Q, problem.R, problem.N), E.T @ problem.cost_weight @ E,
                               atol=1e-12)


@pytest.mark.parametrize("field, kwargs", [
    ("N", {"N": 10.0 * np.ones((2, 1))}),
    ("S", {"S": 10.0 * np.ones((1, 1))}),
    ("N", {"N": np.ones((3, 1))}),
    ("S", {"S": np.ones((2, 2))}),
])
def test_indefinite_or_misshaped_cross_terms_are_refused(field, kwargs):
    base = dict(name="x", A=0.5 * np.eye(2), B=[[1.0], [0.0]], Bw=[[1.0], [1.0]], C=[[1.0, 1.0]],
                Q=np.eye(2), R=[[1.0]], W=[[1.0]], V=[[1.0]], Ts=1.0)
    with pytest.raises(InvalidProblemError) as info:
        Problem(**base, **kwargs)
    assert info.value.field == field
