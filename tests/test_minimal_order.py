"""`minimal_order` against SLICOT's TB01PD (slycot), the Hankel rank (python-control's ``ctrb`` and
``obsv``), systems whose minimal order is known by construction, and the Laguerre basis."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from bench.kernel.errors import InvalidDataError
from bench.kernel.minimal import MINIMAL_ORDER_TOL, minimal_order, minimal_realisation
from bench.toolkit.youla import Basis, laguerre
from bench.toolkit.youla import controller as youla_controller

slycot = pytest.importorskip("slycot")
control = pytest.importorskip("control")

System = tuple[np.ndarray, np.ndarray, np.ndarray]


def tb01pd_order(A: np.ndarray, B: np.ndarray, C: np.ndarray, equil: str = "S") -> int:
    """Order of TB01PD's minimal realisation (B and C padded to max(m, p) as the routine requires)."""
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Bp = np.zeros((n, max(m, p)))
    Bp[:, :m] = B
    Cp = np.zeros((max(m, p), n))
    Cp[:p] = C
    return int(slycot.tb01pd(n, m, p, A.copy(), Bp, Cp, job="M", equil=equil, tol=MINIMAL_ORDER_TOL)[3])


def random_system(rng: np.random.Generator, n: int, m: int, p: int) -> System:
    """A generic (minimal) system, spectral radius in [0.5, 1.2]: controllers may be unstable."""
    A = rng.standard_normal((n, n))
    A *= rng.uniform(0.5, 1.2) / max(abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n))


def kalman_form(rng: np.random.Generator, n_co: int, n_cu: int, n_uo: int, n_uu: int, m: int, p: int) -> System:
    """Kalman's four parts (controllable-observable, controllable-unobservable, uncontrollable-observable,
    neither), coupled as the decomposition allows; the minimal order is ``n_co``."""
    A, B, C = random_system(rng, n_co + n_cu + n_uo + n_uu, m, p)
    co, cu, uo, uu = np.split(np.arange(A.shape[0]), np.cumsum([n_co, n_cu, n_uo]))
    for rows, cols in ((co, cu), (co, uu), (uo, co), (uo, cu), (uo, uu), (uu, co), (uu, cu)):
        A[np.ix_(rows, cols)] = 0.0
    B[np.concatenate([uo, uu])] = 0.0
    C[:, np.concatenate([cu, uu])] = 0.0
    return A, B, C


def parallel_with_itself(G: System) -> System:
    """``G + G``: order ``2n``, minimal order that of ``G``."""
    A, B, C = G
    Z = np.zeros_like(A)
    return np.block([[A, Z], [Z, A]]), np.vstack([B, B]), np.hstack([C, C])


def hidden(rng: np.random.Generator, G: System, cond: float) -> System:
    """``(T^-1 A T, T^-1 B, C T)`` with ``T`` orthogonal (``cond = 1``) or of condition number ``cond``."""
    A, B, C = G
    n = A.shape[0]
    Q1 = np.linalg.qr(rng.standard_normal((n, n)))[0]
    Q2 = np.linalg.qr(rng.standard_normal((n, n)))[0]
    T = Q1 @ np.diag(np.logspace(0.0, np.log10(cond), n)) @ Q2
    return np.linalg.solve(T, A @ T), np.linalg.solve(T, B), C @ T


