"""structured-frontier: fixed-order least-cost policy with a disk-margin target (methods/structured_frontier.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import bench
import methods
import problems
from bench.harness.runner import resolve
from bench.kernel import blas_threads
from bench.kernel.errors import InvalidDataError, MethodError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.margins import alpha_of
from bench.toolkit.environment import make_environment
from bench.toolkit.frequencies import frequency_grid
from bench.toolkit import margin_search
from bench.toolkit.margin_search import solve_start
from bench.toolkit.policies import make
from bench.toolkit.stabilise import anneal, start_points
from methods.structured_frontier import _Loop

METHOD = methods.get("structured-frontier")


def _run(problem_name: str, target: float, **overrides):
    p = problems.get(problem_name)
    params = resolve(METHOD, problem_name, {"m_d": target, **overrides})
    syn = METHOD.synthesize(p, params, 0)
    return p, syn, bench.score(p, syn.controller)


@pytest.fixture(scope="module")
def doyle_frontier():
    return {t: _run("doyle", t, n_starts=2) for t in (1.1, 1.2, 1.4)}


def test_registered_with_rl_search_defaults():
    assert METHOD.access == "model-based"
    rl = methods.get("rl-search")
    for name in ("doyle", "flexible"):
        mine, theirs = resolve(METHOD, name), resolve(rl, name)
        for key in ("parametrisation", "order", "box_low", "box_high"):
            assert mine[key] == theirs[key], (name, key)


def test_doyle_frontier_feasible_monotone_and_below_rl_and_lmi(doyle_frontier):
    ratios = []
    for target, (p, syn, s) in sorted(doyle_frontier.items()):
        assert s.stable
        assert s.m_d >= target * (1 - 1e-9)
        # The margin is not bought by overshooting the target (active constraint, within 1e-4).
        assert s.m_d <= target * (1 + 1e-4)
        # The method's own facts agree with the scorer (oracle cost vs scorer's Lyapunov solve).
        assert syn.info["cost"] == pytest.approx(s.cost, rel=1e-9)
        assert syn.info["m_d"] == pytest.approx(s.m_d, rel=1e-9)
        assert syn.info["feasible_starts"] >= 1
        ratios.append(s.cost_ratio)
    assert all(a <= b for a, b in zip(ratios, ratios[1:]))
    # Reference numbers (docs/baselines.md): best rl-search trial with m_d >= 1.2
    # had J/J_LQG = 2.74, hinf-lmi 2.338 at >= 1.2 and 3.721 at >= 1.4; h2hinf-lmi 2.454 at 1.2.
    r12, r14 = doyle_frontier[1.2][2].cost_ratio, doyle_frontier[1.4][2].cost_ratio
    assert r12 <= 2.338 and r12 <= 2.74
    assert r14 <= 3.721 and r14 <= 3.92


def test_doyle_margin_cross_checked_on_dense_grid_with_python_control(doyle_frontier):
    import control

    p, syn, s = doyle_frontier[1.2]
    K = syn.controller
    P = control.ss(p.A, p.B, p.C, p.D, p.Ts)
    Kss = control.ss(K.AK, K.BK, K.CK, K.DK, p.Ts)
    L = -Kss * P  # loop broken at the plant input, negative-feedback convention
    w = np.linspace(1e-4, np.pi / p.Ts, 20001)
    S = np.asarray(control.feedback(1, L).frequency_response(w).complex).ravel()
    # A grid can only under-estimate ||S - 1/2||, so its alpha is an upper bound on the exact one.
    alpha_grid = 1.0 / np.max(np.abs(S - 0.5))
    assert alpha_grid >= s.alpha * (1 - 1e-12)
    assert alpha_grid == pytest.approx(s.alpha, rel=1e-6)
    assert s.alpha >= alpha_of(1.2)


def test_flexible_frontier_feasible_and_monotone():
    out = [_run("flexible", t, n_starts=1) for t in (1.2, 1.4)]
    for (p, syn, s), t in zip(out, (1.2, 1.4)):
        assert s.stable and s.m_d >= t * (1 - 1e-9)
        assert syn.info["parametrisation"] == "controllable-3"
    assert out[0][2].cost_ratio <= out[1][2].cost_ratio


def test_infeasible_target_is_a_method_error():
    # No stabilising controller of any order reaches m_d = 3.5 on Doyle. S = 1/(1 + L) is analytic
    # outside the unit disc, S(inf) = 1 (strictly proper loop), and S has a double zero at the plant's
    # unstable double pole p = 1.1052. With G(zeta) = alpha (S(1/zeta) - 1/2), |G| <= 1 on the disc,
    # G(0) = alpha/2, G(q) = -alpha/2 and G'(q) = 0 at q = 1/p. Schwarz-Pick bounds the pseudo-hyperbolic
    # distance of G(0) and G(q) by q (one zero), and by q^2 when G'(q) = 0 (Dieudonne's lemma: compose
    # with the disc automorphisms taking q and G(q) to 0, then Schwarz for a double zero).
    # With x = alpha/2: 2x/(1 + x^2) <= q^k, k = 1 or 2 (docs/baselines.md).
    p = problems.get("doyle")
    poles = np.linalg.eigvals(p.A)
    # a double pole (Jordan block) at e^Ts = 1.1052, as the seed prints the sampled plant (4 digits)
    assert poles[0] == poles[1] and poles[0].real == pytest.approx(math.exp(p.Ts), abs=1e-4)
    q = 1.0 / poles[0].real

    def m_d_bound(k: int) -> float:
        x = (1.0 - math.sqrt(1.0 - q ** (2 * k))) / q ** k
        return (2.0 + 2.0 * x) / (2.0 - 2.0 * x)

    assert m_d_bound(1) == pytest.approx(4.473, abs=1e-3)
    assert m_d_bound(2) == pytest.approx(3.167, abs=1e-3)
    with pytest.raises(MethodError, match="no start reached m_d >= 3.5"):
        METHOD.synthesize(p, resolve(METHOD, "doyle", {"m_d": 3.5, "n_starts": 2}), 0)


def test_a_start_whose_phase_one_stalls_below_target_still_reaches_it_in_the_rounds(monkeypatch):
    # Phase 1 (grid margin maximised in epigraph form) can end below target: at its iteration limit,
    # or in a stalled line search on a badly scaled form such as two-mass-spring's companion-4. Where
    # it ends depends on rounding, so here it stalls outright (returns its start unchanged) and the
    # SLSQP rounds must reach the target from the annealed start itself: two-mass-spring,
    # companion-4, target m_d_LQG x 1.1 = 1.1795, the third of the four annealed starts of seed 0.
    p = problems.get("two-mass-spring")
    par = make("companion", 4)
    loop = _Loop(p, par)
    with blas_threads.limited(1):  # as synthesize runs them
        points = start_points(np.random.default_rng(0), 4, par.n_theta, 1e-3)
        start = anneal(make_environment(p), par, points).theta[2]
    target = 1.1 * bench.score(p, lqg_solution(p).controller).m_d
    assert loop.exact_alpha(start)[0] < alpha_of(target)
    stalled: list[np.ndarray] = []

    def stall(loop, u0, *args):
        stalled.append(u0.copy())
        return u0.copy(), 0

    monkeypatch.setattr(margin_search, "_raise_margin", stall)
    ones, grid = np.ones(par.n_theta), frequency_grid(128)
    with blas_threads.limited(1):  # as synthesize runs them
        res = solve_start(loop, start, np.zeros(par.n_theta), ones, alpha_of(target), grid, 200)
    assert len(stalled) == 1 and res["phase1"] and res["feasible"] and res["rounds"] >= 1
    s = bench.score(p, par.controller(res["theta"], p.Ts))
    assert s.stable and s.m_d >= target * (1 - 1e-9) and s.cost_ratio < 1.3


@pytest.mark.parametrize("bad", [1.0, 0.5, -2.0])
def test_bad_target_names_the_field(bad):
    p = problems.get("doyle")
    with pytest.raises(InvalidDataError, match="m_d"):
        METHOD.synthesize(p, resolve(METHOD, "doyle", {"m_d": bad}), 0)


def test_bad_counts_name_the_field():
    p = problems.get("doyle")
    with pytest.raises(InvalidDataError, match="n_starts"):
        METHOD.synthesize(p, resolve(METHOD, "doyle", {"n_starts": 0}), 0)


def _mimo_point():
    """distillation (2 x 2) with a block-companion order-2 policy at a stabilising point (annealed)."""
    p = problems.get("distillation")
    par = make("block-companion", 2, 2, 2)
    theta0 = start_points(np.random.default_rng(0), 1, par.n_theta, 1e-3)
    res = anneal(make_environment(p), par, theta0)
    return p, par, res.theta[0] * (1.0 + 0.1 * np.random.default_rng(1).standard_normal(par.n_theta))


@pytest.mark.parametrize("case", ["doyle", "distillation"])
def test_sensitivity_and_radius_gradients_match_finite_differences(case):
    if case == "doyle":
        p, par = problems.get("doyle"), make("companion", 2)
        theta = np.array(p.reference["theta_lqg"]) * np.array([1.0, 1.3, 1.1, 1.1])
    else:
        p, par, theta = _mimo_point()
    loop = _Loop(p, par)
    freqs = frequency_grid(32)
    sig, g = loop.sensitivity_peaks(theta, freqs)
    rho, gr = loop.spectral_radius(theta)
    for i in range(theta.size):
        h = 1e-6 * max(1.0, abs(theta[i]))
        e = np.zeros_like(theta)
        e[i] = h
        sp, _ = loop.sensitivity_peaks(theta + e, freqs, grad=False)
        sm, _ = loop.sensitivity_peaks(theta - e, freqs, grad=False)
        np.testing.assert_allclose(g[:, i], (sp - sm) / (2 * h), rtol=1e-5, atol=1e-6 * np.max(np.abs(g)))
        rp, _ = loop.spectral_radius(theta + e, grad=False)
        rm, _ = loop.spectral_radius(theta - e, grad=False)
        assert gr[i] == pytest.approx((rp - rm) / (2 * h), rel=1e-5, abs=1e-9)
    # The quadratic model of the closed loop is the scorer's interconnection.
    cl = bench.kernel.scoring.closed_loop(p, par.controller(theta, p.Ts))
    Acl, Bd, Ux = loop.parts(theta)
    np.testing.assert_allclose(Acl, cl.Acl, atol=1e-12)
    np.testing.assert_allclose(Bd, cl.Bd_cl, atol=1e-12)
    np.testing.assert_allclose(Ux, cl.Ux, atol=1e-12)
    # And the sensitivity peak on the grid never exceeds the exact H-infinity norm.
    alpha, _ = loop.exact_alpha(theta)
    assert alpha > 0 and np.max(sig) <= (1.0 / alpha) * (1 + 1e-10)


def test_lqg_is_the_low_target_limit():
    # Below the LQG's own margin the constraint is inactive and SLSQP returns the LQG cost.
    p = problems.get("doyle")
    target = 1.0005  # LQG m_d = 1.000653
    syn = METHOD.synthesize(p, resolve(METHOD, "doyle", {"m_d": target, "n_starts": 1}), 0)
    s = bench.score(p, syn.controller)
    assert s.cost_ratio == pytest.approx(1.0, abs=1e-6)
    assert s.cost == pytest.approx(lqg_solution(p).cost, rel=1e-6)
