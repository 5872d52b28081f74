"""`bench.disk_margin` for any python-control SISO loop, continuous or discrete, against control.disk_margins."""

import control
import numpy as np
import pytest

import bench
from bench.kernel.margins import disk_gain_range, disk_phase_margin_deg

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
    assert alpha <= ref * (1 + 1e-9)  # exact is never above the grid value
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
