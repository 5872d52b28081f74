"""Discrete-time H-infinity synthesis by the Riccati route: bilinear map, slycot ``sb10fd``, gamma bisection.

For a generalised plant ``P`` (discrete, any order) `riccati_hinf` returns a full-order controller whose
closed-loop norm is certified on ``P`` itself. The steps:

1. **Loop shift.** ``D22`` is removed (`GeneralizedPlant.without_feedthrough`); the controller reads
   ``y - D22 u`` and is shifted back at the end (Safonov, Limebeer & Chiang, IJC 50(6), 1989).
2. **Form.** ``"current"`` leaves ``DK`` free (the standard problem). ``"delayed"`` (``DK = 0``) puts a
   one-sample measurement delay inside the plant (state ``y_(k-1)``): a controller with ``DK`` free for
   that plant, followed by the delay, is a strictly proper controller for ``P`` (`_with_delay`).
3. **Conditioning.** A diagonal similarity balances ``A`` (`scipy.linalg.matrix_balance`, exact powers
   of 2), then the bilinear map (`bench.toolkit.bilinear`, ``w = 2/dt``) gives a continuous plant with
   the same H-infinity norm for every controller. Sampled plants with ``Ts`` far below their time
   constants have poles within ``1e-4`` of ``z = 1``, where the discrete Riccati equations of
   ``sb10dd`` lose their accuracy (AC4, CM1: controllers that do not stabilise the loop, accepted by
   ``sb10dd``); in continuous time these are ordinary slow poles. The map also makes the delayed
   problem regular: its ``D21`` is ``0`` in discrete time and ``D21 - C2 (A + I)^-1 B1`` after the map.
4. **Regularisation.** ``sb10fd`` (Glover & Doyle, 'State-space formulae for all stabilizing controllers
   that satisfy an H-infinity norm bound', Systems & Control Letters 11, 1988) needs ``D12`` of full
   column rank and ``D21`` of full row rank. When either is rank deficient (relative singular value
   below `RANK_TOL`), or no level is accepted, the plant is regularised: ``eps u`` and ``eps x`` are
   appended to ``z``, ``eps`` times new unit inputs to ``y`` and to ``dx/dt``, with ``eps`` each of
   `REGULARISATION` relative to the norms of the blocks they extend. Every rung is certified on the
   **unperturbed** plant and the best is kept; the row reports the ``eps`` used.
5. **Bisection.** A level ``g`` is accepted when ``sb10fd`` returns a controller at ``g`` and the
   discrete loop it closes on ``P`` is stable; the bisection (geometric, to `RTOL`) finds the least
   accepted level, the edge. ``sb10fd``'s success alone is not proof, so a controller is built at
   `MARGINS` times the edge (at the edge itself the Riccati solutions blow up), the least margin first,
   and its exact norm on ``P`` (`bench.kernel.lti.hinf_norm`) decides: the first whose norm is within
   its level is the result. If even the best norm is far above its level, the edge was not trustworthy
   and the bisection is repeated with the certificate itself as the acceptance test.

The result's ``gamma`` is always a certified closed-loop norm, never the solver's word.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg

from bench.kernel.controller import Controller
from bench.kernel.errors import CANNOT, SOLVER_FAILED, InvalidControllerError, InvalidDataError, MethodError
from bench.kernel.generalized_plant import GeneralizedPlant
from bench.kernel.lti import hinf_norm
from bench.toolkit import bilinear

#: Relative accuracy of the bisection on the level (``hi / lo - 1``).
RTOL = 1e-5
#: Levels, relative to the bisection's edge, at which candidate controllers are built and certified.
MARGINS = (1.00003, 1.0003, 1.003, 1.03)
#: ``eps`` of the regularisation rungs, relative to the norms of the blocks they extend.
REGULARISATION = (1e-6, 1e-4, 1e-2)
#: ``D12`` (``D21``) counts as rank deficient when its least singular value is below this fraction
#: of the norm of ``[C1 D12]`` (``[B1; D21]``).
RANK_TOL = 1e-8
#: Levels tried before the bisection gives up: ``[LEVEL_RANGE[0], LEVEL_RANGE[1]]``.
LEVEL_RANGE = (1e-8, 1e12)
#: Largest plant order (after the delay) the route runs on: ``sb10fd`` works in about ``14 n^2`` doubles
#: and ``O(n^3)`` time per level (1.1 s at order 270 on the 2-core reference machine).
MAX_ORDER = 2000
#: A candidate whose norm exceeds its level by more than this factor marks the edge as untrustworthy.
_INCONSISTENT = 1.1


@dataclass(frozen=True)
class RiccatiHinf:
    """The Riccati route's design (`riccati_hinf`).

    Attributes
    ----------
    controller : Controller
        For ``P``'s measurement ``y`` (``D22`` included); order ``n`` (current) or ``n + 2 ny`` (delayed).
    verified_norm : float
        Exact ``||T_zw||_inf`` of ``P`` closed by ``controller`` (`bench.kernel.lti.hinf_norm`).
    edge : float
        The least level the bisection accepted (of the regularised plant when ``regularisation > 0``).
    refused : float
        The largest level it refused. For a regular problem (``regularisation == 0``) no controller
        reaches a norm below it, up to the Riccati solver's accuracy.
    level : float
        The level the returned controller was built at.
    regularisation : float
        The ``eps`` of the rung kept (0: the plant was regular).
    solves : int
        ``sb10fd`` calls, every rung counted.
    status : str
        One line: the rung, the edge, the level and the certificate.
    """

    controller: Controller
    verified_norm: float
    edge: float
    refused: float
    level: float
    regularisation: float
    solves: int
    status: str


@dataclass(frozen=True)
class _Continuous:
    """The continuous plant handed to ``sb10fd`` and the maps back to a controller for ``P``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray  # with D22 zeroed (sb10fd's controller then reads y - D22c u)
    D22: np.ndarray
    ncon: int
    nmeas: int


