"""The COMPleib plants: shipped data, the one posing rule, and LQG on every posed plant.

Independent references: ``scipy.linalg.expm`` and ``scipy.signal.cont2discrete`` for the sampling,
python-control's ``dlqr`` and ``dlqe`` (on the decorrelated plant) for LQG, Monte Carlo for the
exact cost with a cross weight and correlated noise.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

import problems
from bench.harness import suites
from bench.kernel.errors import InvalidProblemError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import closed_loop, exact_cost
from bench.kernel.simulate import MonteCarlo, simulate_cost
from problems import compleib

POSED = tuple(n for n in compleib.NAMES if n not in compleib.NOT_POSED)
# Posing and solving LQG for these takes seconds each (orders 240-480); the same code path runs
# on every smaller plant in the default run.
LARGE = ("CM4", "CM5", "CBM", "ISS1")
FAST = tuple(n for n in POSED if n not in LARGE)


def _posed(name: str):
    return pytest.param(name, marks=pytest.mark.slow) if name in LARGE else name


def test_the_37_plants_ship_with_the_licence():
    from importlib import resources

    folder = resources.files("problems") / "data" / "compleib"
    shipped = sorted(p.name[:-4] for p in folder.iterdir() if p.name.endswith(".mat"))
    assert sorted(shipped) == sorted(compleib.NAMES) and len(shipped) == 37
    assert "MIT License" in (folder / "LICENSE-controlgym").read_text()


def test_registered_names_are_the_posed_plants():
    names = set(problems.names())
    assert set(POSED) <= names
    assert not names & set(compleib.NOT_POSED)
    assert len(POSED) == 34


@pytest.mark.parametrize("name", sorted(compleib.NOT_POSED))
def test_unposable_plants_say_why(name):
    with pytest.raises(InvalidProblemError, match="not posed"):
        compleib.pose(name)


@pytest.mark.parametrize("name", [_posed(n) for n in POSED])
def test_sampling_is_the_zero_order_hold_of_the_continuous_data(name):
    """``A = expm(A_c Ts)`` and ``[B Bw] = int_0^Ts expm(A_c s) ds [B2 B1]``, checked against scipy's
    own ZOH (``cont2discrete``, an independent implementation) to 1e-9 relative to the matrix norms."""
    p = problems.get(name)
    plant = compleib.load(name)
    o = p.origin
    np.testing.assert_array_equal(o.A, plant.A)
    np.testing.assert_array_equal(o.C1, plant.C1)
    Ad = scipy.linalg.expm(plant.A * p.Ts)
    assert np.linalg.norm(p.A - Ad) <= 1e-9 * max(1.0, np.linalg.norm(Ad))
    Bs = np.hstack([plant.B2, plant.B1])
    _, Bd, _, _, _ = scipy.signal.cont2discrete((plant.A, Bs, plant.C, np.zeros((plant.C.shape[0], Bs.shape[1]))),
                                                p.Ts, method="zoh")
    m, q = plant.B2.shape[1], plant.B1.shape[1]
    assert np.linalg.norm(p.B - Bd[:, :m]) <= 1e-9 * max(1.0, np.linalg.norm(Bd))
    assert np.linalg.norm(p.Bw[:, :q] - Bd[:, m:]) <= 1e-9 * max(1.0, np.linalg.norm(Bd))
    np.testing.assert_array_equal(p.C, plant.C)


@pytest.mark.parametrize("name", [_posed(n) for n in POSED])
def test_weights_noises_and_sample_time_follow_the_rule(name):
    p, plant, ps = problems.get(name), compleib.load(name), compleib.posing(name)
    Ts = p.Ts
    mantissa = Ts / 10.0 ** math.floor(math.log10(Ts))
    assert round(mantissa, 9) in (1.0, 2.0, 5.0)
    assert ps.omega * Ts <= compleib.STEP < 2.5 * ps.omega * Ts  # rounded down by at most 2.5x
    np.testing.assert_allclose(p.N, plant.C1.T @ plant.D12, atol=1e-14)
    np.testing.assert_allclose(p.R, plant.D12.T @ plant.D12 + ps.eps_R * np.eye(p.n_inputs), atol=1e-14)
    np.testing.assert_allclose(p.Q, plant.C1.T @ plant.C1 + ps.eps_Q * np.eye(p.n_states), atol=1e-12)
    q, pp = plant.B1.shape[1], plant.C.shape[0]
    np.testing.assert_allclose(p.W[:q, :q], np.eye(q) / Ts)
    np.testing.assert_allclose(p.V * Ts, plant.D21 @ plant.D21.T + ps.eps_V * np.eye(pp), atol=1e-12)
    np.testing.assert_allclose(p.S[:q] * Ts, plant.D21.T, atol=1e-14)
    assert (ps.eps_W > 0) == (p.Bw.shape[1] > q)


@pytest.mark.parametrize("name", [_posed(n) for n in POSED])
def test_lqg_exists_and_matches_python_control(name):
    """Both DAREs have stabilising solutions; the LQR gain F equals ``control.dlqr(A, B, Q, R, N)`` and the predictor
    gain ``control.dlqe`` of the decorrelated plant plus ``Bw S V^-1`` (1e-6 relative: the large
    plants' Riccati solutions are ill-conditioned, and two DARE solvers agree to about that)."""
    p = problems.get(name)
    sol = lqg_solution(p)
    assert np.max(np.abs(np.linalg.eigvals(p.A - p.B @ sol.F))) < 1.0
    assert np.max(np.abs(np.linalg.eigvals(p.A - sol.H @ p.C))) < 1.0
    SV = p.S @ np.linalg.inv(p.V)
    Wx = p.Bw @ (p.W - SV @ p.S.T) @ p.Bw.T
    args_lqr = (p.A, p.B, p.Q, p.R, p.N)
    args_lqe = (p.A - p.Bw @ SV @ p.C, np.eye(p.n_states), p.C, 0.5 * (Wx + Wx.T), p.V)
    try:  # slycot's solver where it vouches for its accuracy, scipy's where it does not (AC14, DLR2)
        F, _, _ = control.dlqr(*args_lqr)
        H_dec, _, _ = control.dlqe(*args_lqe)
    except Exception:  # noqa: BLE001 - python-control turns slycot's accuracy warning into an error
        F, _, _ = control.dlqr(*args_lqr, method="scipy")
        H_dec, _, _ = control.dlqe(*args_lqe, method="scipy")
    np.testing.assert_allclose(sol.F, F, rtol=1e-6, atol=1e-6 * np.abs(F).max())
    H = np.asarray(H_dec) + p.Bw @ SV
    np.testing.assert_allclose(sol.H, H, rtol=1e-6, atol=1e-6 * np.abs(H).max())


@pytest.mark.parametrize("name", ["HE5", "AC7"])
def test_exact_cost_with_cross_weight_and_correlated_noise_matches_simulation(name):
    """HE5 and AC7 have N = C1'D12 != 0 and S = D21'/Ts != 0: the scorer's exact cost of a detuned
    LQG controller lies in the Monte Carlo 99.9% interval."""
    p = problems.get(name)
    assert np.any(p.N) and np.any(p.S)
    K = lqg_solution(p).controller
    ctrl = type(K)(AK=K.AK, BK=1.1 * K.BK, CK=K.CK, dt=K.dt)  # 2% (HE5), 2.5% (AC7) above J_LQG
    exact = exact_cost(p, ctrl)
    mean, hw = simulate_cost(closed_loop(p, ctrl), p, MonteCarlo(episodes=300, steps=4000, seed=3))
    assert abs(mean - exact) < hw * 3.29 / 1.96


def test_suites_cover_the_plants():
    small = suites.get("compleib-small").entries[0].problems
    assert small == compleib.small_names()
    assert all(problems.get(n).n_states <= 20 for n in small) and len(small) == 21
    assert set(suites.get("compleib").entries[0].problems) == set(POSED)
    quick = suites.get("quick").entries[0]
    assert set(compleib.NAMES) <= set(quick.exclude)


def test_source_exposes_the_continuous_data_and_the_rule():
    p = problems.get("AC1")
    assert p.origin.D21.shape == (3, 3) and p.origin.D12.shape == (2, 3)
    assert "omega" in p.origin.sampling and p.Ts == 0.2


def test_methods_state_why_they_skip_a_plant():
    """Each method is asked first (`supports`, from the interface alone); a reason becomes a skipped row."""
    import methods
    from bench.toolkit.environment import EnvSpec, env_spec

    def spec(name: str) -> EnvSpec:  # the sizes a plan reads from the data file, without posing the plant
        s = problems.summary(name)
        return EnvSpec("env-test", s.n_inputs, s.n_outputs, 0.01, s.n_states)

    big, small = spec("CM1"), env_spec(problems.get("HE1"))  # orders 20 and 4
    h2hinf = methods.get("h2hinf-lmi")
    assert "plant order 20 > 10" in h2hinf.supports(big) and "youla-frontier" in h2hinf.supports(big)
    assert h2hinf.supports(small) is None
    hinf = methods.get("hinf-lmi")  # the Riccati route runs at any order; the LMI alone stops where its SDP cannot fit
    for s in (small, big, spec("CM5")):
        assert hinf.supports(s, hinf.resolve(None, {"solver": "auto"})) is None
    reason = hinf.supports(spec("CM3"), hinf.resolve(None, {"solver": "lmi"}))
    assert "GiB" in reason and "solver=riccati" in reason
    assert hinf.supports(small, hinf.resolve(None, {"solver": "lmi"})) is None
    for name in ("rl-search", "structured-frontier"):
        assert methods.get(name).supports(small) is None
        assert methods.get(name).supports(spec("AC14")).startswith("plant order 40 > 20")
    assert methods.get("rl-rollout").supports(env_spec(problems.get("doyle"))) is None
    for name in ("lqg", "ltr"):
        assert methods.get(name).supports(spec("CM5")) is None


def test_frontier_targets_are_relative_to_the_plant():
    from bench.kernel.scoring import lqg_reference
    from bench.toolkit.targets import disk_margin_target

    p = problems.get("HE1")
    assert disk_margin_target(p, 0.0, 1.5) == pytest.approx(1.5 * lqg_reference(p).m_d, rel=1e-12)
    assert disk_margin_target(p, 1.3, 1.5) == 1.3
    with pytest.raises(Exception, match="m_d_factor"):
        disk_margin_target(p, 0.0, 1.0)


def test_describe_gives_the_posed_sizes_and_title_without_posing():
    import problems

    for name in ("AC1", "HE1", "DIS1"):
        problems.registry().reset()
        n, m, p, title = problems.describe(name)
        assert problems.registry().built(name) is None  # described from the data file, not posed
        posed = problems.get(name)
        assert (n, m, p, title) == (posed.n_states, posed.n_inputs, posed.n_outputs, posed.title)
    assert problems.describe("doyle")[:3] == (2, 1, 1)  # an eagerly built problem describes itself


@pytest.mark.parametrize("threads", ["1", "2"])
def test_the_posing_does_not_depend_on_the_blas_thread_count(threads):
    # LAH's filter DARE is solvable in floating point with two BLAS threads and not with one; posing
    # runs single-threaded, so every machine poses the same problem (with the process-noise term).
    code = "from problems import compleib; print(compleib.posing('LAH').regularisations())"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "Bw W Bw' + 9.28e-13 I"
