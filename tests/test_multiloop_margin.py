"""The multiloop disk margin's certified bounds against independent frequency-by-frequency mu computations.

The loops are random discrete plants closed by their LQG controllers, detuned by random input gains
(kept when stable). The reference evaluates ``M(e^{j theta}) = S(e^{j theta}) - I/2`` by dense
solves (not the kernel's Schur machinery) and computes ``mu`` by brute force:

- two channels: ``mu(M) = max_phi rho(diag(1, e^{j phi}) M)`` exactly (complex scalar blocks), by a
  dense phase grid refined by Brent; the frequency by a dense grid refined by Brent at its best peaks;
- three channels: a dense grid over two phases (a lower bound on ``mu`` at each frequency, so its
  largest value is a lower bound on ``sup mu`` and ``1 / it`` an upper bound on the true margin),
  and an independent D-scaled upper bound at the reported worst frequency.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize

import problems
from bench.kernel.closed_loop import interconnect
from bench.kernel.controller import Controller
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import SchurForm, band_hinf_norm, hinf_norm_of, schur_system
from bench.kernel.margins import (
    DISK_MARGIN_TOL,
    MULTILOOP_TOL,
    MultiloopDiskMargin,
    multiloop_disk_margin,
    multiloop_margin,
)
from bench.kernel.mu import mu_lower, mu_upper
from bench.kernel.scoring import closed_loop, input_sensitivity, score
from multiloop_reference import reference_sup_mu, unstructured_alpha

# The reference's own accuracy: Brent in frequency and phase to 1e-10 leaves ~1e-12 relative in the
# peak value (quadratic); the margin is within MULTILOOP_TOL of its level, so the two agree to far
# better than this (the measured agreement is ~1e-7).
AGREEMENT = 1e-6
ROUNDING = 1e-12


def random_loop(rng: np.random.Generator, m: int, n: int = 4):
    """A random stable closed loop with ``m`` inputs: ``(A, B, C, D)`` of the input sensitivity."""
    while True:
        A = rng.standard_normal((n, n))
        A *= rng.uniform(0.6, 1.15) / max(abs(np.linalg.eigvals(A)))
        B, C = rng.standard_normal((n, m)), rng.standard_normal((m, n))
        p = problems.Problem(name="random", A=A, B=B, Bw=np.eye(n), C=C, Q=np.eye(n),
                             R=rng.uniform(0.05, 5.0) * np.eye(m), W=np.eye(n), V=0.1 * np.eye(m), Ts=1.0)
        K = lqg_solution(p).controller
        detune = rng.uniform(0.4, 1.6, m)
        K = Controller(AK=K.AK, BK=K.BK, CK=detune[:, None] * K.CK, DK=K.DK, dt=1.0)
        cl = interconnect(p.A, p.B, p.Bw, p.C, p.D, K)
        if max(abs(np.linalg.eigvals(cl.Acl))) < 0.999:
            return input_sensitivity(cl)


def dense_M(S, theta: np.ndarray) -> np.ndarray:
    """``S(e^{j theta}) - I/2`` by dense solves, shape (len(theta), m, m)."""
    A, B, C, D = S
    n, m = A.shape[0], D.shape[0]
    z = np.exp(1j * np.asarray(theta, dtype=float))
    X = np.linalg.solve(z[:, None, None] * np.eye(n) - A, np.broadcast_to(B, (z.size, n, m)))
    return C @ X + D - 0.5 * np.eye(m)


def rho(M: np.ndarray) -> np.ndarray:
    return np.max(np.abs(np.linalg.eigvals(M)), axis=-1)


def mu_2x2(M: np.ndarray) -> float:
    """Exact mu of a 2 x 2 matrix for two complex scalars: dense phase search refined by Brent."""
    phi = np.linspace(-np.pi, np.pi, 181)
    q = np.stack([np.ones_like(phi), np.exp(1j * phi)], axis=1)
    values = rho(q[:, :, None] * M[None])
    k = int(np.argmax(values))

    def neg(t: float) -> float:
        return -float(rho((np.array([1.0, np.exp(1j * t)])[:, None] * M)[None])[0])

    res = scipy.optimize.minimize_scalar(neg, bounds=(phi[k] - 0.04, phi[k] + 0.04), method="bounded",
                                         options={"xatol": 1e-11})
    return max(float(values[k]), -float(res.fun))


def sup_mu_2x2(S) -> tuple[float, float]:
    """``(sup over theta of mu, theta)``: a dense frequency and phase grid, then Brent (in frequency,
    with `mu_2x2` at each point) around the eight best peaks."""
    theta = np.linspace(0.0, np.pi, 1501)
    phi = np.linspace(-np.pi, np.pi, 361)
    q = np.stack([np.ones_like(phi), np.exp(1j * phi)], axis=1)
    values = rho(q[None, :, :, None] * dense_M(S, theta)[:, None]).max(axis=1)
    inner = np.nonzero((values[1:-1] >= values[:-2]) & (values[1:-1] >= values[2:]))[0] + 1
    peaks = sorted(set(inner.tolist()) | {0, theta.size - 1}, key=lambda k: -values[k])[:8]
    best, where = 0.0, 0.0
    for k in peaks:
        lo, hi = theta[max(k - 1, 0)], theta[min(k + 1, theta.size - 1)]
        res = scipy.optimize.minimize_scalar(lambda t: -mu_2x2(dense_M(S, [t])[0]), bounds=(lo, hi),
                                             method="bounded", options={"xatol": 1e-10})
        for t, v in ((float(res.x), -float(res.fun)), (float(theta[k]), mu_2x2(dense_M(S, [theta[k]])[0]))):
            if v > best:
                best, where = v, t
    return best, where


def mu_lower_3x3_grid(Ms: np.ndarray, points: int = 36) -> np.ndarray:
    """Lower bounds on mu of 3 x 3 matrices (K, 3, 3): ``rho(Q M)`` maximised over a grid of two phases."""
    phi = np.linspace(-np.pi, np.pi, points, endpoint=False)
    p1, p2 = np.meshgrid(phi, phi)
    q = np.stack([np.ones(p1.size), np.exp(1j * p1.ravel()), np.exp(1j * p2.ravel())], axis=1)
    return rho(q[None, :, :, None] * Ms[:, None]).max(axis=1)


def d_scaled_bound(M: np.ndarray) -> float:
    """An independent D-scaled upper bound on mu: Nelder-Mead on the log-scalings (any scaling is an upper bound)."""
    m = M.shape[0]

    def f(x: np.ndarray) -> float:
        d = np.exp(np.concatenate([[0.0], x]))
        return float(np.linalg.norm(d[:, None] * M / d[None, :], 2))

    res = scipy.optimize.minimize(f, np.zeros(m - 1), method="Nelder-Mead",
                                  options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000})
    return float(res.fun)


def constant_scaling_alpha(S) -> float:
    """The scorer's earlier margin: ``1 / min_d ||diag(d)(S - I/2)diag(d)^-1||_inf`` over constant ``d``."""
    A, B, C, D = S
    m = D.shape[0]
    sys = schur_system(SchurForm(A, 1.0), B, C, D - 0.5 * np.eye(m))

    def norm(x: np.ndarray) -> float:
        return hinf_norm_of(sys.scaled(np.exp(np.concatenate([[0.0], np.atleast_1d(x)]))), tol=1e-8).value

    if m == 2:
        res = scipy.optimize.minimize_scalar(norm, bounds=(-12.0, 12.0), method="bounded", options={"xatol": 1e-7})
    else:
        res = scipy.optimize.minimize(norm, np.zeros(m - 1), method="Nelder-Mead",
                                      options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 400 * m})
    return 1.0 / hinf_norm_of(sys.scaled(np.exp(np.concatenate([[0.0], np.atleast_1d(res.x)])))).value


