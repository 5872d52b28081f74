"""bench.hinf_synthesis on any generalised plant (D22 != 0 included), certified by the closed loop.

References: slycot's Riccati-based ``sb10dd`` (optimal gamma by bisection on its feasibility, each
controller checked) and ``ab13dd`` (closed-loop norm); an explicit frequency-response LFT for
`GeneralizedPlant.close`. The harness's cell runner turns an SDP result that fails its certificate
into a failed row.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import bench
import methods
import problems
from bench.harness.runner import Cell, resolve, run_cell
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import hinf_norm
from bench.toolkit import lmi
from bench.toolkit.generalized_plant import disk_channel, lqg_plant, tradeoff_plant
from bench.toolkit.hinf import hinf_synthesis

slycot = pytest.importorskip("slycot")

from bench.toolkit.riccati_reference import sb10dd_gamma  # noqa: E402 - needs slycot


def slicot_sb10dd_example() -> bench.GeneralizedPlant:
    """The example of SLICOT's SB10DD documentation (SLICOT Library, routine SB10DD, 'Example';
    data file TSB10DD): n = 6, three disturbances, two controls, three errors, two measurements,
    ``D22 = [[1, -1], [2, 1]]``; the documentation designs at gamma = 111.294."""
    A = np.array([[-0.7, 0.0, 0.3, 0.0, -0.5, -0.1], [-0.6, 0.2, -0.4, -0.3, 0.0, 0.0],
                  [-0.5, 0.7, -0.1, 0.0, 0.0, -0.8], [-0.7, 0.0, 0.0, -0.5, -1.0, 0.0],
                  [0.0, 0.3, 0.6, -0.9, 0.1, -0.4], [0.5, -0.8, 0.0, 0.0, 0.2, -0.9]])
    B = np.array([[-1.0, -2.0, -2.0, 1.0, 0.0], [1.0, 0.0, 1.0, -2.0, 1.0], [-3.0, -4.0, 0.0, 2.0, -2.0],
                  [1.0, -2.0, 1.0, 0.0, -1.0], [0.0, 1.0, -2.0, 0.0, 3.0], [1.0, 0.0, 3.0, -1.0, -2.0]])
    C = np.array([[1.0, -1.0, 2.0, -2.0, 0.0, -3.0], [-3.0, 0.0, 1.0, -1.0, 1.0, 0.0],
                  [0.0, 2.0, 0.0, -4.0, 0.0, -2.0], [1.0, -3.0, 0.0, 0.0, 3.0, 1.0],
                  [0.0, 1.0, -2.0, 1.0, 0.0, -2.0]])
    D = np.array([[1.0, -1.0, -2.0, 0.0, 0.0], [0.0, 1.0, 0.0, 1.0, 0.0], [2.0, -1.0, -3.0, 0.0, 1.0],
                  [0.0, 1.0, 0.0, 1.0, -1.0], [0.0, 0.0, 1.0, 2.0, 1.0]])
    return bench.GeneralizedPlant(A=A, B1=B[:, :3], B2=B[:, 3:], C1=C[:3], C2=C[3:], D11=D[:3, :3],
                                  D12=D[:3, 3:], D21=D[3:, :3], D22=D[3:, 3:], dt=1.0)


def doyle_with_feedthrough(d: float = 0.3) -> problems.Problem:
    """Doyle's example with a feedthrough ``y = C x + d u + v`` (a D != 0 problem)."""
    return dataclasses.replace(problems.get("doyle"), name="doyle-feedthrough", D=[[d]])


def tradeoff(name: str, weight: float) -> bench.GeneralizedPlant:
    p = problems.get(name)
    return tradeoff_plant(p, weight, lqg_solution(p).cost)


def widely_scaled(P: bench.GeneralizedPlant) -> bench.GeneralizedPlant:
    """``P`` in state coordinates scaled over eight decades (transfer functions, hence gamma, unchanged)."""
    return P.transformed(np.diag(np.logspace(-4, 4, P.A.shape[0])))