def order_limit_reason(n_states: int) -> str | None:
    """Why the Riccati route refuses a plant of ``n_states`` states (None when it runs)."""
    if n_states <= MAX_ORDER:
        return None
    return (f"plant order {n_states} > {MAX_ORDER}: the Riccati route needs O(n^2) memory and O(n^3) time per level "
            f"(bench.toolkit.hinf_riccati.MAX_ORDER)")


def riccati_hinf(plant: GeneralizedPlant, form: str = "current", *, rtol: float = RTOL) -> RiccatiHinf:
    """Full-order H-infinity controller for ``plant`` by the Riccati route (module docstring).

    Parameters
    ----------
    plant : GeneralizedPlant
        Any discrete-time generalised plant; ``D22 != 0`` allowed. (A, B2) stabilisable and
        (C2, A) detectable; rank conditions are met by regularisation where they fail.
    form : {"current", "delayed"}
        ``"delayed"`` fixes ``DK = 0`` (for ``y - D22 u``).
    rtol : float
        Relative accuracy of the bisection.

    Returns
    -------
    RiccatiHinf

    Raises
    ------
    InvalidDataError
        If ``form`` is unknown.
    MethodError
        With ``verdict`` ``"cannot"`` above `MAX_ORDER` or for a plant pole at ``z = -1``; with
        ``"solver failed"`` when no rung gives a controller that stabilises ``plant`` (the levels
        tried and ``sb10fd``'s last message).
    """
    if form not in ("current", "delayed"):
        raise InvalidDataError("form", f"must be 'current' or 'delayed', got {form!r}")
    shifted = plant.without_feedthrough()
    design = _with_delay(shifted) if form == "delayed" else shifted
    reason = order_limit_reason(design.A.shape[0])
    if reason:
        raise MethodError(f"Riccati route: {reason}", verdict=CANNOT)
    _, (scale, _) = scipy.linalg.matrix_balance(design.A, permute=False, separate=True)
    design = design.transformed(np.diag(scale))
    w = 2.0 / plant.dt
    try:
        base = _continuous(design, w)
    except InvalidDataError as exc:
        raise MethodError(f"Riccati route: {exc.reason} (the LMI route, solver='lmi', applies)", verdict=CANNOT) from exc

    def finish(K: Controller) -> Controller:
        return (_undelay(K, shifted.C2.shape[0]) if form == "delayed" else K).reading_measurement_with_feedthrough(
            plant.D22)

    rungs = (0.0,) + REGULARISATION if _regular(base) else REGULARISATION
    best, solves, notes = None, 0, []
    for eps in rungs:
        cont = base if eps == 0.0 else _regularised(base, eps)
        result, used = _bisect(plant, cont, w, finish, rtol)
        solves += used
        if isinstance(result, str):
            notes.append(f"eps {eps:g}: {result}")
            continue
        result = dataclasses.replace(result, regularisation=eps)
        if best is None or result.verified_norm < best.verified_norm:
            best = result
        if eps == 0.0:
            break  # a regular plant needs no rung
    if best is None:
        raise MethodError(f"Riccati route: no controller stabilising the plant ({'; '.join(notes)})",
                          verdict=SOLVER_FAILED)
    rung = "regular" if best.regularisation == 0.0 else f"regularised eps {best.regularisation:g}"
    status = (f"riccati ({rung}): edge {best.edge:.6g}, refused {best.refused:.6g}, built at {best.level:.6g}, "
              f"{solves} sb10fd solves, verified")
    return dataclasses.replace(best, solves=solves, status=status)