def destabilises(S, r: MultiloopDiskMargin) -> float:
    """``|det(I - M Delta)| / (1 + ||M Delta||)`` at the reported worst frequency: 0 for a destabilising Delta."""
    M = dense_M(S, [r.frequency_high])[0]
    MD = M @ np.diag(r.perturbation)
    return float(abs(np.linalg.det(np.eye(M.shape[0]) - MD)) / (1.0 + np.linalg.norm(MD, 2)))


@pytest.fixture(scope="module")
def loops_2x2():
    rng = np.random.default_rng(20240611)
    return [random_loop(rng, 2, n=int(rng.integers(2, 6))) for _ in range(40)]


@pytest.fixture(scope="module")
def loops_3x3():
    rng = np.random.default_rng(7)
    return [random_loop(rng, 3, n=int(rng.integers(3, 6))) for _ in range(10)]


def test_two_channel_bounds_bracket_and_equal_the_exact_mu(loops_2x2):
    gaps = []
    for S in loops_2x2:
        r = multiloop_disk_margin(*S, 1.0)
        sup_mu, _ = sup_mu_2x2(S)
        exact = 1.0 / sup_mu  # sup_mu is attained by a phase, so 1/sup_mu >= alpha*; equal to ~1e-12
        assert r.alpha_low <= exact * (1 + ROUNDING)
        assert r.alpha_low <= r.alpha_high
        assert r.alpha_low == pytest.approx(exact, rel=AGREEMENT)
        assert r.alpha_high == pytest.approx(exact, rel=AGREEMENT)
        # For two channels mu equals its D-scaled bound: the bracket closes to the branch and bound's tolerance.
        assert r.alpha_high / r.alpha_low - 1 <= MULTILOOP_TOL * (1 + 1e-3)
        assert destabilises(S, r) < 1e-9
        assert np.allclose(np.abs(r.perturbation), r.alpha_high, rtol=1e-9)
        gaps.append(r.alpha_high / r.alpha_low - 1)
    assert max(gaps) > 0  # the bounds are two computations, not one number reported twice