# (label, plant): modes on the unit circle (spinning-satellite), within 1.5e-4 of it (boeing747-lateral),
# a sampled undamped pair (two-mass-spring), an unstable plant (doyle), a realisation scaled over eight
# decades, and D22 != 0 (the SLICOT example; Doyle's example with a feedthrough).
PLANTS = {
    "sb10dd-example (D22 != 0)": slicot_sb10dd_example,
    "spinning-satellite, weight 1": lambda: tradeoff("spinning-satellite", 1.0),
    "boeing747-lateral, weight 1": lambda: tradeoff("boeing747-lateral", 1.0),
    "two-mass-spring, weight 1": lambda: tradeoff("two-mass-spring", 1.0),
    "doyle, weight 0.1": lambda: tradeoff("doyle", 0.1),
    "flexible, weight 1, scaled 1e-4..1e4": lambda: widely_scaled(tradeoff("flexible", 1.0)),
    "doyle with D = 0.3 (D22 != 0)": lambda: tradeoff_plant(doyle_with_feedthrough(), 1.0, 1.0e5),
}


#: sb10dd's reference is computed on the unscaled realisation (gamma depends on the transfer function
#: only): on the scaled one sb10dd's bisection ends at 20.80 against the certified 11.59 (its Riccati
#: solutions lose accuracy there), so it is no reference for it.
REFERENCE = {"flexible, weight 1, scaled 1e-4..1e4": lambda: tradeoff("flexible", 1.0)}


@pytest.mark.parametrize("solver", ["lmi", "riccati"])
@pytest.mark.parametrize("label", list(PLANTS))
def test_gamma_matches_sb10dd_within_1_percent(label, solver):
    # The current form (DK free) is the problem sb10dd solves. Measured: the LMI's gamma_opt within 4.4e-5
    # on every plant here (the SLICOT example's LMI ends optimal_inaccurate and is certified), both routes'
    # certified norms within 0.2%; test tolerance 1%. sb10dd's level is an upper bound on the optimum
    # (bisection rtol 1e-6): the Riccati route's norm has come out at most 2e-5 below it.
    P = PLANTS[label]()
    res = hinf_synthesis(P, "current", solver=solver)
    g_ric = sb10dd_gamma(REFERENCE.get(label, PLANTS[label])(), hi=10 * res.gamma)
    assert res.route == solver and "verified" in res.solver_status
    assert res.gamma == pytest.approx(g_ric, rel=1e-2)
    assert res.verified_norm == pytest.approx(g_ric, rel=1e-2)
    if solver == "lmi":
        assert res.verified_norm <= res.gamma_used * (1 + res.tolerance)
    assert res.verified_norm >= g_ric * (1 - 1e-4)


@pytest.mark.parametrize("label", ["sb10dd-example (D22 != 0)", "doyle with D = 0.3 (D22 != 0)",
                                   "boeing747-lateral, weight 1"])
def test_verified_norm_is_the_closed_loop_norm(label):
    # slycot's ab13dd on the closed loop of the ORIGINAL plant (D22 included) with the returned
    # controller. Both are certified level-set methods (ab13dd tol 1e-10, hinf_norm 2e-10), but ab13dd may
    # stop on a plateau below the peak (boeing747-lateral with the Riccati route's controller: the value at
    # w = 0, 1.2e-8 below the one at 1.13 rad/s): never above ours, at most 1e-7 below.
    P = PLANTS[label]()
    res = hinf_synthesis(P)
    A, B, C, D = P.close(res.controller)
    gpeak, _ = slycot.ab13dd("D", "I", "N", "D", A.shape[0], B.shape[1], C.shape[0], A, np.eye(A.shape[0]),
                             B, C, D, 1e-10)
    assert float(gpeak) <= res.verified_norm * (1 + 1e-9) and res.verified_norm <= float(gpeak) * (1 + 1e-7)
    assert res.verified_norm <= res.gamma_used * (1 + res.tolerance)
    assert np.max(np.abs(np.linalg.eigvals(A))) < 1.0


def test_close_with_d22_is_the_lower_lft():
    # T(z) = P11 + P12 K (I - P22 K)^-1 P21 from the plant's and the controller's own frequency
    # responses, at 40 points of the unit circle; rounding only: 1e-9 relative.
    P = slicot_sb10dd_example()
    K = hinf_synthesis(P).controller
    A, B, C, D = P.close(K)
    for z in np.exp(1j * np.linspace(0.01, np.pi, 40)):
        R = np.linalg.inv(z * np.eye(P.A.shape[0]) - P.A)
        P11 = P.C1 @ R @ P.B1 + P.D11
        P12 = P.C1 @ R @ P.B2 + P.D12
        P21 = P.C2 @ R @ P.B1 + P.D21
        P22 = P.C2 @ R @ P.B2 + P.D22
        Kz = K.CK @ np.linalg.solve(z * np.eye(K.order) - K.AK, K.BK) + K.DK
        lft = P11 + P12 @ Kz @ np.linalg.solve(np.eye(2) - P22 @ Kz, P21)
        cl = C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D
        assert np.max(np.abs(cl - lft)) <= 1e-9 * np.max(np.abs(lft))


