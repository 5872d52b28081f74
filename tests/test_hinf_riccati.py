"""The Riccati route of H-infinity synthesis (`bench.toolkit.hinf_riccati`) and the bilinear map under it.

References: `scipy.signal.cont2discrete` (bilinear) and frequency responses for the map; slycot's
discrete-time ``sb10dd`` for the optimal level, run on a disk-automorphism image of each plant (the
bilinear map to continuous time and back with another ``w``: the same synthesis problem, with the poles
no longer crowded at ``z = 1``, and regular where the sampled plant is singular) and its controllers
closed on the original plant by `bench.toolkit.riccati_reference`; slycot's ``ab13dd`` for closed-loop
norms; the LMI route (`bench.toolkit.lmi`, an SDP: an independent algorithm) where Clarabel answers.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

import problems
from bench.kernel.controller import Controller
from bench.kernel.errors import CANNOT, SOLVER_FAILED, InvalidDataError, MethodError
from bench.kernel.generalized_plant import GeneralizedPlant
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import SchurForm, hinf_norm
from bench.kernel.stability import certify_stability
from bench.toolkit import bilinear, hinf_riccati
from bench.toolkit.generalized_plant import tradeoff_plant
from bench.toolkit.hinf import hinf_synthesis
from bench.toolkit.hinf_riccati import riccati_hinf
from problems.compleib import hinf_plant

slycot = pytest.importorskip("slycot")

from bench.toolkit.riccati_reference import sb10dd_achieves  # noqa: E402 - needs slycot


def _response(A, B, C, D, z):
    return C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D


def _random_stable(rng, n=5, m=2, p=3, radius=0.95):
    A = rng.standard_normal((n, n))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))


def test_bilinear_map_keeps_the_frequency_response_and_inverts():
    # Gc(j w tan(theta/2)) = Gd(e^(j theta)) at 30 points; round trip to 1e-10 (rounding of two inverses).
    rng = np.random.default_rng(0)
    A, B, C, D = _random_stable(rng)
    w = 37.0
    Ac, Bc, Cc, Dc = bilinear.to_continuous(A, B, C, D, w)
    for theta in np.linspace(0.05, 3.0, 30):
        gd = _response(A, B, C, D, np.exp(1j * theta))
        gc = _response(Ac, Bc, Cc, Dc, 1j * w * np.tan(theta / 2))
        assert np.max(np.abs(gd - gc)) <= 1e-10 * np.max(np.abs(gd))
    back = bilinear.to_discrete(Ac, Bc, Cc, Dc, w)
    for theta in np.linspace(0.05, 3.0, 30):
        z = np.exp(1j * theta)
        assert np.max(np.abs(_response(*back, z) - _response(A, B, C, D, z))) <= 1e-10 * np.max(np.abs(_response(A, B, C, D, z)))
    assert np.max(np.real(np.linalg.eigvals(Ac))) < 0  # stable to stable


def test_continuous_to_discrete_is_scipys_bilinear_transfer_function():
    # scipy's realisation differs (no sqrt(2w) split); the transfer functions agree to 1e-10.
    rng = np.random.default_rng(1)
    A, B, C, D = _random_stable(rng)
    Ac, Bc, Cc, Dc = bilinear.to_continuous(A, B, C, D, 5.0)
    ours = bilinear.to_discrete(Ac, Bc, Cc, Dc, 2.0 / 0.1)
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((Ac, Bc, Cc, Dc), 0.1, method="bilinear")
    for z in np.exp(1j * np.linspace(0.05, 3.0, 25)):
        ref = _response(Ad, Bd, Cd, Dd, z)
        assert np.max(np.abs(_response(*ours, z) - ref)) <= 1e-10 * np.max(np.abs(ref))


def test_bilinear_map_refuses_a_pole_at_minus_one():
    A = np.array([[-1.0]])
    with pytest.raises(InvalidDataError, match="z = -1"):
        bilinear.to_continuous(A, np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), 2.0)


def disk_image(P: GeneralizedPlant, w2: float) -> GeneralizedPlant:
    """``P`` under the disk automorphism ``z -> (bilinear w = 2/dt, then back with w2)``: the same set of
    achievable closed-loop norms, with the controller mapped by the same automorphism."""
    A, B, C, D, nc, nm = P.as_slycot()
    A2, B2, C2, D2 = bilinear.to_discrete(*bilinear.to_continuous(A, B, C, D, 2.0 / P.dt), w2)
    nw, nz = P.B1.shape[1], P.C1.shape[0]
    return GeneralizedPlant(A=A2, B1=B2[:, :nw], B2=B2[:, nw:], C1=C2[:nz], C2=C2[nz:], D11=D2[:nz, :nw],
                            D12=D2[:nz, nw:], D21=D2[nz:, :nw], D22=D2[nz:, nw:], dt=P.dt)


def regularised(P: GeneralizedPlant, eps: float) -> GeneralizedPlant:
    """``P`` with ``eps u`` appended to ``z`` and ``eps`` times new unit inputs entering ``y``: full-rank
    ``D12`` and ``D21`` (every closed-loop norm is at least that of ``P``)."""
    n, nw, nu, nz, ny = P.sizes
    return GeneralizedPlant(A=P.A, B1=np.hstack([P.B1, np.zeros((n, ny))]), B2=P.B2,
                            C1=np.vstack([P.C1, np.zeros((nu, n))]), C2=P.C2,
                            D11=np.block([[P.D11, np.zeros((nz, ny))], [np.zeros((nu, nw + ny))]]),
                            D12=np.vstack([P.D12, eps * np.eye(nu)]), D21=np.hstack([P.D21, eps * np.eye(ny)]),
                            D22=P.D22, dt=P.dt)


def sb10dd_optimum(P: GeneralizedPlant, hi: float, eps: float = 0.0, rtol: float = 1e-5) -> float:
    """The least level at which discrete ``sb10dd`` on the disk image (``w2 = 1``) of ``P`` (regularised by
    ``eps`` when > 0) gives a controller certified on that image (stable, exact norm <= level (1 + 1e-6)),
    by bisection to ``rtol``: an upper bound on ``P``'s optimum found by another Riccati solver."""
    image = disk_image(regularised(P, eps) if eps else P, 1.0)
    lo = 1e-9
    assert sb10dd_achieves(image, hi), "sb10dd gives no certified controller at the upper level"
    while hi / lo - 1.0 > rtol:
        mid = np.sqrt(lo * hi)
        hi, lo = (mid, lo) if sb10dd_achieves(image, mid) else (hi, mid)
    return hi


