"""`bench.disk_margin` for any python-control SISO loop, continuous or discrete, against control.disk_margins."""

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

import bench
import problems
from bench.kernel.margins import (
    DISK_MARGIN_TOL,
    GAIN_CROSSING_TOL,
    PHASE_CROSSING_TOL,
    _is_gain_crossing,
    _is_phase_crossing,
    _zeros,
    classical_margins_from_sensitivity,
    disk_gain_range,
    disk_phase_margin_deg,
)
from bench.kernel.scoring import closed_loop, input_sensitivity

LOOPS = {
    "first-order": control.tf([1], [1, 1]),
    "lightly-damped": control.tf([4, 1], [1, 0.05, 25]) * control.tf([1], [1, 2]),
    "integrator-lag": control.tf([2], [1, 1, 0]),
    "discrete": control.c2d(control.tf([3], [1, 1, 0]), 0.05),
}


@pytest.mark.parametrize("name", sorted(LOOPS))
@pytest.mark.parametrize("skew", [0.0, 1.0, -0.5])
def test_disk_margin_matches_python_control(name, skew):
    L = LOOPS[name]
    if L.isdtime(strict=True):
        w = np.linspace(1e-5, np.pi / L.dt, 40001)
    else:
        w = np.logspace(-4, 3, 40001)
    ref = float(control.disk_margins(L, w, skew=skew)[0])
    alpha = bench.disk_margin(L, skew=skew)
    # The certified alpha is at or above the true margin by at most DISK_MARGIN_TOL, and the grid's
    # value is at or above the true one: so never above the grid by more than that.
    assert alpha <= ref * (1 + DISK_MARGIN_TOL)
    assert alpha == pytest.approx(ref, rel=1e-4)


def test_known_value_first_order():
    # S = (s+1)/(s+2); |S - 1/2| = |s| / (2|s+2|) peaks at 1/2 at infinity, so alpha = 2.
    assert bench.disk_margin(control.tf([1], [1, 1])) == pytest.approx(2.0, rel=1e-12)


def test_unstable_loop_has_zero_margin():
    assert bench.disk_margin(control.tf([-2], [1, 1])) == 0.0


def test_mimo_loop_is_rejected():
    with pytest.raises(ValueError, match="SISO"):
        bench.disk_margin(control.ss(np.zeros((2, 2)) - np.eye(2), np.eye(2), np.eye(2), 0))


@pytest.mark.parametrize("alpha,skew", [(0.5, 0.0), (0.3, 1.0), (0.8, -0.4), (1.2, 0.2), (1.9, 0.0)])
def test_disk_guarantees_match_the_disk_definition(alpha, skew):
    # The disk is {(1 + (1 - s) d / 2) / (1 - (1 + s) d / 2) : |d| <= alpha} (Seiler, Packard & Gahinet,
    # IEEE CSM 2020). Sample its boundary: the real intercepts give the gain range, the crossing of
    # the unit circle gives the phase margin.
    d = alpha * np.exp(1j * np.linspace(0, np.pi, 400001))
    f = (1 + 0.5 * (1 - skew) * d) / (1 - 0.5 * (1 + skew) * d)
    lo, hi = disk_gain_range(alpha, skew)
    assert lo == pytest.approx(f[-1].real, rel=1e-12)
    assert hi == pytest.approx(f[0].real, rel=1e-12)
    on_circle = np.argmin(abs(abs(f) - 1))
    assert disk_phase_margin_deg(alpha, skew) == pytest.approx(abs(np.degrees(np.angle(f[on_circle]))), abs=1e-3)


def test_classical_margins_of_a_relative_degree_two_loop():
    # L = 2/(s(s+1)): S - S(inf) has relative degree 2, so the phase crossovers take the QZ fallback.
    # |L(jw)| = 1 at w^2 = (sqrt(17) - 1)/2; the phase margin is 90 - atan(w) degrees; L is never
    # real and negative at a finite w > 0, and L(0) = inf (integrator): no gain limit either way.
    S = control.ss(control.feedback(control.tf([1], [1]), control.tf([2], [1, 1, 0])))
    cm = classical_margins_from_sensitivity(S.A, S.B, S.C, S.D, None)
    w = np.sqrt((np.sqrt(17.0) - 1.0) / 2.0)
    assert cm.phase_deg == pytest.approx(90.0 - np.degrees(np.arctan(w)), rel=1e-9)
    assert cm.freq_phase == pytest.approx(w, rel=1e-9)
    assert cm.gain_low == 0.0 and cm.gain_high == np.inf