def test_three_channel_bounds_bracket_independent_mu(loops_3x3):
    for S in loops_3x3:
        r = multiloop_disk_margin(*S, 1.0)
        assert r.alpha_low <= r.alpha_high
        # The grid's phase search gives mu lower bounds, so 1/(its best) is an upper bound on alpha*.
        grid_lb = float(mu_lower_3x3_grid(dense_M(S, np.linspace(0.0, np.pi, 201))).max())
        assert r.alpha_low <= (1.0 / grid_lb) * (1 + ROUNDING)
        # alpha_high's perturbation is real: it makes I - M Delta singular, and mu at that frequency
        # is at most an independent D-scaled bound there, so alpha_high >= 1/that bound.
        assert destabilises(S, r) < 1e-9
        assert r.alpha_high >= (1.0 / d_scaled_bound(dense_M(S, [r.frequency_high])[0])) * (1 - ROUNDING)
        # Three complex scalars: mu equals its D-scaled bound (2S + F <= 3), and the bracket closes.
        assert r.alpha_high / r.alpha_low - 1 <= MULTILOOP_TOL * (1 + 1e-3)


@pytest.mark.parametrize("m", [2, 3])
def test_frequency_dependent_scaling_is_never_worse_than_one_constant_scaling(m):
    rng = np.random.default_rng(100 + m)
    for _ in range(6):
        S = random_loop(rng, m)
        old = constant_scaling_alpha(S)
        r = multiloop_disk_margin(*S, 1.0)
        # The constant scaling is one admissible choice of every band's scaling.
        assert r.alpha_low >= old / (1 + MULTILOOP_TOL + DISK_MARGIN_TOL)


def test_certificate_bands_cover_the_axis_and_hold_on_a_dense_grid(loops_2x2, loops_3x3):
    for S in loops_2x2[:10] + loops_3x3[:4]:
        r = multiloop_disk_margin(*S, 1.0)
        bands = sorted(r.bands, key=lambda b: b.low)
        assert bands[0].low == 0.0 and max(b.high for b in bands) == pytest.approx(np.pi)
        reach = bands[0].high
        for b in bands[1:]:  # neighbouring bands overlap (by 1e-6 relative in frequency); no gap
            assert b.low <= reach
            reach = max(reach, b.high)
        level = 1.0 / r.alpha_low
        for b in bands:
            theta = np.linspace(b.low, b.high, 200)
            d = np.array(b.scaling)
            gains = np.linalg.norm(d[:, None] * dense_M(S, theta) / d[None, :], 2, axis=(1, 2))
            assert gains.max() <= level * (1 + 1e-9)


def test_capped_branch_and_bound_stays_certified(loops_2x2):
    for S in loops_2x2[:8]:
        A, B, C, D = S
        sys = schur_system(SchurForm(A, 1.0), B, C, D)
        full = multiloop_margin(sys)
        capped = multiloop_margin(sys, max_tests=1)
        # After one level test the open bands are certified by their exact band norms: never above
        # the exact margin, never above the uncapped bound by more than the tolerance.
        assert capped.alpha_low <= full.alpha_high * (1 + ROUNDING)
        assert capped.alpha_low <= full.alpha_low * (1 + MULTILOOP_TOL)
        assert capped.alpha_low > 0


def test_band_norm_matches_a_dense_grid_inside_the_band():
    rng = np.random.default_rng(3)
    for _ in range(5):
        S = random_loop(rng, 2, n=5)
        A, B, C, D = S
        sys = schur_system(SchurForm(A, 1.0), B, C, D)
        lo, hi = np.tan(0.3 / 2), np.tan(1.7 / 2)  # theta in [0.3, 1.7] rad, continuous-domain ends
        norm = band_hinf_norm(sys, lo, hi)
        theta = np.linspace(0.3, 1.7, 20001)
        grid = np.linalg.norm(dense_M(S, theta) + 0.5 * np.eye(2), 2, axis=(1, 2)).max()
        assert grid <= norm.value * (1 + 2e-10)
        assert norm.value == pytest.approx(grid, rel=1e-5)
        assert 0.3 - 1e-9 <= norm.frequency <= 1.7 + 1e-9