def _with_delay(P: GeneralizedPlant) -> GeneralizedPlant:
    """``P`` (``D22 = 0``) whose controller reads ``y_(k-1)``: state ``[x; y_(k-1)]``, ``D21 = 0``."""
    n, nw, nu, nz, ny = P.sizes
    return GeneralizedPlant(
        A=np.block([[P.A, np.zeros((n, ny))], [P.C2, np.zeros((ny, ny))]]),
        B1=np.vstack([P.B1, P.D21]), B2=np.vstack([P.B2, np.zeros((ny, nu))]),
        C1=np.hstack([P.C1, np.zeros((nz, ny))]), C2=np.hstack([np.zeros((ny, n)), np.eye(ny)]),
        D11=P.D11, D12=P.D12, D21=np.zeros((ny, nw)), dt=P.dt)


def _undelay(K: Controller, ny: int) -> Controller:
    """The controller for ``y`` that is ``K`` reading ``y_(k-1)``: ``DK = 0``, order ``K.order + ny``."""
    nk = K.order
    return Controller(AK=np.block([[K.AK, K.BK], [np.zeros((ny, nk + ny))]]),
                      BK=np.vstack([np.zeros((nk, ny)), np.eye(ny)]), CK=np.hstack([K.CK, K.DK]),
                      DK=np.zeros_like(K.DK), dt=K.dt)


def _continuous(P: GeneralizedPlant, w: float) -> _Continuous:
    A, B, C, D, ncon, nmeas = P.as_slycot()
    Ac, Bc, Cc, Dc = bilinear.to_continuous(A, B, C, D, w)
    D22 = Dc[-nmeas:, -ncon:].copy()
    Dc[-nmeas:, -ncon:] = 0.0
    return _Continuous(Ac, Bc, Cc, Dc, D22, ncon, nmeas)


def _blocks(c: _Continuous) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``[C1 D12]``, ``D12``, ``[B1; D21]``, ``D21`` of the continuous plant."""
    nz, nw = c.C.shape[0] - c.nmeas, c.B.shape[1] - c.ncon
    return (np.hstack([c.C[:nz], c.D[:nz, nw:]]), c.D[:nz, nw:], np.vstack([c.B[:, :nw], c.D[nz:, :nw]]),
            c.D[nz:, :nw])


def _regular(c: _Continuous) -> bool:
    """``D12`` of full column rank and ``D21`` of full row rank (relative to `RANK_TOL`)."""
    row_z, D12, col_w, D21 = _blocks(c)

    def full(M: np.ndarray, scale: float, rank: int) -> bool:
        s = np.linalg.svd(M, compute_uv=False)
        return s.size >= rank and (rank == 0 or s[rank - 1] > RANK_TOL * max(scale, 1e-300))

    return (full(D12, np.linalg.norm(row_z, 2), D12.shape[1])
            and full(D21, np.linalg.norm(col_w, 2), D21.shape[0]))


def _regularised(c: _Continuous, eps: float) -> _Continuous:
    """``c`` with ``[eps_z u; eps_z x]`` appended to ``z`` and ``eps_w`` times new unit inputs entering
    ``y`` and ``dx/dt`` (``eps_z = eps ||[C1 D12]||``, ``eps_w = eps ||[B1; D21]||``)."""
    n = c.A.shape[0]
    nz, nw, nu, ny = c.C.shape[0] - c.nmeas, c.B.shape[1] - c.ncon, c.ncon, c.nmeas
    row_z, _, col_w, _ = _blocks(c)
    ez = eps * max(np.linalg.norm(row_z, 2), 1.0)
    ew = eps * max(np.linalg.norm(col_w, 2), 1.0)
    B1, B2, C1, C2 = c.B[:, :nw], c.B[:, nw:], c.C[:nz], c.C[nz:]
    D11, D12, D21 = c.D[:nz, :nw], c.D[:nz, nw:], c.D[nz:, :nw]
    B1r = np.hstack([B1, np.zeros((n, ny)), ew * np.eye(n)])
    D21r = np.hstack([D21, ew * np.eye(ny), np.zeros((ny, n))])
    C1r = np.vstack([C1, np.zeros((nu, n)), ez * np.eye(n)])
    D12r = np.vstack([D12, ez * np.eye(nu), np.zeros((n, nu))])
    D11r = np.zeros((nz + nu + n, nw + ny + n))
    D11r[:nz, :nw] = D11
    B = np.hstack([B1r, B2])
    C = np.vstack([C1r, C2])
    D = np.block([[D11r, D12r], [D21r, np.zeros((ny, nu))]])
    return _Continuous(c.A, B, C, D, c.D22, c.ncon, c.nmeas)


def _controller(c: _Continuous, gamma: float, w: float, dt: float) -> Controller | str:
    """``sb10fd``'s controller at ``gamma``, mapped back to discrete time (reading ``y`` of the design
    plant, ``D22`` of the continuous plant shifted in), or ``sb10fd``'s message."""
    import slycot

    n, m, p = c.A.shape[0], c.B.shape[1], c.C.shape[0]
    try:
        AK, BK, CK, DK, _ = slycot.sb10fd(n, m, p, c.ncon, c.nmeas, gamma, c.A, c.B, c.C, c.D)
    except Exception as exc:  # noqa: BLE001 - slycot raises several types for "no controller at this level"
        return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    try:
        # The loop shift is algebra on (AK, BK, CK, DK) alone, the same in either time domain; dt is a label.
        Kc = Controller(AK=AK, BK=BK, CK=CK, DK=DK, dt=dt).reading_measurement_with_feedthrough(c.D22)
        return Controller(*bilinear.to_discrete(Kc.AK, Kc.BK, Kc.CK, Kc.DK, w), dt=dt)
    except InvalidDataError as exc:
        return str(exc)