def test_delayed_form_and_an_inaccurate_solve_that_verifies(monkeypatch):
    # Force cvxpy to report 'optimal_inaccurate' on every solve of a good solution: accepted and marked.
    real = lmi.run_clarabel

    def inaccurate(problem):
        real(problem)
        problem._status = "optimal_inaccurate"

    monkeypatch.setattr(lmi, "run_clarabel", inaccurate)
    res = hinf_synthesis(tradeoff("doyle", 1.0), "delayed", solver="lmi")
    assert res.solver_status == "lmi: optimal_inaccurate, optimal_inaccurate, optimal_inaccurate, verified"
    assert not res.converged and res.controller.is_delayed
    assert res.verified_norm <= res.gamma_used * (1 + res.tolerance)


def test_a_claim_the_controller_does_not_meet_is_a_method_error(monkeypatch):
    real = lmi.min_gamma

    def overclaiming(*args, **kwargs):  # the SDP's bound halved: the controller cannot meet it
        sol = real(*args, **kwargs)
        return dataclasses.replace(sol, gamma_opt=sol.gamma_opt / 2, gamma_used=sol.gamma_used / 2)

    monkeypatch.setattr(lmi, "min_gamma", overclaiming)
    with pytest.raises(bench.MethodError, match=r"closed-loop norm 93\.\d+ exceeds the SDP's bound 46\.\d+") as err:
        hinf_synthesis(tradeoff("doyle", 1.0), solver="lmi")
    assert err.value.verdict == "solver failed"
    # auto: the Riccati route answers, and the LMI's failure is reported beside it
    res = hinf_synthesis(tradeoff("doyle", 1.0))
    assert res.route == "riccati" and res.routes["lmi"].startswith("failed: closed-loop norm 93.")


def _cell(method: str, overrides: dict) -> Cell:
    m = methods.get(method)
    return Cell(problem="doyle", method=method, params=resolve(m, "doyle", overrides), seed=0)


def test_unverified_hinf_lmi_result_is_a_failed_row_with_the_numbers(monkeypatch):
    real = lmi.reconstruct

    def corrupted(P, v):  # the reconstructed controller's input gain tripled
        K = real(P, v)
        return dataclasses.replace(K, BK=3.0 * K.BK)

    monkeypatch.setattr(lmi, "reconstruct", corrupted)
    row = run_cell(_cell("hinf-lmi", {"weight": 1.0, "solver": "lmi"}))
    assert row["status"] == "failed" and row["solver_status"] == "solver failed (raised MethodError)"
    assert "MethodError" in row["error"]
    assert re.search(r"closed loop unstable \(spectral radius 1\.0\d+ >= 1\) with the SDP's controller "
                     r"\(status optimal", row["error"])


def test_unverified_h2hinf_result_is_a_failed_row_with_the_numbers(monkeypatch):
    real = lmi.h2_constraint

    def shrunk_bound(P, v, eps=0.0, delta=True):  # the SDP minimises and reports 1% of its true cost bound
        cons, tr = real(P, v, eps, delta)          # (the loosest scaling's is 7x the exact cost on Doyle)
        return cons, 0.01 * tr

    monkeypatch.setattr(lmi, "h2_constraint", shrunk_bound)
    row = run_cell(_cell("h2hinf-lmi", {"m_d": 1.1}))
    assert row["status"] == "failed" and row["solver_status"] == "solver failed (raised MethodError)"
    assert "not verified: exact cost" in row["error"] and "exceeds the SDP's bound" in row["error"]


def test_h2hinf_inaccurate_solve_that_verifies_is_accepted(monkeypatch):
    real = lmi.run_clarabel

    def inaccurate(problem):
        real(problem)
        problem._status = "optimal_inaccurate"

    monkeypatch.setattr(lmi, "run_clarabel", inaccurate)
    row = run_cell(_cell("h2hinf-lmi", {"m_d": 1.1}))
    assert row["status"] == "ok"
    assert row["solver_status"].startswith("optimal_inaccurate, verified (disk scaling")
    assert row["m_d"] >= 1.1 and row["cost"] <= row["info"]["cost_bound"] * (1 + lmi.VERIFY_RTOL)


