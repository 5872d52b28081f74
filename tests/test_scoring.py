"""The scorer against the seed's printed values and independent tools.

References: the seed (Venkataraman & Seiler) Sections III-A and IV; python-control's ``dlqr``/``dlqe``
and ``disk_margins``; scipy's DARE; a closed-loop eigenvalue sweep for classical margins; Monte Carlo.
"""

import math

import control
import numpy as np
import pytest
import scipy.linalg

import bench
import problems
from bench.kernel.closed_loop import interconnect
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.margins import DISK_MARGIN_TOL, MULTILOOP_TOL, sensitivity_disk_margin
from bench.kernel.scoring import closed_loop, input_sensitivity
from bench.kernel.simulate import MonteCarlo


@pytest.fixture(scope="module")
def doyle():
    return problems.get("doyle")


@pytest.fixture(scope="module")
def flexible():
    return problems.get("flexible")


def companion(theta, dt):
    t1, t2, t3, t4 = theta
    return bench.Controller(AK=[[0, t1], [1, t2]], BK=[[1], [0]], CK=[[t3, t4]], dt=dt)


# ----------------------------------------------------------------------------- paper values
def test_doyle_lqg_matches_the_seed(doyle):
    sol = lqg_solution(doyle)
    ref = doyle.reference
    # The seed computed with unrounded matrices and printed 4-decimal ones: 0.3% covers the rounding.
    np.testing.assert_allclose(sol.F, ref["K"], rtol=3e-3)  # the seed's K and L are F and H
    np.testing.assert_allclose(sol.H, ref["L"], rtol=3e-3)
    s = bench.score(doyle, sol.controller)
    assert s.stable
    assert float(f"{s.cost:.4g}") == ref["J_lqg"]  # 1.373e5 to 4 significant digits
    assert round(s.gain_margin_low, 4) == ref["gain_margins"][0]
    assert round(s.gain_margin_high, 4) == ref["gain_margins"][1]
    assert round(s.phase_margin_deg, 3) == ref["phase_margin_deg"]
    assert round(s.m_d, 4) == ref["m_d"]
    assert s.cost_ratio == pytest.approx(1.0, abs=1e-9)


def test_flexible_lqg_matches_the_seed(flexible):
    sol = lqg_solution(flexible)
    ref = flexible.reference
    np.testing.assert_allclose(sol.F, ref["K"], atol=5e-4)  # 3 digits as printed
    np.testing.assert_allclose(sol.H, ref["L"], atol=5e-4)
    s = bench.score(flexible, sol.controller)
    assert round(s.cost, 5) == ref["J_lqg"]
    assert s.m_d == pytest.approx(ref["m_d"], abs=3e-4)


def test_theta_lqg_in_companion_form_is_nearly_optimal(doyle):
    s = bench.score(doyle, companion(doyle.reference["theta_lqg"], doyle.Ts))
    # The seed prints theta_LQG to 3-4 significant digits; the rounding costs under 0.1%.
    assert s.stable and 1.0 <= s.cost_ratio < 1.001