def _bisect(plant: GeneralizedPlant, c: _Continuous, w: float, finish: Callable[[Controller], Controller],
            rtol: float) -> tuple[RiccatiHinf | str, int]:
    """The least certified design on one rung, or why there is none; and the ``sb10fd`` calls made."""
    calls = 0
    last = ""

    def candidate(g: float) -> Controller | None:
        nonlocal calls, last
        calls += 1
        K = _controller(c, g, w, plant.dt)
        if isinstance(K, str):
            last = K
            return None
        try:
            K = finish(K)
            Acl = plant.close(K)[0]
        except InvalidControllerError as exc:
            last = str(exc)
            return None
        if not np.all(np.isfinite(Acl)) or np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
            last = "the loop it closes is unstable"
            return None
        return K

    def certified(g: float) -> tuple[Controller, float] | None:
        K = candidate(g)
        if K is None:
            return None
        norm = hinf_norm(*plant.close(K), plant.dt).value
        return (K, norm) if norm <= g * (1.0 + 1e-6) else None

    edge = _edge(lambda g: candidate(g) is not None, rtol)
    if edge is None:
        return f"no level in [{LEVEL_RANGE[0]:g}, {LEVEL_RANGE[1]:g}] accepted (last: {last})", calls
    lo, hi = edge
    best = _best_candidate(plant, candidate, hi)
    if best is None or best[1] > _INCONSISTENT * best[2]:
        # the stable-loop test accepted levels its controllers do not meet: bisect on the certificate
        edge = _edge(lambda g: certified(g) is not None, rtol, start=hi)
        if edge is None:
            return f"no level certified on the plant (last: {last})", calls
        lo, hi = edge
        best = _best_candidate(plant, candidate, hi)
        if best is None:
            K, norm = certified(hi)  # accepted by the bisection just now
            best = (K, norm, hi)
    K, norm, level = best
    return RiccatiHinf(controller=K, verified_norm=norm, edge=hi, refused=lo, level=level, regularisation=0.0,
                       solves=calls, status=""), calls


def _best_candidate(plant: GeneralizedPlant, candidate: Callable[[float], Controller | None],
                    edge: float) -> tuple[Controller, float, float] | None:
    """``(controller, exact norm, level)``: the first controller built at `MARGINS` times ``edge`` whose exact
    norm is within its level (the least norm found if none is)."""
    best = None
    for margin in MARGINS:
        K = candidate(edge * margin)
        if K is None:
            continue
        norm = hinf_norm(*plant.close(K), plant.dt).value
        if best is None or norm < best[1]:
            best = (K, norm, edge * margin)
        if norm <= edge * margin * (1.0 + 1e-6):
            break
    return best


def _edge(accepts: Callable[[float], bool], rtol: float, start: float = 1.0) -> tuple[float, float] | None:
    """``(lo, hi)``: the largest refused and least accepted level, ``hi / lo - 1 <= rtol``, by decades
    from ``start`` and then geometric bisection; None if no level in `LEVEL_RANGE` is accepted."""
    g_min, g_max = LEVEL_RANGE
    g = start
    if accepts(g):
        hi = g
        while True:
            g /= 10.0
            if g < g_min:
                return 0.0, hi
            if not accepts(g):
                lo = g
                break
            hi = g
    else:
        lo = g
        while True:
            g *= 10.0
            if g > g_max:
                return None
            if accepts(g):
                hi = g
                break
            lo = g
    while hi / lo - 1.0 > rtol:
        mid = math.sqrt(hi * lo)
        if accepts(mid):
            hi = mid
        else:
            lo = mid
    return lo, hi