def case(index: int) -> tuple[System, int]:
    """Non-minimal system number ``index`` (order 1-30, 1-4 inputs and outputs) and its minimal order."""
    rng = np.random.default_rng(1000 + index)
    m, p = (int(k) for k in rng.integers(1, 5, size=2))
    kind = index % 5
    if kind == 0:  # uncontrollable modes appended: block diagonal, zero input
        r, extra = int(rng.integers(1, 16)), int(rng.integers(1, 15))
        (A, B, C), (Au, _, Cu) = random_system(rng, r, m, p), random_system(rng, extra, m, p)
        G = (np.block([[A, np.zeros((r, extra))], [np.zeros((extra, r)), Au]]),
             np.vstack([B, np.zeros((extra, m))]), np.hstack([C, Cu]))
    elif kind == 1:  # unobservable modes appended
        r, extra = int(rng.integers(1, 16)), int(rng.integers(1, 15))
        (A, B, C), (Ao, Bo, _) = random_system(rng, r, m, p), random_system(rng, extra, m, p)
        G = (np.block([[A, np.zeros((r, extra))], [np.zeros((extra, r)), Ao]]),
             np.vstack([B, Bo]), np.hstack([C, np.zeros((p, extra))]))
    elif kind == 2:  # all four Kalman parts, coupled
        sizes = [int(k) for k in rng.integers(0, 8, size=4)]
        sizes[0] = max(sizes[0], 1)
        r, G = sizes[0], kalman_form(rng, *sizes, m, p)
    elif kind == 3:  # a system in parallel with itself
        r = int(rng.integers(1, 16))
        G = parallel_with_itself(random_system(rng, r, m, p))
    else:  # in parallel with itself, then uncontrollable states feeding it and seen at the output
        r, extra = int(rng.integers(1, 11)), int(rng.integers(1, 9))
        A, B, C = parallel_with_itself(random_system(rng, r, m, p))
        Au, _, Cu = random_system(rng, extra, m, p)
        G = (np.block([[A, rng.standard_normal((2 * r, extra))], [np.zeros((extra, 2 * r)), Au]]),
             np.vstack([B, np.zeros((extra, m))]), np.hstack([C, Cu]))
    cond = (1.0, 10.0, 100.0)[index % 3]
    return hidden(rng, G, cond), r


CASES = range(50)


@pytest.mark.parametrize("index", CASES)
def test_order_is_the_known_minimal_order_and_tb01pds(index):
    (A, B, C), r = case(index)
    assert 1 <= A.shape[0] <= 30 and A.shape[0] > r
    assert minimal_order(A, B, C) == r
    assert minimal_order(A, B, C, balance=False) == minimal_order(A, B, C, balance=True) == r
    assert tb01pd_order(A, B, C) == r
    assert tb01pd_order(A, B, C, equil="N") == r


def test_python_control_minreal_agrees():
    for index in CASES[::5]:
        (A, B, C), r = case(index)
        G = control.ss(A, B, C, np.zeros((C.shape[0], B.shape[1])), True)
        assert G.minreal(tol=MINIMAL_ORDER_TOL).nstates == minimal_order(A, B, C) == r


def test_hankel_rank_agrees_on_small_systems():
    # rank O_n C_n of python-control's obsv and ctrb: no staircase involved
    rng = np.random.default_rng(7)
    for _ in range(20):
        m, p = (int(k) for k in rng.integers(1, 4, size=2))
        sizes = [int(k) for k in rng.integers(0, 3, size=4)]
        sizes[0] = max(sizes[0], 1)
        A, B, C = hidden(rng, kalman_form(rng, *sizes, m, p), 10.0)
        A *= 0.9 / max(abs(np.linalg.eigvals(A)))
        s = np.linalg.svd(control.obsv(A, C) @ control.ctrb(A, B), compute_uv=False)
        assert minimal_order(A, B, C) == int(np.count_nonzero(s > 1e-8 * s[0])) == sizes[0]


def test_minimal_realisation_keeps_the_markov_parameters():
    for index in CASES[:10]:
        (A, B, C), r = case(index)
        for balance in (True, False):
            Ar, Br, Cr = minimal_realisation(A, B, C, balance=balance)
            assert Ar.shape == (r, r) and Br.shape == (r, B.shape[1]) and Cr.shape == (C.shape[0], r)
            X, Xr = B.copy(), Br.copy()
            for _ in range(2 * A.shape[0]):
                scale = max(1.0, np.linalg.norm(C @ X))
                assert np.linalg.norm(C @ X - Cr @ Xr) <= 1e-8 * scale
                X, Xr = A @ X, Ar @ Xr


def test_minimal_systems_keep_their_order():
    rng = np.random.default_rng(11)
    for n in (1, 2, 5, 12, 30):
        A, B, C = random_system(rng, n, 1, 1)
        assert minimal_order(A, B, C) == tb01pd_order(A, B, C) == n