def _check_certified(P: GeneralizedPlant, K: Controller, norm: float) -> None:
    A, B, C, D = P.close(K)
    cert = certify_stability(SchurForm(A, P.dt))
    assert cert.verdict == "stable", cert
    h = hinf_norm(A, B, C, D, P.dt)
    assert norm == h.value
    # attained: the largest singular value at the reported frequency (so a lower bound on the true norm)
    peak = np.linalg.svd(_response(A, B, C, D, np.exp(1j * h.frequency * P.dt)), compute_uv=False)[0]
    assert peak == pytest.approx(norm, rel=1e-9)
    # slycot's ab13dd (tol 1e-10) may stop on a plateau below the peak: on boeing747-lateral's loop it
    # returns the value at w = 0, 1.2e-8 below the one at 1.13 rad/s. So: never above ours, at most 1e-7 below.
    gpeak, _ = slycot.ab13dd("D", "I", "N", "D", A.shape[0], B.shape[1], C.shape[0], A, np.eye(A.shape[0]),
                             B, C, D, 1e-10)
    assert float(gpeak) <= norm * (1 + 1e-9) and norm <= float(gpeak) * (1 + 1e-7)


# COMPleib's own H-infinity plants, sampled at the posed problems' Ts (AC4: 0.002, HE1: 0.05, AC7: 0.01,
# NN2, DIS1: 0.2, PSM: 0.02), with the regularisation the sb10dd reference needs (0: none; DIS1 and PSM
# have rank-deficient D12 or D21, and sb10dd gives no certified controller on them unregularised). AC4's
# poles lie within 2e-4 of z = 1; HE1 has D21 = 0. Measured, the Riccati route's norm against the
# reference: within 3e-4 either way (AC4 -9e-4: below sb10dd's own level). Bound: 0.5% either way (the
# reference is an upper bound on the optimum, not the optimum).
COMPLEIB_REFERENCE = {"AC4": 0.0, "HE1": 0.0, "AC7": 0.0, "NN2": 0.0, "DIS1": 1e-3, "PSM": 1e-3}


