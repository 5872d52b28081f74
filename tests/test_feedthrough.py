"""Plants with feedthrough ``y = C x + D u + v``: the LQG solution, LTR and the scorer.

Independent references: python-control's ``dlqr`` and ``dlqe`` (whose estimator reads
``y - C x_e - D u``), a controller assembled from them with ``control.feedback``, and a Monte Carlo
simulation of plant and controller stepped separately (not the scorer's closed-loop matrices).
"""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest

import problems
from bench import score
from bench.harness import runner
from bench.harness.runner import Cell, run_cell
from bench.kernel.lqg_solution import lqg_solution
from methods.ltr import Ltr


def _with_feedthrough(name: str, seed: int = 0, size: float = 1.0) -> problems.Problem:
    """A built-in problem given a random feedthrough of ``size`` times the size of ``C B``."""
    p = problems.get(name)
    rng = np.random.default_rng(seed)
    scale = size * float(np.linalg.norm(p.C @ p.B)) / math.sqrt(p.n_inputs * p.n_outputs)
    D = scale * rng.standard_normal((p.n_outputs, p.n_inputs))
    return dataclasses.replace(p, name=f"{name}-feedthrough", D=D)


def _python_control_lqg(p: problems.Problem) -> control.StateSpace:
    """``u = -F x_e``, ``x_e+ = A x_e + B u + H (y - C x_e - D u)`` from dlqr and dlqe, closed over ``u``
    by python-control's ``interconnect``."""
    F, _, _ = control.dlqr(p.A, p.B, p.Q, p.R, p.N, method="scipy")
    H, _, _ = control.dlqe(p.A, p.Bw, p.C, p.W, p.V, method="scipy")
    m, q = p.n_inputs, p.n_outputs
    ys, us = [f"y{i}" for i in range(q)], [f"u{i}" for i in range(m)]
    estimator = control.ss(p.A - H @ p.C, np.hstack([H, p.B - H @ p.D]), -F, np.zeros((m, q + m)), p.Ts,
                           inputs=ys + us, outputs=us, name="estimator")
    # The estimator's output u feeds its own input u (connected by name).
    return control.interconnect([estimator], inplist=ys, outlist=us)


# Problems without noise cross-covariance (python-control's dlqe has none).
@pytest.mark.parametrize("name", ["doyle", "flexible", "boeing747-lateral", "HE1", "spinning-satellite"])
def test_lqg_with_feedthrough_is_python_controls(name):
    p = _with_feedthrough(name)
    sol = lqg_solution(p)
    F, _, _ = control.dlqr(p.A, p.B, p.Q, p.R, p.N, method="scipy")
    H, _, _ = control.dlqe(p.A, p.Bw, p.C, p.W, p.V, method="scipy")
    np.testing.assert_allclose(sol.F, F, rtol=1e-10)
    np.testing.assert_allclose(sol.H, H, rtol=1e-9, atol=1e-12 * np.abs(H).max())
    ours, ref = sol.controller.to_statespace(), _python_control_lqg(p)
    for theta in (1e-3, 0.1, 0.7, 2.0, 3.1):
        z = np.exp(1j * theta)
        g_ref = np.atleast_2d(ref(z))
        # 1e-9 relative: both are the same two Riccati solutions; the gap is their rounding times the
        # conditioning of the estimator's resolvent near the unit circle.
        np.testing.assert_allclose(np.atleast_2d(ours(z)), g_ref, rtol=1e-9, atol=1e-9 * np.abs(g_ref).max())


@pytest.mark.parametrize("name", ["doyle", "boeing747-lateral", "HE1"])
def test_feedthrough_leaves_the_optimal_cost_and_its_score_unchanged(name):
    p = _with_feedthrough(name)
    sol, sol0 = lqg_solution(p), lqg_solution(problems.get(name))
    assert sol.cost == pytest.approx(sol0.cost, rel=1e-12)
    s = score(p, sol.controller)
    # The scorer's Lyapunov cost on the feedthrough loop against the Riccati closed form (1e-9: the
    # Lyapunov solve's rounding on these plants, cf. docs/scoring.md's 1e-13 on the seed's).
    assert s.stable and s.cost == pytest.approx(sol.cost, rel=1e-9) and s.cost_ratio == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_feedthrough_disk_margin_is_python_controls(name):
    # The margins do change with D: broken at the plant input, the controller subtracts D times its
    # own output, not D times the perturbed input the plant receives.
    p = _with_feedthrough(name, size=10.0)
    K = lqg_solution(p).controller
    s = score(p, K)
    L = -K.to_statespace() * control.ss(p.A, p.B, p.C, p.D, p.Ts)  # the loop -K P at the plant input
    nyquist = math.pi / p.Ts
    omega = np.unique(np.concatenate([np.linspace(0.0, nyquist, 20001)[1:-1], np.geomspace(1e-4, nyquist, 5001)[:-1],
                                      [s.disk_margin_freq]]))
    grid = control.disk_margins(L, omega, returnall=True)[0]
    # The scorer's alpha is certified (never above the true margin by more than 2e-10 relative), so
    # no grid point is below it; at the scorer's own worst frequency the grid agrees with it.
    assert grid.min() >= s.alpha * (1 - 2e-10)
    at_peak = grid[np.searchsorted(omega, s.disk_margin_freq)]
    assert at_peak == pytest.approx(s.alpha, rel=1e-8)