def test_the_seeds_printed_rl_parameters_scored(doyle):
    ref = doyle.reference
    theta = np.array(ref["theta_rl"])
    s = bench.score(doyle, companion(theta, doyle.Ts))
    pinned = ref["theta_rl_scored"]  # what the scorer computes from the printed digits
    assert s.stable
    assert s.cost == pytest.approx(pinned["J"], rel=1e-6) and s.cost_ratio == pytest.approx(pinned["J_ratio"], rel=1e-6)
    assert s.m_d == pytest.approx(pinned["m_d"], rel=1e-6)
    assert [s.gain_margin_low, s.gain_margin_high] == pytest.approx(pinned["gain_margins"], rel=1e-6)
    assert s.phase_margin_deg == pytest.approx(pinned["phase_margin_deg"], rel=1e-4)
    # The printed digits' rounding (half a unit in the last place: 5e-5 on theta_1..3, 5e-3 on
    # theta_4): on the 3^4 grid of that box J stays within [1.525e5, 1.713e5] and the phase
    # margin within [0.469, 0.707] deg, so the printed J_rl = 1.488e5 and 0.331 deg do not follow
    # from the printed parameters, while the printed m_d = 1.009 and upper gain margin 1.0109 could.
    half = np.array([5e-5, 5e-5, 5e-5, 5e-3])
    grid = [bench.score(doyle, companion(theta + half * np.array(c), doyle.Ts))
            for c in np.array(np.meshgrid(*[[-1, 0, 1]] * 4)).reshape(4, -1).T]
    costs = [g.cost for g in grid]
    assert 1.52e5 < min(costs) and max(costs) < 1.72e5 and ref["J_rl"] < min(costs)
    assert ref["rl_phase_margin_deg"] < min(g.phase_margin_deg for g in grid)
    assert min(g.m_d for g in grid) < ref["rl_m_d"] < max(g.m_d for g in grid)
    assert min(g.gain_margin_high for g in grid) < ref["rl_gain_margins"][1] < max(g.gain_margin_high for g in grid)


