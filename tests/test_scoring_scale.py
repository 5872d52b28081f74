"""The scorer on lightly damped closed loops of order 20 and 100: the spring chain (`problems.spring_chain`)
with its LQG controller, against python-control's gridded disk margins, slycot's ab13dd, closed-loop
eigenvalues under gain and phase changes, and the Riccati closed form of the cost."""

import control
import numpy as np
import pytest

import bench
from bench.kernel.closed_loop import interconnect
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import hinf_norm
from bench.kernel.scoring import closed_loop, input_sensitivity
from problems.spring_chain import spring_chain


@pytest.fixture(scope="module", params=[20, 100], ids=lambda n: f"n_cl={n}")
def loop(request):
    p = spring_chain(request.param // 4)
    sol = lqg_solution(p)
    return p, sol, bench.score(p, sol.controller)


def _rho(p, K, factor):
    """Closed-loop spectral radius with the plant input multiplied by ``factor`` (real or complex)."""
    return max(abs(np.linalg.eigvals(interconnect(p.A, p.B * factor, p.Bw, p.C, p.D, K).Acl)))


def test_alpha_is_never_above_python_control_grids(loop):
    p, sol, s = loop
    L = -sol.controller.to_statespace() * p.plant()
    coarse = float(control.disk_margins(L, np.linspace(1e-5, np.pi / p.Ts, 20001), skew=0.0)[0])
    assert s.alpha <= coarse * (1 + 1e-9)
    assert s.alpha == pytest.approx(coarse, rel=1e-4)  # the documented agreement with a dense grid
    # A fine grid around the reported peak (+-0.1%, 4001 points, spacing far below the peak's width
    # of about zeta * w) gets the maximum to 1e-9 of the true one: the exact alpha is not above it.
    fine = s.disk_margin_freq * (1 + np.linspace(-1e-3, 1e-3, 4001))
    local = float(control.disk_margins(L, fine, skew=0.0)[0])
    assert s.alpha <= local * (1 + 1e-9)
    assert s.alpha == pytest.approx(local, rel=1e-8)


def test_disk_margin_norm_agrees_with_slycot_ab13dd(loop):
    slycot = pytest.importorskip("slycot")
    p, sol, s = loop
    A, B, C, D = input_sensitivity(closed_loop(p, sol.controller))
    n = A.shape[0]
    ref, _ = slycot.ab13dd("D", "I", "S", "D", n, 1, 1, A, np.eye(n), B, C, D - 0.5)
    ours = hinf_norm(A, B, C, D - 0.5, p.Ts).value
    # ab13dd's default tolerance is 1e-10 relative (SLICOT documentation); ours is certified to 2e-10.
    assert ours == pytest.approx(ref, rel=1e-9)
    assert 1.0 / ours == pytest.approx(s.alpha, rel=1e-12)


def test_cost_equals_the_riccati_closed_form(loop):
    p, sol, s = loop
    # Lyapunov through the Schur form against tr(Q Pe) + tr(Pc L (C Pe C' + V) L'): rounding level.
    assert s.cost == pytest.approx(sol.cost, rel=1e-9)


def test_gain_margins_are_where_the_closed_loop_eigenvalues_cross_the_unit_circle(loop):
    p, sol, s = loop
    K = sol.controller
    assert s.gain_margin_low == 0.0 and np.isfinite(s.gain_margin_high)
    assert _rho(p, K, 1e-3) < 1 and _rho(p, K, 0.5) < 1  # no lower limit: stable down to a tiny gain
    assert _rho(p, K, s.gain_margin_high * (1 - 1e-6)) < 1 < _rho(p, K, s.gain_margin_high * (1 + 1e-6))


def test_phase_margin_is_where_a_phase_rotation_destabilises_the_loop(loop):
    p, sol, s = loop
    K = sol.controller
    below, above = np.radians(s.phase_margin_deg) * (1 - 1e-6), np.radians(s.phase_margin_deg) * (1 + 1e-6)
    assert all(_rho(p, K, np.exp(sign * 1j * below)) < 1 for sign in (1, -1))
    assert any(_rho(p, K, np.exp(sign * 1j * above)) > 1 for sign in (1, -1))
    assert s.phase_margin_deg >= s.disk_phase_margin_deg * (1 - 1e-9)  # the disk is a guaranteed subset
