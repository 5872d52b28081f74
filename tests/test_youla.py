"""youla-frontier and its building block: the Youla parametrisation's affine maps, exact quadratic cost and basis."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import bench
import methods
import problems
from bench.kernel.errors import InvalidDataError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import freqresp
from bench.kernel.riccati import stabilising_dare
from bench.kernel.scoring import closed_loop, exact_cost, input_sensitivity
from bench.toolkit import youla
from bench.toolkit.environment import EnvSpec
from bench.toolkit.frequencies import local_maxima
from bench.toolkit.generalized_plant import disk_channel, h2_channel

METHOD = methods.get("youla-frontier")
MIXED = youla.Basis(poles=(0.0, 0.5, 0.9, 0.97, 0.5))


def _params(**kw):
    return {**METHOD.defaults(), **kw}


def test_the_basis_is_orthonormal_and_matches_its_closed_form():
    A, B, _, _ = MIXED.realisation()
    # Orthonormal in H2 <=> the controllability Gramian of (A, B) is the identity.
    assert np.allclose(scipy.linalg.solve_discrete_lyapunov(A, B @ B.T), np.eye(5), atol=1e-12)
    z = np.exp(1j * np.array([0.0, 0.3, 2.0]))
    expected, allpass = [], np.ones_like(z)
    for a in MIXED.poles:
        expected.append(np.sqrt(1 - a * a) / (z - a) * allpass)
        allpass = allpass * (1 - a * z) / (z - a)
    assert np.allclose(MIXED.response(z), np.array(expected).T, atol=1e-13)


def test_a_zero_pole_basis_is_the_finite_impulse_response():
    A, B, C, D = youla.laguerre(4, 0.0).realisation()
    impulse = [D[:, 0]] + [(C @ np.linalg.matrix_power(A, t - 1) @ B)[:, 0] for t in range(1, 6)]
    assert np.array_equal(np.array(impulse), np.vstack([np.zeros(4), np.eye(4), np.zeros(4)]))


@pytest.mark.parametrize("name", ["doyle", "distillation"])
@pytest.mark.parametrize("current", [False, True])
def test_the_affine_maps_equal_the_closed_loop_of_the_realised_controller(name, current):
    P = problems.get(name)
    sol = lqg_solution(P)
    basis = youla.Basis(poles=(0.3, 0.8, 0.95), current=current)
    q = np.random.default_rng(0).normal(size=basis.size * P.n_inputs * P.n_outputs) * 0.1
    K = youla.controller(P.A, P.B, P.C, sol.F, sol.H, basis, q, P.Ts)
    assert K.order == P.n_states + 3 * P.n_outputs and K.is_delayed != current
    w = np.array([0.0, 1e-3, 0.05, 0.7, np.pi])
    for channel in (disk_channel(P), h2_channel(P)):
        a, M = youla.frequency_coefficients(youla.youla_maps(channel, sol.F, sol.H), basis, w)
        Acl, Bcl, Ccl, Dcl = channel.close(K)  # the generalised plant closed by the realised controller
        direct = freqresp(Acl, Bcl, Ccl, Dcl, np.exp(1j * w)).transpose(0, 2, 1).reshape(len(w), -1)
        assert np.max(np.abs(a + M @ q - direct)) <= 1e-9 * np.max(np.abs(direct))
    # and the disk channel is the scorer's own input sensitivity minus I/2
    S = freqresp(*input_sensitivity(closed_loop(P, K)), np.exp(1j * w)) - 0.5 * np.eye(P.n_inputs)
    a, M = youla.frequency_coefficients(youla.youla_maps(disk_channel(P), sol.F, sol.H), basis, w)
    S = S.transpose(0, 2, 1).reshape(len(w), -1)
    assert np.max(np.abs(a + M @ q - S)) <= 1e-9 * np.max(np.abs(S))  # |S| reaches 1.5e3 at w = 0 on Doyle


@pytest.mark.parametrize("name", ["doyle", "flexible", "distillation", "boeing747-lateral"])
def test_the_quadratic_is_the_scorers_exact_cost(name):
    P = problems.get(name)
    sol = lqg_solution(P)
    basis = youla.Basis(poles=(0.5, 0.9, 0.0, 0.99), current=True)
    quad = youla.h2_quadratic(youla.youla_maps(h2_channel(P), sol.F, sol.H), basis)
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = rng.normal(size=basis.size * P.n_inputs * P.n_outputs) * 0.05
        J = exact_cost(P, youla.controller(P.A, P.B, P.C, sol.F, sol.H, basis, q, P.Ts))
        # both are exact (Lyapunov) computations; 1e-13 was measured, 1e-9 leaves room for conditioning
        assert quad(q) == pytest.approx(J, rel=1e-9)


def test_around_the_lqg_controller_the_delayed_cost_has_no_linear_term():
    # LQG is optimal among delayed controllers, so its Youla parameter Q = 0 is a stationary point.
    for name in ("doyle", "flexible", "distillation"):
        P = problems.get(name)
        sol = lqg_solution(P)
        quad = youla.h2_quadratic(youla.youla_maps(h2_channel(P), sol.F, sol.H), youla.Basis((0.5, 0.9)))
        assert quad.j0 == pytest.approx(sol.cost, rel=1e-10)
        assert np.max(np.abs(quad.d)) <= 1e-10 * sol.cost


def test_around_another_central_controller_the_unconstrained_optimum_approaches_lqg():
    P = problems.get("flexible")
    sol = lqg_solution(P)
    # a poorly tuned observer-based controller: ten times the state weight, unit process noise
    F = stabilising_dare(P.A, P.B, 10.0 * P.Q, P.R, P.N)[1]
    H = stabilising_dare(P.A.T, P.C.T, np.eye(P.n_states), P.V, np.zeros((P.n_states, P.n_outputs)))[1].T
    maps = youla.youla_maps(h2_channel(P), F, H)
    costs = []
    for n in (4, 16, 64):
        quad = youla.h2_quadratic(maps, youla.laguerre(n, 0.95))
        q = np.linalg.lstsq(quad.Hq, -quad.d, rcond=None)[0]
        J = exact_cost(P, youla.controller(P.A, P.B, P.C, F, H, youla.laguerre(n, 0.95), q, P.Ts))
        assert quad(q) == pytest.approx(J, rel=1e-8)
        costs.append(J / sol.cost)
    assert costs[0] > costs[1] > costs[2] >= 1.0 - 1e-9
    assert costs[2] - 1.0 < 0.5 * (costs[0] - 1.0)  # measured: 1.054, 1.048, 1.014 (J_LQG = 1)


def test_a_central_controller_that_does_not_stabilise_is_refused():
    P = problems.get("doyle")
    sol = lqg_solution(P)
    with pytest.raises(InvalidDataError, match="F"):
        youla.youla_maps(h2_channel(P), np.zeros_like(sol.F), sol.H)


def test_a_target_below_the_lqg_margin_gives_lqg():
    P = problems.get("doyle")
    syn = METHOD.synthesize(P, _params(m_d=1.0003, n_basis=8), 0)  # LQG's m_d is 1.00065
    s = bench.score(P, syn.controller)
    assert s.cost_ratio == pytest.approx(1.0, abs=1e-9)
    assert syn.info["solves"] == 1


@pytest.mark.parametrize("m_d, best_fixed_order", [(1.2, 2.03), (1.4, 2.672)])
def test_on_doyle_it_meets_the_target_below_every_fixed_order_result(m_d, best_fixed_order):
    # best_fixed_order: structured-frontier's cheapest result of orders 2 and 3 at this target
    P = problems.get("doyle")
    s = bench.score(P, METHOD.synthesize(P, _params(m_d=m_d, n_basis=16), 0).controller)
    assert s.stable and s.m_d >= m_d * (1 - 1e-9)
    assert s.cost_ratio < best_fixed_order


def test_the_cost_does_not_increase_with_the_basis():
    P = problems.get("flexible")
    ratios = [bench.score(P, METHOD.synthesize(P, _params(m_d_factor=1.5, n_basis=n), 0).controller).cost_ratio
              for n in (4, 8, 16)]
    # nested bases: a larger basis can only do better, up to the conic solver's tolerance (1e-7)
    assert ratios[0] >= ratios[1] * (1 - 1e-6) and ratios[1] >= ratios[2] * (1 - 1e-6)
    assert ratios[0] > ratios[2]


def test_several_inputs_are_constrained_through_the_unstructured_norm():
    P = problems.get("distillation")
    target = 1.25 * bench.score(P, lqg_solution(P).controller).m_d
    syn = METHOD.synthesize(P, _params(n_basis=4), 0)
    s = bench.score(P, syn.controller)
    assert s.stable and s.m_d >= target * (1 - 1e-9)
    assert syn.info["cost_ratio_model"] == pytest.approx(s.cost_ratio, rel=1e-9)


@pytest.mark.slow  # 10-20 s; tests/test_multiloop_margin.py scores the same controller, stored, in CI
def test_on_dis1_at_twice_the_lqg_margin_the_cell_is_ok():
    P = problems.get("DIS1")
    syn = METHOD.synthesize(P, _params(m_d_factor=2, n_basis=4), 0)  # raises if the scorer disagrees
    s = bench.score(P, syn.controller)
    assert s.stable and s.m_d >= syn.info["m_d_target"] * (1 - 1e-9)


def test_bad_settings_name_the_field():
    with pytest.raises(InvalidDataError, match="poles"):
        METHOD.synthesize(problems.get("doyle"), _params(poles=(1.2,)), 0)
    with pytest.raises(InvalidDataError, match="poles"):
        youla.Basis(poles=())
    spec = EnvSpec(name="x", n_inputs=4, n_outputs=6, dt=0.1, n_states=8)
    assert "Youla coefficients" in METHOD.supports(spec, _params(n_basis=4))
    assert METHOD.supports(EnvSpec(name="x", n_inputs=1, n_outputs=6, dt=0.1, n_states=8), _params()) is None


def test_local_maxima_above_a_bound():
    w = np.linspace(0, 1, 11)
    g = np.array([3, 1, 2, 1, 0, 5, 0, 1, 1, 0, 2.5])
    assert local_maxima(w, g, 2.0).tolist() == [0.0, 0.5, 1.0]


def test_when_clarabel_fails_scs_solves_and_the_exact_check_still_decides(monkeypatch):
    import cvxpy as cp

    from bench.toolkit import lmi

    def failing(problem):
        raise cp.error.SolverError("Solver 'CLARABEL' failed.")

    monkeypatch.setattr(lmi, "run_clarabel", failing)
    P = problems.get("doyle")
    syn = METHOD.synthesize(P, _params(m_d=1.2, n_basis=8), 0)
    assert syn.solver_status.startswith("clarabel solver_error, scs optimal")
    s = bench.score(P, syn.controller)
    assert s.m_d >= 1.2 * (1 - 1e-9) and s.cost_ratio == pytest.approx(2.062, rel=2e-3)  # Clarabel's: 2.0616
