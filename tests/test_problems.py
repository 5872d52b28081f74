"""The problem library: seed digits, discretisation, LQG solvability, margins, validation errors.

Independent sources: the seed's printed matrices (typed here from the .tex, not imported),
``scipy.signal.cont2discrete`` for the zero-order hold, and ``control.disk_margins`` on a
frequency grid for the loop-at-a-time disk margins.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.signal

import bench
import problems
from bench.kernel.errors import InvalidProblemError, UnknownNameError
from bench.kernel.lqg_solution import lqg_solution
from problems.problem import Problem, zoh

NEW_PROBLEMS = ["two-mass-spring", "distillation", "spinning-satellite", "boeing747-lateral"]
MIMO_PROBLEMS = ["distillation", "spinning-satellite", "boeing747-lateral"]

# The seed's printed data (Venkataraman & Seiler, Sections III-A and IV), typed from the .tex.
SEED = {
    "doyle": dict(
        A=[[1.1052, 0.1105], [0.0, 1.1052]],
        B=[[0.0053], [0.1052]],
        Bw=[[0.1105], [0.1052]],
        C=[[1.0, 0.0]],
        Q=[[1e3, 1e3], [1e3, 1e3]],
        R=[[1.0]],
        W=[[1e3]],
        V=[[1.0]],
        Ts=0.1,
    ),
    "flexible": dict(
        A=[[0.9139, 0, 0, 0.0823], [0, 0.6238, 0.0776, 0], [0, -7.7632, 0.6083, 0], [0, 0, 0, 0.9139]],
        B=[[0.0861], [0.3762], [7.7632], [0.0]],
        Bw=[[0.0017], [0.0], [0.0], [0.0387]],
        C=[[1.0, 10.0, 0.0, 1.0]],
        Q=[[4.0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]],
        R=[[1.0]],
        W=[[1.0]],
        V=[[0.01]],
        Ts=0.09,
    ),
}


# --------------------------------------------------------------------------- seed problems
@pytest.mark.parametrize("name", sorted(SEED))
def test_seed_problem_has_the_printed_digits(name: str) -> None:
    p = problems.get(name)
    for field, printed in SEED[name].items():
        np.testing.assert_array_equal(getattr(p, field), np.atleast_2d(printed) if field != "Ts" else printed,
                                      err_msg=field)


@pytest.mark.parametrize("name", sorted(SEED))
def test_seed_problem_origin_reproduces_printed_samples(name: str) -> None:
    p = problems.get(name)
    o = p.origin
    A, B, Bw = zoh(np.asarray(o.A, float), np.asarray(o.B, float), np.asarray(o.Bw, float), p.Ts)
    # The seed prints four decimals, so a correct continuous model rounds to the printed digits:
    # |exact - printed| <= half a unit in the last place = 5e-5 (plus float slack).
    for field, exact in dict(A=A, B=B, Bw=Bw).items():
        err = np.max(np.abs(exact - getattr(p, field)))
        assert err <= 5e-5 + 1e-12, f"{field}: ZOH of origin is {err:.2e} from the printed digits"
    np.testing.assert_array_equal(np.asarray(o.C, float), p.C)


# --------------------------------------------------------------------------- new problems
@pytest.mark.parametrize("name", NEW_PROBLEMS)
def test_zoh_matches_scipy_cont2discrete(name: str) -> None:
    p = problems.get(name)
    o = p.origin
    Ac, Bc, Bwc, Cc = (np.asarray(m, float) for m in (o.A, o.B, o.Bw, o.C))
    Bj = np.hstack([Bc, Bwc])
    Ad, Bd, Cd, Dd, dt = scipy.signal.cont2discrete((Ac, Bj, Cc, np.zeros((Cc.shape[0], Bj.shape[1]))),
                                                    p.Ts, method="zoh")
    m = Bc.shape[1]
    # Both are exact matrix-exponential formulas; only rounding separates them.
    np.testing.assert_allclose(p.A, Ad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(p.B, Bd[:, :m], rtol=0, atol=1e-12)
    np.testing.assert_allclose(p.Bw, Bd[:, m:], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(p.C, Cd)
    assert dt == p.Ts
    assert p.citation and p.notes and p.title
    assert p.origin.method == "zoh"


@pytest.mark.parametrize("name", NEW_PROBLEMS)
def test_lqg_exists_and_stabilises(name: str) -> None:
    p = problems.get(name)
    sol = lqg_solution(p)
    s = bench.score(p, sol.controller)
    assert s.stable and s.spectral_radius < 1.0
    assert math.isfinite(s.cost) and s.cost > 0
    # The closed-form LQG cost and the scorer's Lyapunov cost are two formulas for one number.
    assert s.cost == pytest.approx(sol.cost, rel=1e-8)
    assert all(math.isfinite(a) and a > 0 for a in s.alpha_loop)
    assert math.isfinite(s.alpha) and s.alpha > 0


@pytest.mark.parametrize("name", NEW_PROBLEMS)
def test_multiloop_margin_not_above_loop_at_a_time(name: str) -> None:
    # Simultaneous perturbations of all channels include single-channel ones, so the all-at-once
    # disk margin cannot exceed the smallest loop-at-a-time one: alpha is a certified lower bound on
    # the former, each alpha_loop at or above its true value (by at most DISK_MARGIN_TOL relative).
    p = problems.get(name)
    s = bench.score(p, lqg_solution(p).controller)
    assert s.alpha <= min(s.alpha_loop)
    assert s.alpha_multiloop_low <= s.alpha_multiloop_high


def _siso_loop(p: Problem, i: int) -> control.StateSpace:
    """Loop transfer at plant input ``i`` with every other loop closed (negative-feedback sign).

    Built from python-control objects only: ``G = K P`` maps plant inputs to controller outputs;
    closing the other channels gives ``(I - G D_o)^-1 G`` from an injection at input ``i``.
    """
    G = lqg_solution(p).controller.to_statespace() * p.plant()
    m = p.n_inputs
    others = np.eye(m)
    others[i, i] = 0.0
    T = control.feedback(G, control.ss([], [], [], others, p.Ts), sign=1)
    return -T[i, i]


def _grid_disk_margin(L: control.StateSpace, Ts: float) -> float:
    """``control.disk_margins`` on a dense log grid up to Nyquist, refined around its worst point."""
    nyq = np.pi / Ts * (1 - 1e-9)
    w = np.logspace(-6, np.log10(nyq), 4000)
    dm = control.disk_margins(L, w, returnall=True)[0]
    k = int(np.argmin(dm))
    fine = np.linspace(w[max(k - 2, 0)], w[min(k + 2, w.size - 1)], 2000)
    return float(control.disk_margins(L, np.concatenate([w, fine]))[0])


@pytest.mark.parametrize("name", NEW_PROBLEMS)
def test_loop_at_a_time_disk_margins_match_python_control(name: str) -> None:
    p = problems.get(name)
    s = bench.score(p, lqg_solution(p).controller)
    for i in range(p.n_inputs):
        grid = _grid_disk_margin(_siso_loop(p, i), p.Ts)
        # A grid can only miss the peak of |S - 1/2|, so its alpha is an upper bound; the exact
        # value may sit below it by the refined grid's resolution (well under 1e-4 relative).
        assert s.alpha_loop[i] <= grid * (1 + 1e-9), f"channel {i}: exact {s.alpha_loop[i]} > grid {grid}"
        assert s.alpha_loop[i] == pytest.approx(grid, rel=1e-4), f"channel {i}"


def test_mimo_problems_are_mimo() -> None:
    for name in MIMO_PROBLEMS:
        p = problems.get(name)
        assert p.n_inputs >= 2 and p.n_outputs >= 2
    assert problems.get("two-mass-spring").is_siso


def test_unit_circle_modes_are_present_where_the_source_has_them() -> None:
    # Imaginary-axis poles sample onto the unit circle; validation must have accepted them.
    for name, count in [("spinning-satellite", 2), ("two-mass-spring", 4)]:
        eig = np.linalg.eigvals(problems.get(name).A)
        assert np.sum(np.abs(np.abs(eig) - 1.0) < 1e-6) == count, name


# --------------------------------------------------------------------------- registry
def test_builtins_load_without_broken_entries() -> None:
    names = problems.names()
    for name in ["doyle", "flexible", *NEW_PROBLEMS]:
        assert name in names
    assert problems.broken() == []


def test_unknown_problem_lists_known_names() -> None:
    with pytest.raises(UnknownNameError) as exc:
        problems.get("nope")
    msg = str(exc.value)
    assert "'nope'" in msg
    for name in problems.names():
        assert name in msg
    assert sorted(exc.value.known) == sorted(problems.names())


# --------------------------------------------------------------------------- validation
def _base() -> dict:
    """A small valid problem (stable plant, every weight fine) to break one field at a time."""
    return dict(
        name="base",
        A=[[0.9, 0.1], [0.0, 0.8]],
        B=[[0.0], [1.0]],
        Bw=[[1.0], [1.0]],
        C=[[1.0, 0.0]],
        D=[[0.0]],
        Q=[[1.0, 0.0], [0.0, 1.0]],
        R=[[1.0]],
        W=[[1.0]],
        V=[[0.1]],
        Ts=0.1,
    )


def _raises(field: str, **changes) -> InvalidProblemError:
    data = _base()
    data.update(changes)
    with pytest.raises(InvalidProblemError) as exc:
        Problem(**data)
    assert exc.value.field == field
    assert str(exc.value).startswith(f"{field}: ")
    return exc.value


def test_base_problem_is_valid() -> None:
    Problem(**_base())


WRONG_SHAPES = {
    "A": np.zeros((2, 2, 2)),
    "B": [[0.0], [1.0], [0.0]],
    "Bw": [[1.0], [1.0], [1.0]],
    "C": [[1.0, 0.0, 0.0]],
    "D": [[0.0, 0.0]],
    "Q": np.eye(3),
    "R": np.eye(2),
    "W": np.eye(2),
    "V": np.eye(2),
}


@pytest.mark.parametrize("field", sorted(WRONG_SHAPES))
def test_wrong_shape_names_the_field(field: str) -> None:
    _raises(field, **{field: WRONG_SHAPES[field]})


def test_non_square_A() -> None:
    err = _raises("A", A=[[0.9, 0.1, 0.0], [0.0, 0.8, 0.0]])
    assert "square" in err.reason


@pytest.mark.parametrize("field", ["A", "B", "Bw", "C", "D", "Q", "R", "W", "V"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_entries(field: str, bad: float) -> None:
    value = np.array(_base()[field], dtype=float)
    value[0, 0] = bad
    err = _raises(field, **{field: value})
    assert "NaN or infinite" in err.reason


@pytest.mark.parametrize("field", ["A", "B", "C", "Q"])
def test_complex_entries_are_refused_not_truncated(field: str) -> None:
    value = np.array(_base()[field], dtype=complex)
    value[0, 0] += 1e-3j
    err = _raises(field, **{field: value})
    assert "complex" in err.reason


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("Q", [[1.0, 0.5], [0.0, 1.0]], "symmetric"),
        ("Q", [[1.0, 0.0], [0.0, -0.1]], "positive semidefinite"),
        ("R", [[0.0]], "positive definite"),
        ("R", [[-1.0]], "positive definite"),
        ("W", [[-1.0]], "positive semidefinite"),
        ("V", [[0.0]], "positive definite"),
        ("V", [[-0.1]], "positive definite"),
    ],
)
def test_weights_and_covariances(field: str, value, words: str) -> None:
    err = _raises(field, **{field: value})
    assert words in err.reason


@pytest.mark.parametrize("Ts", [0.0, -0.1, np.nan, np.inf, "fast", None])
def test_bad_sample_time(Ts) -> None:
    _raises("Ts", Ts=Ts)


def test_not_stabilisable() -> None:
    # Mode 1.2 lives in x1, which B = [0; 1] cannot reach.
    err = _raises("B", A=[[1.2, 0.0], [0.0, 0.5]], B=[[0.0], [1.0]], C=[[1.0, 1.0]])
    assert "stabilisable" in err.reason


def test_not_detectable() -> None:
    # Mode 1.2 lives in x1, which C = [0 1] cannot see.
    err = _raises("C", A=[[1.2, 0.0], [0.0, 0.5]], B=[[1.0], [1.0]], C=[[0.0, 1.0]])
    assert "detectable" in err.reason


def test_unit_circle_mode_not_penalised_by_Q() -> None:
    # Mode 1 is controllable and observable from y, but Q ignores it: the LQR DARE has no
    # stabilising solution.
    err = _raises("Q", A=[[1.0, 0.0], [0.0, 0.5]], B=[[1.0], [1.0]], C=[[1.0, 1.0]],
                  Q=[[0.0, 0.0], [0.0, 1.0]])
    assert "unit circle" in err.reason


def test_unit_circle_mode_not_excited_by_W() -> None:
    err = _raises("W", A=[[1.0, 0.0], [0.0, 0.5]], B=[[1.0], [1.0]], C=[[1.0, 1.0]],
                  Bw=[[0.0], [1.0]])
    assert "unit circle" in err.reason