@pytest.mark.parametrize("d", [0.7, 0.0])
def test_zeros_by_ordinary_eigenvalues_match_the_rosenbrock_pencil(d):
    # d != 0: eig(A - b c / d); d = 0 (c b != 0): the zero dynamics eig((I - b c / (c b)) A) plus one 0.
    rng = np.random.default_rng(7)
    n = 9
    A, b, c = rng.standard_normal((n, n)), rng.standard_normal((n, 1)), rng.standard_normal((1, n))
    E = np.zeros((n + 1, n + 1))
    E[:n, :n] = np.eye(n)
    ref = scipy.linalg.eigvals(np.block([[A, b], [c, np.array([[d]])]]), E)
    ref = ref[np.isfinite(ref)]
    got = _zeros(A, b, c, d)
    if d == 0.0:
        got = np.delete(got, np.argmin(np.abs(got)))
    assert got.size == ref.size == (n if d else n - 1)
    distance = np.abs(got[:, None] - ref[None, :])
    assert distance.min(axis=0).max() < 1e-8 and distance.min(axis=1).max() < 1e-8


def test_crossing_tests_accept_exactly_their_stated_tolerance():
    # Phase crossover: |Im L| <= PHASE_CROSSING_TOL max(1, |L|).
    for mag in (0.5, 1.0, 40.0):
        scale = max(1.0, mag)
        inside = np.array([-mag + 0.99 * PHASE_CROSSING_TOL * scale * 1j])
        outside = np.array([-mag + 1.01 * PHASE_CROSSING_TOL * scale * 1j])
        assert _is_phase_crossing(inside)[0] and not _is_phase_crossing(outside)[0]
    # Gain crossover: ||L| - 1| < GAIN_CROSSING_TOL, at any phase.
    for phase in (0.3, 2.0, -2.9):
        unit = np.exp(1j * phase)
        assert _is_gain_crossing(np.array([(1 + 0.99 * GAIN_CROSSING_TOL) * unit]))[0]
        assert not _is_gain_crossing(np.array([(1 + 1.01 * GAIN_CROSSING_TOL) * unit]))[0]
        assert not _is_gain_crossing(np.array([(1 - 1.01 * GAIN_CROSSING_TOL) * unit]))[0]
    assert not _is_phase_crossing(np.array([np.inf + 0j]))[0] and not _is_gain_crossing(np.array([np.nan + 0j]))[0]


def test_a_flat_peak_the_hamiltonian_test_misses_is_found():
    """Doyle with a second-order structured-frontier controller: |S - 1/2| is flat at its peak (it stays
    within 1e-9 of it over 0.2% in frequency), and at a level 9.5e-10 below the peak the Hamiltonian's
    two crossing eigenvalues are nearly double, so rounding moves them off the axis and the level test
    reports none. The norm is then checked by maximising the gain on the last crossing interval."""
    p = problems.get("doyle")
    K = bench.Controller(AK=[[0.0, -0.613928557460204], [1.0, -0.7802926030252131]], BK=[[1.0], [0.0]],
                         CK=[[-94.22502811384497, 168.94346581486883]], dt=0.1)
    A, B, C, D = input_sensitivity(closed_loop(p, K))

    def gain(theta: float) -> float:  # |S(e^{j theta}) - 1/2| by a dense solve
        z = np.exp(1j * theta)
        return float(abs((C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D - 0.5)[0, 0]))

    theta = np.linspace(0.0, np.pi, 20001)
    k = int(np.argmax([gain(t) for t in theta]))
    res = scipy.optimize.minimize_scalar(lambda t: -gain(t), bounds=(theta[k - 1], theta[k + 1]), method="bounded",
                                         options={"xatol": 1e-13})
    peak = -float(res.fun)
    alpha = bench.score(p, K).alpha
    # alpha = 1/g with g <= peak <= g (1 + 2 HINF_TOL): never above 1/peak by more than DISK_MARGIN_TOL
    assert 1.0 / peak <= alpha <= (1.0 / peak) * (1 + DISK_MARGIN_TOL)