@pytest.mark.parametrize("name", COMPLEIB_REFERENCE)
def test_compleib_hinf_plant_within_half_a_percent_of_sb10dd(name):
    P = hinf_plant(name)
    res = riccati_hinf(P, "current")
    _check_certified(P, res.controller, res.verified_norm)
    ref = sb10dd_optimum(P, hi=2 * res.verified_norm, eps=COMPLEIB_REFERENCE[name])
    assert res.verified_norm == pytest.approx(ref, rel=5e-3)


@pytest.mark.parametrize("name", ["DIS1", "PSM"])
def test_singular_compleib_hinf_plant_within_half_a_percent_of_the_lmi(name):
    # Measured: 0.16% (DIS1) and 0.02% (PSM) below the LMI's certified norm (reconstructed at 1.002 gamma_opt).
    P = hinf_plant(name)
    res = riccati_hinf(P, "current")
    assert res.regularisation > 0  # D12 or D21 rank deficient
    sdp = hinf_synthesis(P, "current", solver="lmi")
    assert sdp.verified_norm * (1 - 5e-3) <= res.verified_norm <= sdp.verified_norm * (1 + 1e-4)


def test_ac4_beats_the_inaccurate_sdp_and_matches_the_verified_reference():
    # The LMI route's SDP ends optimal_inaccurate on AC4 and its controller verifies at 0.851; an independent
    # verified controller reaches 0.5727. auto keeps the better design and says what the other gave.
    res = hinf_synthesis(hinf_plant("AC4"), "current")
    assert res.route == "riccati" and res.verified_norm == pytest.approx(0.5727, rel=5e-3)
    assert set(res.routes) == {"riccati", "lmi"}
    assert "cross-check lmi:" in res.solver_status


@pytest.mark.parametrize("name,weight", [("doyle", 1.0), ("flexible", 0.1), ("boeing747-lateral", 1.0),
                                         ("spinning-satellite", 1.0), ("AC1", 0.3)])
@pytest.mark.parametrize("form", ["current", "delayed"])
def test_riccati_route_matches_the_lmi_route(name, weight, form):
    # Two independent algorithms on the benchmark's own weighted plants. Measured: the Riccati route is
    # 0.01-0.1% below the LMI's certified norm (the LMI reconstructs at 1.002 gamma_opt); bound: the LMI's
    # norm within [-0.5%, +0.01%] of the Riccati route's.
    p = problems.get(name)
    P = tradeoff_plant(p, weight, lqg_solution(p).cost)
    ric = hinf_synthesis(P, form, solver="riccati")
    sdp = hinf_synthesis(P, form, solver="lmi")
    assert ric.route == "riccati" and sdp.route == "lmi"
    assert sdp.verified_norm * (1 - 5e-3) <= ric.verified_norm <= sdp.verified_norm * (1 + 1e-4)
    assert ric.controller.is_delayed == (form == "delayed")
    _check_certified(P, ric.controller, ric.verified_norm)