def test_skew_and_single_channel():
    rng = np.random.default_rng(11)
    S = random_loop(rng, 2)
    sym, skewed = multiloop_disk_margin(*S, 1.0, skew=0.0), multiloop_disk_margin(*S, 1.0, skew=0.5)
    A, B, C, D = S
    # skew sigma shifts M by (sigma - 1)/2 I: the same computation on S + I/4 - I/2 (symmetric code path).
    shifted = multiloop_disk_margin(A, B, C, D + 0.25 * np.eye(2), 1.0, skew=0.0)
    assert skewed.alpha_low == pytest.approx(shifted.alpha_low, rel=1e-12)
    assert skewed.skew == 0.5 and sym.alpha_low != skewed.alpha_low
    one = multiloop_disk_margin(A, B[:, :1], C[:1], D[:1, :1], 1.0)
    assert one.alpha_low == one.alpha_high


def test_mu_bounds_on_matrices():
    rng = np.random.default_rng(5)
    for m in (2, 3, 4):
        M = rng.standard_normal((30, m, m)) + 1j * rng.standard_normal((30, m, m))
        ub, L = mu_upper(M, accurate=True)
        for k in range(30):
            lb, q = mu_lower(M[k], L[k])
            assert lb <= ub[k] * (1 + 1e-12)
            assert np.allclose(np.abs(q), 1.0)
            assert lb == pytest.approx(float(rho((q[:, None] * M[k])[None])[0]), rel=1e-12)
            assert ub[k] <= np.linalg.norm(M[k], 2) * (1 + 1e-12)
            if m == 2:
                assert lb == pytest.approx(mu_2x2(M[k]), rel=1e-9)
                assert ub[k] == pytest.approx(mu_2x2(M[k]), rel=1e-9)
    # A diagonal matrix: mu is the largest modulus on the diagonal.
    M = np.diag([0.3, -2.0j, 1.0])[None]
    assert mu_upper(M, accurate=True)[0][0] == pytest.approx(2.0, rel=1e-9)
    assert math.isclose(mu_lower(M[0])[0], 2.0, rel_tol=1e-12)


def test_dis1_youla_frontier_controller_meets_its_target():
    """A youla-frontier controller on DIS1 (order 24, four inputs) at twice the LQG margin: its target
    m_d >= 14.825 holds by slycot's ab13dd (unstructured 1.74748, so m_d 14.84), yet the scorer once
    certified 1.72608 (m_d 13.61) and failed the cell. The branch and bound ran out of level tests
    on the flat ridge beside the peak (depth first) and certified the untested band below it with
    the peak's scaling, 1.3% above the identity's level there."""
    pytest.importorskip("slycot")
    data = json.loads((Path(__file__).parent / "data" / "dis1_youla_frontier.json").read_text())
    p = problems.get(data["problem"])
    K = Controller.from_dict(data["controller"])
    s = score(p, K)
    A, B, C, D = input_sensitivity(closed_loop(p, K))
    unstructured, _ = unstructured_alpha(A, B, C, D, tol=1e-12)
    assert s.stable and s.m_d >= data["m_d_target"]
    assert s.alpha_multiloop_low >= unstructured * (1 - 1e-12)
    # slycot's D-scaled bound (ab13md on a grid refined at its peak) is an upper bound on mu at each
    # frequency: 1 / its sup can only be at or below the true margin, and the certificate's D-scaled
    # level is within ab13md's accuracy (~1e-6) of it.
    reference = reference_sup_mu(A, B, C, D, points=1000)
    assert s.alpha_multiloop_low == pytest.approx(reference.alpha, rel=1e-5)
    # Four channels: mu is below its D-scaled bound here (the best destabilising perturbation found,
    # 1.74847, is 2.1e-4 larger), and the row says so instead of claiming a closed bracket.
    assert s.alpha_multiloop_low <= s.alpha_multiloop_high <= 1.7485
    assert s.alpha_multiloop_gap == pytest.approx(s.alpha_multiloop_high / s.alpha_multiloop_low - 1)
    assert s.alpha_multiloop_gap > 1e-6 and "four or more channels" in s.alpha_multiloop_gap_reason


def test_open_bands_never_end_below_the_unstructured_margin(loops_2x2, loops_3x3):
    """A branch and bound stopped after one level test certifies what is left with band norms under the
    better of each band's scaling and the identity, floored by the identity on the whole axis."""
    for S in loops_2x2[:6] + loops_3x3[:4]:
        A, B, C, D = S
        sys = schur_system(SchurForm(A, 1.0), B, C, D)
        capped = multiloop_margin(sys, max_tests=1)
        unstructured = 1.0 / hinf_norm_of(sys.with_feedthrough(D - 0.5 * np.eye(D.shape[0])), tol=1e-13).value
        assert capped.alpha_low >= unstructured * (1 - 1e-12)
        assert capped.alpha_low <= capped.alpha_high