# ------------------------------------------------------------------- independent tools
@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_lqg_gains_agree_with_scipy_dare(name):
    p = problems.get(name)
    sol = lqg_solution(p)
    Pc = scipy.linalg.solve_discrete_are(p.A, p.B, p.Q, p.R)
    F = np.linalg.solve(p.B.T @ Pc @ p.B + p.R, p.B.T @ Pc @ p.A)
    Pe = scipy.linalg.solve_discrete_are(p.A.T, p.C.T, p.Bw @ p.W @ p.Bw.T, p.V)
    H = p.A @ Pe @ p.C.T @ np.linalg.inv(p.C @ Pe @ p.C.T + p.V)
    np.testing.assert_allclose(sol.F, F, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(sol.H, H, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_exact_cost_equals_the_riccati_closed_form(name):
    p = problems.get(name)
    sol = lqg_solution(p)
    # lqg_solution.cost is tr(Q Pe) + tr(Pc L (C Pe C' + V) L'); the scorer solves the closed-loop
    # Lyapunov equation. Two independent routes; agreement to 1e-9 is rounding level for these sizes.
    assert bench.exact_cost(p, sol.controller) == pytest.approx(sol.cost, rel=1e-9)


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_exact_cost_is_inside_the_monte_carlo_interval(name):
    p = problems.get(name)
    s = bench.score(p, lqg_solution(p).controller, monte_carlo=MonteCarlo(episodes=400, steps=1500, seed=3))
    # 95% interval; widen to 3.3 standard errors (99.9%) so the fixed-seed test is not a coin flip.
    assert abs(s.cost_mc - s.cost) <= s.cost_mc_halfwidth * 3.3 / 1.96


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_disk_margin_agrees_with_python_control_on_a_dense_grid(name):
    p = problems.get(name)
    K = lqg_solution(p).controller
    L = -K.to_statespace() * p.plant()
    w = np.linspace(1e-6, np.pi / p.Ts, 100001)
    grid_alpha = float(control.disk_margins(L, w, skew=0.0)[0])
    s = bench.score(p, K)
    assert s.alpha <= grid_alpha * (1 + 1e-9)  # exact value is never above a sampled one
    assert s.alpha == pytest.approx(grid_alpha, rel=1e-4)
    assert bench.disk_margin(L) == pytest.approx(s.alpha, rel=1e-12)


def _stable_gain_interval(p, K, lo, hi, n=20001):
    """Gains k in [lo, hi] (plant input scaled by k) that keep the loop stable, by eigenvalues."""
    ks = np.linspace(lo, hi, n)
    stable = np.array([max(abs(np.linalg.eigvals(interconnect(p.A, p.B * k, p.Bw, p.C, p.D, K).Acl))) < 1
                       for k in ks])
    i = int(np.argmin(abs(ks - 1)))
    a = b = i
    while a > 0 and stable[a - 1]:
        a -= 1
    while b < n - 1 and stable[b + 1]:
        b += 1
    return ks[a], ks[b], ks[1] - ks[0]


@pytest.mark.parametrize("name,lo,hi", [("doyle", 0.97, 1.01), ("flexible", 0.7, 1.02)])
def test_classical_gain_margins_match_an_eigenvalue_sweep(name, lo, hi):
    # python-control's stability_margins is not used as the reference: it misplaces the flexible
    # system's crossings (it reports a gain margin of 0.99996 there); closed-loop eigenvalues are exact.
    p = problems.get(name)
    K = lqg_solution(p).controller
    s = bench.score(p, K)
    k_lo, k_hi, step = _stable_gain_interval(p, K, lo, hi)
    assert s.gain_margin_low == pytest.approx(k_lo, abs=step)
    assert s.gain_margin_high == pytest.approx(k_hi, abs=step)


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_phase_margin_matches_a_complex_rotation_sweep(name):
    p = problems.get(name)
    K = lqg_solution(p).controller
    s = bench.score(p, K)
    step = s.phase_margin_deg / 200
    phis = np.arange(0.0, 2 * s.phase_margin_deg, step)

    def first_unstable(sign):
        for f in phis:
            rot = np.exp(sign * 1j * np.radians(f))
            if max(abs(np.linalg.eigvals(interconnect(p.A, p.B * rot, p.Bw, p.C, p.D, K).Acl))) >= 1:
                return f
        return np.inf

    # The first unstable grid rotation lies within one grid step above the exact margin.
    found = min(first_unstable(+1), first_unstable(-1))
    assert s.phase_margin_deg <= found + 1e-12 <= s.phase_margin_deg + step + 1e-12


def test_disk_guarantees_are_consistent(doyle):
    s = bench.score(doyle, lqg_solution(doyle).controller)
    assert s.m_d == pytest.approx((2 + s.alpha) / (2 - s.alpha))
    assert s.disk_gain_low == pytest.approx((2 - s.alpha) / (2 + s.alpha))
    assert s.disk_phase_margin_deg == pytest.approx(math.degrees(2 * math.atan(s.alpha / 2)))
    # A disk margin is a guaranteed subset of the classical ones (on Doyle both upper gain margins sit
    # at DC and coincide, so allow rounding: 1e-9 relative).
    assert s.gain_margin_low <= s.disk_gain_low * (1 + 1e-9)
    assert s.gain_margin_high >= s.disk_gain_high * (1 - 1e-9)
    assert s.phase_margin_deg >= s.disk_phase_margin_deg * (1 - 1e-9)


# ----------------------------------------------------------------------------- failures
def test_unstable_controller_is_a_result_not_an_exception(doyle):
    s = bench.score(doyle, companion([0.5, 0.5, 1.0, 1.0], doyle.Ts))
    assert not s.stable and s.spectral_radius >= 1
    assert s.cost == math.inf and s.cost_ratio == math.inf
    assert s.alpha == 0 and s.phase_margin_deg == 0
    assert bench.exact_cost(doyle, companion([0.5, 0.5, 1.0, 1.0], doyle.Ts)) == math.inf


@pytest.mark.parametrize("kwargs,field", [
    (dict(AK=[[0.5]], BK=[[1.0, 0.0]], CK=[[1.0]]), "controller.BK"),
    (dict(AK=[[0.5]], BK=[[1.0]], CK=[[1.0], [2.0]]), "controller.CK"),
])
def test_mismatched_controller_sizes_name_the_field(doyle, kwargs, field):
    with pytest.raises(bench.InvalidControllerError, match=field):
        bench.score(doyle, bench.Controller(dt=doyle.Ts, **kwargs))


def test_wrong_sample_time_is_rejected(doyle):
    with pytest.raises(bench.InvalidControllerError, match="controller.dt"):
        bench.score(doyle, companion([0, 0, 0, 0], 0.2))


def test_static_output_feedback_with_feedthrough():
    # Order-0 controller u = DK y on a stable first-order plant: exact cost by hand.
    a, b, c, k, q, r, w, v = 0.5, 1.0, 1.0, -0.2, 1.0, 0.5, 1.0, 0.1
    p = problems.Problem(name="scalar", A=a, B=b, Bw=1.0, C=c, Q=q, R=r, W=w, V=v, Ts=1.0)
    K = bench.Controller(AK=np.zeros((0, 0)), BK=np.zeros((0, 1)), CK=np.zeros((1, 0)), DK=[[k]], dt=1.0)
    acl = a + b * k * c
    X = (w + (b * k) ** 2 * v) / (1 - acl**2)  # stationary variance of x
    # u = k (c x + v): E[u^2] = k^2 (c^2 X + v)
    expected = q * X + r * k**2 * (c**2 * X + v)
    assert bench.exact_cost(p, K) == pytest.approx(expected, rel=1e-12)


def test_controller_round_trips_through_python_control():
    K = bench.Controller(AK=[[0.1, 0.2], [0.3, 0.4]], BK=[[1.0], [2.0]], CK=[[3.0, 4.0]], DK=[[0.5]], dt=0.1)
    back = bench.Controller.from_statespace(K.to_statespace())
    for name in ("AK", "BK", "CK", "DK"):
        np.testing.assert_array_equal(getattr(back, name), getattr(K, name))
    again = bench.Controller.from_dict(K.to_dict())
    assert again.dt == 0.1 and np.array_equal(again.AK, K.AK)
    with pytest.raises(bench.InvalidControllerError, match="dt"):
        bench.Controller.from_statespace(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))


# ----------------------------------------------------------------------------- MIMO
@pytest.mark.parametrize("name", ["distillation", "spinning-satellite", "boeing747-lateral"])
def test_multiloop_disk_margin_is_a_certified_lower_bound(name):
    p = problems.get(name)
    K = lqg_solution(p).controller
    s = bench.score(p, K)
    A, B, C, D = input_sensitivity(closed_loop(p, K))
    unstructured = sensitivity_disk_margin(A, B, C, D, p.Ts).alpha
    # Ordering: full-block margin <= certified multiloop bound (within the branch and bound's level
    # tolerance and the full-block norm's certificate) <= every loop-at-a-time margin (each computed
    # at or above its true value).
    assert unstructured <= s.alpha * (1 + MULTILOOP_TOL + DISK_MARGIN_TOL)
    assert s.alpha == s.alpha_multiloop_low <= s.alpha_multiloop_high
    assert s.alpha <= min(s.alpha_loop)
    # Two channels: mu equals its D-scaled bound, so the bracket closes to the stated tolerance.
    if p.n_inputs == 2:
        assert s.alpha_multiloop_high / s.alpha_multiloop_low - 1 <= MULTILOOP_TOL * (1 + 1e-3)
    # python-control bounds mu with frequency-dependent scalings (ab13md) on a grid: never below ours
    # by more than the grid's resolution.
    L = -K.to_statespace() * p.plant()
    ref = float(control.disk_margins(L, np.linspace(1e-4, np.pi / p.Ts, 3000), skew=0.0)[0])
    assert s.alpha <= ref * (1 + 1e-3)
    # Validity: simultaneous gain changes at every corner of the guaranteed range keep the loop stable.
    lo, hi = s.disk_gain_low * (1 + 1e-6), s.disk_gain_high * (1 - 1e-6)
    for corner in np.array(np.meshgrid(*[[lo, hi]] * p.n_inputs)).reshape(p.n_inputs, -1).T:
        cl = interconnect(p.A, p.B * corner[None, :], p.Bw, p.C, p.D, K)
        assert max(abs(np.linalg.eigvals(cl.Acl))) < 1