# ----------------------------------------------------------------- problems with a feedthrough D != 0
def test_lqg_plant_with_feedthrough_carries_the_scorers_loop():
    # lqg_plant's D22 and D21 blocks against the kernel's own interconnection: the disk channel closed
    # with the (shifted) LQG controller has norm 1/alpha as scored; rounding only: 1e-8.
    p = doyle_with_feedthrough()
    P = lqg_plant(p)
    assert np.array_equal(P.D22, p.D) and np.array_equal(P.D21[:, -1:], p.D)
    K = lqg_solution(p).controller
    g = hinf_norm(*disk_channel(p).close(K), p.Ts).value
    assert 1.0 / g == pytest.approx(bench.score(p, K).alpha, rel=1e-8)


@pytest.mark.parametrize("form", ["current", "delayed"])
def test_hinf_lmi_on_a_feedthrough_problem(form):
    p = doyle_with_feedthrough()
    s = methods.get("hinf-lmi").synthesize(p, {"weight": 1.0, "form": form}, 0)
    P = tradeoff_plant(p, 1.0, lqg_solution(p).cost)  # original coordinates, D22 = D
    norm = hinf_norm(*P.close(s.controller), P.dt).value
    assert norm == pytest.approx(s.info["verified_norm"], rel=1e-8)
    assert norm <= s.info["gamma_reconstruction"] * (1 + lmi.VERIFY_RTOL)
    assert bench.score(p, s.controller).stable
    if form == "current":  # sb10dd's optimum of the same plant, D22 included
        assert s.info["gamma"] == pytest.approx(sb10dd_gamma(P, hi=10 * s.info["gamma"]), rel=1e-2)


def test_h2hinf_lmi_on_a_feedthrough_problem():
    p = doyle_with_feedthrough()
    s = methods.get("h2hinf-lmi").synthesize(p, {"m_d": 1.1, "m_d_factor": 1.25, "form": "delayed"}, 0)
    sc = bench.score(p, s.controller)
    assert sc.stable and sc.m_d >= 1.1
    assert sc.cost <= s.info["cost_bound"] * (1 + lmi.VERIFY_RTOL)
    assert "verified" in s.solver_status


# ----------------------------------------------------------------- the public type's validation
def test_generalized_plant_validation_names_the_field():
    P = slicot_sb10dd_example()
    with pytest.raises(bench.InvalidDataError, match=r"^D21: has 2 columns; B1 has 3$"):
        dataclasses.replace(P, D21=P.D21[:, :2])
    with pytest.raises(bench.InvalidDataError, match=r"^D22: has 1 columns; B2 has 2$"):
        dataclasses.replace(P, D22=P.D22[:, :1])
    with pytest.raises(bench.InvalidDataError, match=r"^C1: has 5 columns; A has 6$"):
        dataclasses.replace(P, C1=P.C1[:, :5])
    with pytest.raises(bench.InvalidDataError, match=r"^A: contains NaN"):
        dataclasses.replace(P, A=np.full((6, 6), np.nan))
    with pytest.raises(bench.InvalidDataError, match=r"^dt: must be a positive"):
        dataclasses.replace(P, dt=0.0)
    with pytest.raises(bench.InvalidDataError, match=r"^inputs: needs 3 labels"):
        dataclasses.replace(P, inputs=("a", "b"))
    assert P.inputs == ("w0", "w1", "w2") and P.outputs == ("z0", "z1", "z2")
    assert not np.any(dataclasses.replace(P, D22=None).D22)


def test_ill_posed_loop_is_refused():
    P = dataclasses.replace(slicot_sb10dd_example(), D22=np.eye(2))
    K = bench.Controller(AK=np.zeros((0, 0)), BK=np.zeros((0, 2)), CK=np.zeros((2, 0)), DK=np.eye(2), dt=1.0)
    with pytest.raises(bench.InvalidControllerError, match="I - D22 DK is singular"):
        P.close(K)


def test_lmi_refuses_d22_directly():
    with pytest.raises(bench.InvalidDataError, match="D22"):
        lmi.min_gamma(slicot_sb10dd_example())