# The Laguerre cascade ``phi_k`` with all poles at 0.99: every section reaches the next through
# sqrt(1 - 0.99^2)^2 = 0.02, and the smallest staircase block is 2e-3, far above the tolerance.
@pytest.mark.parametrize("pole", [0.0, 0.9, 0.99, 0.999])
def test_laguerre_basis_realisation_is_minimal(pole):
    A, B, C, _ = Basis(poles=(pole,) * 16).realisation()
    assert C.shape == (16, 16)  # the column of the 16 functions: one input, 16 outputs
    assert minimal_order(A, B, C) == minimal_order(A, B, C, balance=False) == 16
    assert minimal_order(A, B, C[-1:]) == tb01pd_order(A, B, C[-1:]) == 16  # phi_16 alone: degree 16
    assert minimal_order(A, B, np.ones((1, 16))) == 16  # the sum of the functions
    assert minimal_order(A, B, C[:1]) == 1  # phi_1 = sqrt(1 - a^2) / (z - a) sees the first section only


def test_a_zero_near_a_multiple_pole_is_a_near_cancellation():
    # sum_k q_k z^-k with q_8 = 1e-4 has a zero at about -q_8 / q_7 = -0.005 beside the 8-fold pole
    # at 0, which a perturbation of 0.005^8 = 4e-19 moves onto it: numerically of order 7
    A, B, C, _ = Basis(poles=(0.0,) * 8).realisation()
    q = np.array([[1.0, 0.5, 0.3, 0.2, 0.1, 0.05, 0.02, 1e-4]])
    assert minimal_order(A, B, q) == minimal_order(A, B, q, balance=False) == tb01pd_order(A, B, q) == 7
    assert minimal_order(A, B, q, tol=0.0) == 8
    q[0, -1] = 1e-1
    assert minimal_order(A, B, q) == tb01pd_order(A, B, q) == 8


def _scaled(G: System, d: np.ndarray) -> System:
    A, B, C = G
    return A * (d[np.newaxis, :] / d[:, np.newaxis]), B / d[:, np.newaxis], C * d[np.newaxis, :]


def test_balancing_recovers_badly_scaled_states():
    # state scales spread over 8 decades (an exact diagonal similarity): the unbalanced staircase
    # drops genuine couplings, the balanced one does not, and the default balances these
    rng = np.random.default_rng(3)
    unbalanced_wrong = 0
    for index in range(20):
        (A, B, C), r = case(index)
        if index % 2:
            (A, B, C), r = random_system(rng, A.shape[0], B.shape[1], C.shape[0]), A.shape[0]
        G = _scaled((A, B, C), 10.0 ** rng.uniform(-4.0, 4.0, A.shape[0]))
        assert minimal_order(*G) == minimal_order(*G, balance=True) == tb01pd_order(*G) == r
        unbalanced_wrong += minimal_order(*G, balance=False) != r
    assert unbalanced_wrong >= 5


def test_balancing_removes_a_uniform_state_scaling():
    rng = np.random.default_rng(5)
    A, B, C = random_system(rng, 6, 2, 2)
    for s in (1e2, 1e4, 1e6, 1e10):
        assert minimal_order(A, s * B, C / s) == 6
    # the threshold 1e-7 ||1e4 B|| is about 1e-3, every block of C / 1e4 about 1e-4
    assert minimal_order(A, 1e4 * B, C / 1e4, balance=False) == 0