def test_delayed_design_is_strictly_proper_and_no_better_than_current():
    p = problems.get("doyle")
    P = tradeoff_plant(p, 0.1, lqg_solution(p).cost)
    cur, dly = riccati_hinf(P, "current"), riccati_hinf(P, "delayed")
    assert dly.controller.is_delayed and not np.any(dly.controller.DK)
    assert dly.controller.order == P.A.shape[0] + 2 * P.C2.shape[0]
    assert dly.refused >= cur.refused * (1 - 1e-4)  # DK = 0 is a constraint: its optimum is no lower


def test_singular_plant_is_regularised_and_certified_on_the_unperturbed_plant():
    # D21 = 0 and D12 = 0: no rank condition holds, in discrete or continuous time. K = 0 gives norm 1 here,
    # and a controller reaching below is found only through the regularised rungs.
    P = GeneralizedPlant(A=[[1.2, 1.0], [0.0, 0.9]], B1=[[1.0], [0.0]], B2=[[0.0], [1.0]], C1=[[1.0, 0.0]],
                         C2=[[1.0, 0.0]], D11=[[0.0]], D12=[[0.0]], D21=[[0.0]], dt=0.1)
    res = riccati_hinf(P, "current")
    assert res.regularisation in hinf_riccati.REGULARISATION
    assert "regularised eps" in res.status
    _check_certified(P, res.controller, res.verified_norm)
    assert res.verified_norm == pytest.approx(hinf_norm(*P.close(res.controller), P.dt).value, rel=1e-12)


def test_d22_feedthrough_is_shifted_back():
    p = problems.get("doyle")
    P = tradeoff_plant(p, 1.0, lqg_solution(p).cost)
    P = GeneralizedPlant(**{**{k: getattr(P, k) for k in ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "dt")},
                            "D22": [[0.3]]})
    for form in ("current", "delayed"):
        res = riccati_hinf(P, form)
        _check_certified(P, res.controller, res.verified_norm)


def test_order_limit_and_unknown_form_are_clear_errors(monkeypatch):
    p = problems.get("doyle")
    P = tradeoff_plant(p, 1.0, lqg_solution(p).cost)
    with pytest.raises(InvalidDataError, match="form"):
        riccati_hinf(P, "late")
    monkeypatch.setattr(hinf_riccati, "MAX_ORDER", 1)
    with pytest.raises(MethodError, match="MAX_ORDER") as err:
        riccati_hinf(P, "current")
    assert err.value.verdict == CANNOT


def test_a_route_that_finds_nothing_is_a_solver_failure(monkeypatch):
    monkeypatch.setattr(hinf_riccati, "_controller", lambda *a, **k: "forced: not admissible")
    p = problems.get("doyle")
    P = tradeoff_plant(p, 1.0, lqg_solution(p).cost)
    with pytest.raises(MethodError, match="forced: not admissible") as err:
        riccati_hinf(P, "current")
    assert err.value.verdict == SOLVER_FAILED


@pytest.mark.slow
@pytest.mark.parametrize("name", ["CM3", "CM4", "ISS1"])
def test_large_compleib_hinf_plants(name):
    # Orders 120, 240 and 270: the LMI route's SDP would need about 110 GB and more, so auto runs the
    # Riccati route alone. Reference (CM3, CM4): sb10dd on the disk image regularised by 1e-3; measured, ours
    # 2.2e-4 (CM3) and 1.3e-4 (CM4) above it. On ISS1 sb10dd gives no certified controller at any level, so
    # the design is checked by its certificates alone.
    P = hinf_plant(name)
    res = hinf_synthesis(P, "current")
    assert res.route == "riccati" and "lmi" not in res.routes
    _check_certified(P, res.controller, res.verified_norm)
    if name != "ISS1":
        ref = sb10dd_optimum(P, hi=2 * res.verified_norm, eps=1e-3, rtol=1e-4)
        assert res.verified_norm == pytest.approx(ref, rel=5e-3)