def _simulate(p: problems.Problem, ctrl, episodes: int, steps: int, burn: int, seed: int) -> tuple[float, float]:
    """Average stage cost of plant and controller stepped one after the other, with its 95% half-width."""
    rng = np.random.default_rng(seed)
    Lw, Lv = np.linalg.cholesky(p.W), np.linalg.cholesky(p.V)
    x = np.zeros((episodes, p.n_states))
    z = np.zeros((episodes, ctrl.order))
    F = np.linalg.inv(np.eye(p.n_inputs) - ctrl.DK @ p.D)
    total = np.zeros(episodes)
    for t in range(burn + steps):
        v = rng.standard_normal((episodes, p.n_outputs)) @ Lv.T
        w = rng.standard_normal((episodes, p.W.shape[0])) @ Lw.T
        # u = CK z + DK (C x + D u + v), solved for u
        u = (z @ ctrl.CK.T + (x @ p.C.T + v) @ ctrl.DK.T) @ F.T
        y = x @ p.C.T + u @ p.D.T + v
        if t >= burn:
            total += np.einsum("ei,ij,ej->e", x, p.Q, x) + np.einsum("ei,ij,ej->e", u, p.R, u)
        x, z = x @ p.A.T + u @ p.B.T + w @ p.Bw.T, z @ ctrl.AK.T + y @ ctrl.BK.T
    avg = total / steps
    return float(avg.mean()), float(1.96 * avg.std(ddof=1) / math.sqrt(episodes))


@pytest.mark.parametrize("form", ["delayed", "current"])
def test_feedthrough_cost_matches_monte_carlo(form):
    p = _with_feedthrough("flexible", size=10.0)
    ctrl = Ltr().synthesize(p, {"q": 0.0, "form": form}, seed=0).controller
    exact = score(p, ctrl).cost
    mc, hw = _simulate(p, ctrl, episodes=400, steps=3000, burn=300, seed=1)
    # Three 95% half-widths (about 4.6 standard errors), seeded: a wrong feedthrough term (e.g. the
    # controller reading y as if D = 0) shifts the cost by far more (checked below).
    assert abs(mc - exact) < 3.0 * hw, (mc, hw, exact)
    assert hw < 0.02 * exact
    if form == "current":
        assert exact <= lqg_solution(p).cost * (1 + 1e-12)  # the current estimator is never worse
    unshifted = Ltr().synthesize(problems.get("flexible"), {"q": 0.0, "form": form}, seed=0).controller
    wrong = score(p, unshifted)
    assert not wrong.stable or abs(wrong.cost - exact) > 10 * hw


def test_ltr_at_q0_is_the_lqg_controller_with_feedthrough():
    p = _with_feedthrough("boeing747-lateral")
    ltr = Ltr().synthesize(p, {"q": 0.0, "form": "delayed"}, seed=0).controller
    lqg = lqg_solution(p).controller
    for M in ("AK", "BK", "CK", "DK"):
        np.testing.assert_allclose(getattr(ltr, M), getattr(lqg, M), rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("method", ["lqg", "ltr"])
def test_a_feedthrough_problem_scores_through_the_harness(method, monkeypatch):
    p = _with_feedthrough("doyle")
    real_get = runner.problem_registry.get
    monkeypatch.setattr(runner.problem_registry, "get", lambda name: p if name == p.name else real_get(name))
    row = run_cell(Cell(problem=p.name, method=method, params={"q": 0.0} if method == "ltr" else {}, seed=0))
    assert row["status"] == "ok", row.get("error")
    assert row["cost_ratio"] == pytest.approx(1.0, rel=1e-9)