def test_rounding_level_chains_are_left_unbalanced():
    # x2 -> x1 through 1, x3 -> x2 through 1, but u -> (x2, x3) only through rounding: order 1.
    # Balancing evens every row and column, coupling u to the chain by far more than the
    # tolerance; the norm shrinks less than 100 times, so the default keeps the coordinates.
    A = np.array([[0.9, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    B = np.array([[1.0], [1e-17], [1e-17]])
    C = np.array([[1.0, 0.0, 0.0]])
    assert minimal_order(A, B, C) == minimal_order(A, B, C, balance=False) == 1
    assert minimal_order(A, B, C, balance=True) == 3
    assert minimal_order(A.T, C.T, B.T) == 1  # the dual: observed through rounding
    B[1:] = 0.0
    assert minimal_order(A, B, C, balance=True) == 1  # exact zeros stay zero


def _lqg_gains(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    X = scipy.linalg.solve_discrete_are(A, B, np.eye(n), np.eye(m))
    Y = scipy.linalg.solve_discrete_are(A.T, C.T, np.eye(n), np.eye(p))
    F = np.linalg.solve(np.eye(m) + B.T @ X @ B, B.T @ X @ A)
    H = np.linalg.solve(np.eye(p) + C @ Y @ C.T, C @ Y @ A.T).T
    return F, H


@pytest.mark.parametrize("pole", [0.0, 0.5, 0.9])
def test_youla_controller_order(pole):
    # observer + Youla parameter Q = sum_k Q_k phi_k (order n + N p): Q = 0 up to rounding leaves
    # the central controller (order n); a generic Q with one row adds N states (one Jordan chain).
    # TB01PD without balancing agrees; with its default balancing (EQUIL = 'S') it counts 12 for the
    # rounding-level Q, the chain failure the default here avoids.
    rng = np.random.default_rng(17)
    n, m, p = 4, 1, 2
    A, B2, C2 = 0.5 * rng.standard_normal((n, n)), rng.standard_normal((n, m)), rng.standard_normal((p, n))
    F, H = _lqg_gains(A, B2, C2)
    basis = laguerre(8, pole)
    for q, order in ((np.zeros(8 * m * p), n), (1e-16 * rng.standard_normal(8 * m * p), n),
                     (rng.standard_normal(8 * m * p), n + 8)):
        K = youla_controller(A, B2, C2, F, H, basis, q, 1.0)
        assert K.AK.shape == (n + 8 * p, n + 8 * p)
        assert minimal_order(K.AK, K.BK, K.CK) == tb01pd_order(K.AK, K.BK, K.CK, equil="N") == order


def test_empty_and_zero_systems_have_order_zero():
    assert minimal_order(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((3, 0))) == 0
    rng = np.random.default_rng(9)
    A, B, C = random_system(rng, 5, 2, 3)
    assert minimal_order(A, np.zeros_like(B), C) == 0
    assert minimal_order(A, B, np.zeros_like(C)) == 0
    assert minimal_order(A, np.zeros((5, 0)), C) == 0
    assert minimal_order(A, B, np.zeros((0, 5))) == 0
    assert minimal_order(np.zeros((5, 5)), B, C) == 2  # a static gain of rank 2, delayed once
    assert minimal_realisation(A, np.zeros_like(B), C)[0].shape == (0, 0)


def test_any_real_dtype():
    rng = np.random.default_rng(13)
    A, B, C = parallel_with_itself(random_system(rng, 3, 1, 2))
    assert isinstance(minimal_order(A, B, C), int)
    for dtype in (np.float16, np.float32, np.longdouble):
        assert minimal_order(A.astype(dtype), B.astype(dtype), C.astype(dtype)) == 3
    assert minimal_order(np.eye(2, dtype=int), np.ones((2, 1), dtype=int), np.ones((1, 2), dtype=np.int8)) == 1
    assert minimal_order([[0.5]], [[1.0]], [[2.0]]) == 1


@pytest.mark.parametrize(("A", "B", "C", "field"), [
    (np.zeros((2, 3)), np.zeros((2, 1)), np.zeros((1, 3)), "A"),
    (np.zeros(2), np.zeros((2, 1)), np.zeros((1, 2)), "A"),
    (np.zeros((2, 2)), np.zeros((3, 1)), np.zeros((1, 2)), "B"),
    (np.zeros((2, 2)), np.zeros(3), np.zeros((1, 2)), "B"),  # a 1-D B is a column: of the wrong length here
    (np.zeros((2, 2)), np.zeros((2, 1)), np.zeros((1, 3)), "C"),
    (np.zeros((2, 2)), np.zeros((2, 1)), np.zeros((1, 2, 1)), "C"),
    (np.eye(2) * 1j, np.zeros((2, 1)), np.zeros((1, 2)), "A"),
    (np.eye(2), np.array([[np.nan], [0.0]]), np.zeros((1, 2)), "B"),
    (np.eye(2), np.zeros((2, 1)), np.array([["a", "b"]]), "C"),
])
def test_bad_shapes_and_values_name_the_field(A, B, C, field):
    with pytest.raises(InvalidDataError) as err:
        minimal_order(A, B, C)
    assert err.value.field == field
    assert str(err.value).startswith(f"{field}: ")


@pytest.mark.parametrize("tol", [-1e-9, np.inf, np.nan])
def test_bad_tolerance_names_the_field(tol):
    with pytest.raises(InvalidDataError) as err:
        minimal_order(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), tol=tol)
    assert err.value.field == "tol"
