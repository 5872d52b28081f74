"""LTR: q = 0 is LQG; large q moves the input disk margin toward the LQR loop's; the delayed-form limit formula."""

import control
import numpy as np
import pytest

import bench
import methods
import problems
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.margins import disk_margin, sensitivity_disk_margin


def _lqr_alpha(p):
    """Disk margin of the LQR loop broken at the input, u = -F x (L = F (zI - A)^-1 B)."""
    return disk_margin(control.ss(p.A, p.B, lqg_solution(p).F, 0, p.Ts))


def _run(p, q, form):
    return bench.score(p, methods.get("ltr").synthesize(p, {"q": q, "form": form}, 0).controller)


@pytest.mark.parametrize("name", ["doyle", "flexible"])
def test_q0_delayed_is_lqg(name):
    p = problems.get(name)
    K = methods.get("ltr").synthesize(p, {"q": 0.0, "form": "delayed"}, 0).controller
    ref = lqg_solution(p).controller
    for a, b in [(K.AK, ref.AK), (K.BK, ref.BK), (K.CK, ref.CK)]:
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", ["doyle", "flexible"])
@pytest.mark.parametrize("form", ["delayed", "current"])
def test_recovery_moves_margin_toward_lqr_and_cost_up(name, form):
    p = problems.get(name)
    a_lqr = _lqr_alpha(p)
    scores = [_run(p, q, form) for q in (0.0, 1.0, 10.0, 100.0, 1000.0)]
    alphas = [s.alpha for s in scores]
    costs = [s.cost for s in scores]
    assert all(s.stable for s in scores)
    # Monotone in q (distance to the LQR margin shrinks, cost grows) over this grid.
    assert all(abs(a_lqr - a1) < abs(a_lqr - a0) for a0, a1 in zip(alphas, alphas[1:]))
    assert all(c1 > c0 for c0, c1 in zip(costs, costs[1:]))


def test_current_form_recovers_lqr_loop_on_minimum_phase_flexible():
    # Flexible: zeros inside the unit circle and CB != 0, so recovery is exact in the limit
    # (Maciejowski 1985). Tolerance 1e-3 relative: q = 1e4 leaves an O(1/q^2) residual.
    p = problems.get("flexible")
    assert np.all(np.abs(control.zeros(p.plant())) < 1.0)
    assert _run(p, 1e4, "current").alpha == pytest.approx(_lqr_alpha(p), rel=1e-3)


def test_delayed_limit_is_lqr_sensitivity_times_one_plus_FB_over_z():
    # Derived in docs/baselines.md: S_rec = S_LQR (I + z^-1 F B) for the predictor form.
    p = problems.get("flexible")
    F = lqg_solution(p).F
    S_lqr = control.feedback(control.ss([], [], [], [[1.0]], p.Ts), control.ss(p.A, p.B, F, 0, p.Ts))
    S = S_lqr * control.ss([[0.0]], [[1.0]], F @ p.B, [[1.0]], p.Ts)
    predicted = sensitivity_disk_margin(S.A, S.B, S.C, S.D, p.Ts).alpha
    assert _run(p, 1e4, "delayed").alpha == pytest.approx(predicted, rel=1e-3)
    assert predicted < _lqr_alpha(p)  # the predictor form does not recover the LQR loop


def test_bad_parameters_name_the_field():
    p = problems.get("doyle")
    with pytest.raises(bench.InvalidDataError, match="form"):
        methods.get("ltr").synthesize(p, {"q": 1.0, "form": "bogus"}, 0)
    with pytest.raises(bench.InvalidDataError, match="q"):
        methods.get("ltr").synthesize(p, {"q": -1.0, "form": "delayed"}, 0)
