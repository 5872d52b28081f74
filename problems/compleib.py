"""The COMPleib plants posed as discrete-time LQG problems, by one rule for every plant.

Data: 37 continuous-time generalised plants of COMPleib (F. Leibfritz, "COMPleib: COnstraint
Matrix-optimization Problem library", Universität Trier, 2004), as shipped by controlgym 1.0.0 (MIT
licence, ``problems/data/compleib/LICENSE-controlgym``), each ``problems/data/compleib/NAME.mat``::

    dx/dt = A x + B1 w + B2 u,    z = C1 x + D11 w + D12 u,    y = C x + D21 w

with ``w`` a unit-intensity white noise. `pose` turns one into a `problems.Problem`:

Sample time
    ``omega`` is the largest modulus among the open-loop poles ``eig(A)`` and the poles of the
    continuous-time LQR loop ``eig(A - B2 Kc)`` (weights below); ``Ts`` is ``0.5 / omega`` rounded
    down to the 1-2-5 series. The fastest mode that matters then moves at most half a radian per
    sample (at least 12 samples per period or time constant, far from aliasing), and ``Ts`` is no
    smaller than it must be. The Kalman filter's poles are not counted: with a regularised sensor
    noise they are as fast as the regularisation makes them.
Plant
    Zero-order hold on ``[B2 B1]`` (`problems.problem.zoh`): ``u`` and ``w`` are held over each sample.
Noise
    ``w_k`` held over a sample with covariance ``W = I / Ts``: the piecewise-constant process whose
    low-frequency spectral density is that of the unit-intensity white noise, so the sampled process
    covariance ``Bw W Bw'`` equals the exact ``int_0^Ts e^(As) B1 B1' e^(A's) ds`` up to
    ``O(Ts^2)`` relative terms. The measurement shares ``w``: ``v_k = D21 w_k (+ v0_k)``, so
    ``V = (D21 D21' + eps_V I) / Ts`` and the cross covariance ``S = E[w v'] = D21' / Ts``.
    ``v0`` is an independent sensor noise of intensity ``eps_V``, present only when ``D21 D21'`` is
    singular (regularisation below).
Cost
    ``Q = C1'C1``, ``R = D12'D12 + eps_R I``, ``N = C1'D12`` per sample: the average of ``z_k'z_k``
    over samples, the discrete counterpart of the average ``z'z`` per unit time. ``D11`` is not part
    of the LQG problem (it is the H-infinity feedthrough; a continuous H2 cost is finite only with
    ``D11 = 0``).
Regularisation (the same for every plant, listed per plant in docs/problems.md)
    ``eps = EPS = 1e-2`` relative to the largest eigenvalue of the matrix it repairs (1 when that
    matrix is zero): ``R`` gets ``eps_R I`` when ``D12'D12`` is singular, ``V`` gets ``eps_V I``
    when ``D21 D21'`` is singular; when the discrete problem still has no stabilising Riccati
    solution (a unit-circle mode that the cross-term-free weight or noise misses,
    `problems.problem.Problem` says which), ``eps`` times the largest eigenvalue of ``Bw W Bw'``
    (of ``Q``) is added on every state as process noise (as state weight), once.

``problems.get("AC1").origin`` holds the continuous data (`ContinuousOrigin`, with ``C1``, ``D11``,
``D12``, ``D21``), ``.Ts`` the sample time and ``.origin.sampling`` the rule's numbers;
``posing("AC1")`` returns every choice as a `Posing`. Three plants cannot be posed at all and are
not registered (`NOT_POSED` says why): PAS (an uncontrollable mode at ``s = 0``), REA4 (an
uncontrollable unstable mode) and AC10 (an unstable mode that the measurement does not see,
numerically).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np
import scipy.io
import scipy.linalg
import scipy.sparse

from bench.kernel import blas_threads
from bench.kernel.errors import InvalidProblemError, UnknownNameError
from bench.kernel.generalized_plant import GeneralizedPlant
from bench.kernel.riccati import stabilising_dare
from problems.problem import ContinuousOrigin, Problem, ProblemSummary, zoh

#: The plants shipped, in COMPleib's order.
NAMES: tuple[str, ...] = (
    "AC1", "AC2", "AC4", "AC7", "AC8", "AC9", "AC10", "AC12", "AC14", "AC18", "BDT1", "BDT2", "CBM", "CDP",
    "CM1", "CM2", "CM3", "CM4", "CM5", "DIS1", "DIS5", "DLR2", "HE1", "HE3", "HE4", "HE5", "HE6", "HE7",
    "ISS1", "JE1", "JE2", "LAH", "NN2", "PAS", "PSM", "REA4", "UMV",
)
#: Plants that no regularisation of the weights or noises can pose, and why (measured on the data).
NOT_POSED: dict[str, str] = {
    "AC10": "its unstable mode 0.1015 +- 19.77j rad/s is numerically unobservable from y (PBH: smallest singular "
            "value of [A - lambda I; C] is 5.5e-4 against ||A|| = 1.6e7, relative 3.4e-11), so no estimator "
            "stabilises it and the LQG Riccati equations have no stabilising solution",
    "REA4": "its unstable mode 0.6065 rad/s is uncontrollable from u (the last state is an exogenous signal: row 8 "
            "of A is 0.6065 e8' and B2 has no entry there), so no controller stabilises the loop",
    "PAS": "its mode at s = 0 is uncontrollable from u (PBH: smallest singular value of [A, B2] is 5.7e-7 against "
           "||A|| = 3.9e5, relative 1.5e-12): no controller makes the loop asymptotically stable",
}
#: Relative size of every regularisation (module docstring).
EPS = 1e-2
#: Fastest mode that matters, in radians per sample (``Ts = STEP / omega`` before rounding down).
STEP = 0.5
#: The plants of order <= this are the ``compleib-small`` suite.
SMALL_ORDER = 20

_CITATION = ("F. Leibfritz, 'COMPleib: COnstraint Matrix-optimization Problem library - a collection of test "
             "examples for nonlinear semidefinite programs, control system design and related problems', "
             "Technical report, Universität Trier, 2004 (data version 1.1, 2005), as shipped by controlgym 1.0.0 "
             "(X. Zhang et al., L4DC 2024; MIT licence).")


@dataclass(frozen=True)
class ContinuousPlant:
    """A COMPleib generalised plant (``D22 = 0``), as stored.

    Attributes
    ----------
    name : str
        COMPleib name (``"AC1"``).
    controlgym_id : str
        The name controlgym gives it.
    A, B1, B2, C1, C, D11, D12, D21 : numpy.ndarray
        The matrices of the module docstring (``C`` is the measurement matrix, COMPleib's ``C``).
    """

    name: str
    controlgym_id: str
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray

    @property
    def n_states(self) -> int:
        """Plant order n."""
        return self.A.shape[0]


@dataclass(frozen=True)
class Posing:
    """Every choice `pose` made for one plant.

    Attributes
    ----------
    Ts : float
        Sample time (s).
    omega : float
        Fastest open-loop or LQR pole modulus (rad/s); ``Ts = 0.5 / omega`` rounded down.
    omega_from : str
        ``"open loop"`` or ``"LQR loop"``: which set ``omega`` came from.
    eps_R, eps_V, eps_W, eps_Q : float
        The regularisations added to ``R``, to the continuous sensor-noise intensity, to the state
        process noise and to ``Q`` (0 where none was needed).
    """

    Ts: float
    omega: float
    omega_from: str
    eps_R: float
    eps_V: float
    eps_W: float
    eps_Q: float

    def regularisations(self) -> str:
        """The regularisations in words (``"none"`` if there were none)."""
        parts = [f"{label} + {value:.3g} I" for label, value in
                 (("R = D12'D12", self.eps_R), ("V Ts = D21 D21'", self.eps_V),
                  ("Bw W Bw'", self.eps_W), ("Q", self.eps_Q)) if value]
        return "; ".join(parts) if parts else "none"


def load(name: str) -> ContinuousPlant:
    """The continuous-time plant ``name`` from the package data.

    Raises
    ------
    UnknownNameError
        For a name not in `NAMES`.
    """
    if name not in NAMES:
        raise UnknownNameError("COMPleib plant", name, NAMES)
    return _load(name)


@lru_cache(maxsize=None)
def _load(name: str) -> ContinuousPlant:
    path = resources.files("problems") / "data" / "compleib" / f"{name}.mat"
    with resources.as_file(path) as file:
        data = scipy.io.loadmat(str(file))

    def matrix(key: str) -> np.ndarray:
        value = data[key]
        out = value.toarray() if scipy.sparse.issparse(value) else np.asarray(value, dtype=float)
        out = np.array(out, dtype=float)
        out.setflags(write=False)
        return out

    return ContinuousPlant(name=name, controlgym_id=str(np.ravel(data["id"])[0]),
                           **{k: matrix(k) for k in ("A", "B1", "B2", "C1", "C", "D11", "D12", "D21")})


def hinf_plant(name: str, Ts: float | None = None) -> GeneralizedPlant:
    """COMPleib's own H-infinity plant ``name`` sampled by zero-order hold: the discrete generalised plant
    of ``(A, B1, B2, C1, C, D11, D12, D21)`` from the shipped file, ``D22 = 0``, with ``u`` and ``w`` held
    over each sample. ``Ts`` defaults to the posed problem's sample time (`pose`); plants in `NOT_POSED`
    need it given.

    Examples
    --------
    >>> P = hinf_plant("AC4")
    >>> P.sizes, P.dt
    ((4, 2, 1, 2, 2), 0.002)
    """
    plant = load(name)
    dt = pose(name).Ts if Ts is None else Ts
    Ad, B2d, B1d = zoh(plant.A, plant.B2, plant.B1, dt)
    return GeneralizedPlant(A=Ad, B1=B1d, B2=B2d, C1=plant.C1, C2=plant.C, D11=plant.D11, D12=plant.D12,
                            D21=plant.D21, dt=dt)


def _gram(M: np.ndarray) -> np.ndarray:
    """``M'M``, exactly symmetric."""
    G = M.T @ M
    return 0.5 * (G + G.T)


def _eps_of(M: np.ndarray) -> float:
    """``EPS`` times the largest eigenvalue of the PSD ``M`` (times 1 if ``M`` is zero)."""
    top = float(np.linalg.eigvalsh(M).max())
    return EPS * (top if top > 0 else 1.0)


def _regularised(M: np.ndarray) -> tuple[np.ndarray, float]:
    """``M`` unchanged if positive definite, else ``M + _eps_of(M) I``."""
    lam = np.linalg.eigvalsh(M)
    if lam.min() > 1e-9 * max(float(lam.max()), 1e-300):
        return M, 0.0
    eps = _eps_of(M)
    return M + eps * np.eye(M.shape[0]), eps


def _floor_125(x: float) -> float:
    """The largest number of the series 1, 2, 5, 10, 20, ... that is <= ``x``."""
    exponent = math.floor(math.log10(x))
    mantissa = x / 10.0 ** exponent
    digit = 5 if mantissa >= 5 else 2 if mantissa >= 2 else 1
    return float(f"{digit}e{exponent}")


def sample_time(plant: ContinuousPlant, Q: np.ndarray, R: np.ndarray) -> tuple[float, float, str]:
    """``(Ts, omega, omega_from)`` of the module docstring's rule for ``plant`` with weights ``Q``, ``R``
    and ``N = C1'D12`` (``numpy.linalg.LinAlgError`` if the continuous LQR Riccati equation has no
    stabilising solution)."""
    A, B2, C1, D12 = plant.A, plant.B2, plant.C1, plant.D12
    open_loop = float(np.max(np.abs(np.linalg.eigvals(A))))
    X = scipy.linalg.solve_continuous_are(A, B2, Q, R, s=C1.T @ D12)
    Kc = np.linalg.solve(R, B2.T @ X + D12.T @ C1)
    lqr = float(np.max(np.abs(np.linalg.eigvals(A - B2 @ Kc))))
    omega, source = (lqr, "LQR loop") if lqr > open_loop else (open_loop, "open loop")
    return _floor_125(STEP / omega), omega, source


def posing(name: str) -> Posing:
    """The choices `pose` makes for plant ``name`` (sample time, regularisations)."""
    return _pose(name)[1]


def pose(name: str) -> Problem:
    """The discrete-time LQG problem of COMPleib plant ``name`` (module docstring).

    Examples
    --------
    >>> p = pose("AC1")
    >>> p.n_states, p.n_inputs, p.n_outputs, p.Ts
    (5, 3, 3, 0.2)
    """
    return _pose(name)[0]


@lru_cache(maxsize=None)
def _pose(name: str) -> tuple[Problem, Posing]:
    # One BLAS thread: whether a Riccati equation is solvable can hinge on rounding (LAH's filter DARE
    # fails with one thread and not with two), and the posed problem must not depend on the thread count.
    with blas_threads.limited(1):
        return _pose_single_threaded(name)


def _pose_single_threaded(name: str) -> tuple[Problem, Posing]:
    plant = load(name)
    A, B1, B2, C1, C, D12, D21 = plant.A, plant.B1, plant.B2, plant.C1, plant.C, plant.D12, plant.D21
    n, q = plant.n_states, B1.shape[1]
    if name in NOT_POSED:
        raise InvalidProblemError("name", f"COMPleib {name} is not posed as an LQG problem: {NOT_POSED[name]}")
    R, eps_R = _regularised(_gram(D12))
    Vc, eps_V = _regularised(_gram(D21.T))
    Q, N = _gram(C1), C1.T @ D12
    eps_W = eps_Q = 0.0
    try:
        Ts, omega, omega_from = sample_time(plant, Q, R)
    except np.linalg.LinAlgError:  # Q - N R^-1 N' misses a mode on the imaginary axis: regularise Q
        eps_Q = _eps_of(Q)
        Q = Q + eps_Q * np.eye(n)
        Ts, omega, omega_from = sample_time(plant, Q, R)
    Ad, Bd, Bwd = zoh(A, B2, B1, Ts)
    W, V, S = np.eye(q) / Ts, Vc / Ts, D21.T / Ts
    origin = ContinuousOrigin(A=A, B=B2, Bw=B1, C=C, C1=C1, D11=plant.D11, D12=D12, D21=D21, method="zoh",
                              sampling=f"Ts = {STEP} / omega rounded down to 1-2-5, omega = {omega:.4g} rad/s "
                                       f"(fastest {omega_from} pole)",
                              note=f"COMPleib {name} (controlgym id {plant.controlgym_id!r}); "
                                   "w held over each sample with covariance I/Ts (problems.compleib).")
    Bw = Bwd
    for _ in range(3):
        try:
            problem = Problem(
                name=name, A=Ad, B=Bd, Bw=Bw, C=C, Q=Q, R=R, W=W, V=V, N=N, S=S, Ts=Ts,
                title=_title(plant),
                citation=_CITATION, origin=origin, reference={},
                notes="Posed by the rule of problems.compleib (the same for every COMPleib plant); "
                      f"regularisations: {Posing(Ts, omega, omega_from, eps_R, eps_V, eps_W, eps_Q).regularisations()}.")
            failing = _riccati_failure(problem)
        except InvalidProblemError as exc:
            failing = exc.field
        if failing is None:
            break
        if failing == "W" and not eps_W:
            # process noise on every state: Bw <- [Bw, I], W <- blockdiag(W, eps_W I)
            eps_W = _eps_of(Bw @ W @ Bw.T)
            Bw = np.hstack([Bwd, np.eye(n)])
            W = scipy.linalg.block_diag(np.eye(q) / Ts, eps_W * np.eye(n))
            S = np.vstack([D21.T / Ts, np.zeros((n, C.shape[0]))])
        elif failing == "Q" and not eps_Q:
            eps_Q = _eps_of(Q)
            Q = Q + eps_Q * np.eye(n)
        else:
            raise InvalidProblemError(failing, f"COMPleib {name}: the LQG Riccati equations have no stabilising "
                                               "solution after the regularisations of problems.compleib")
    return problem, Posing(Ts, omega, omega_from, eps_R, eps_V, eps_W, eps_Q)


def _riccati_failure(problem: Problem) -> str | None:
    """``"Q"`` if the control DARE fails (`bench.kernel.riccati`, as LQG solves it), ``"W"`` if the filter
    DARE fails, else None.

    The Problem's own checks are exact conditions with a tolerance; a mode within rounding of the
    unit circle can pass them and still make the symplectic pencil unsolvable in floating point.
    """
    A, B, C, Bw = problem.A, problem.B, problem.C, problem.Bw
    try:
        stabilising_dare(A, B, problem.Q, problem.R, problem.N)
    except (np.linalg.LinAlgError, ValueError):
        return "Q"
    Wx = Bw @ problem.W @ Bw.T
    try:
        stabilising_dare(A.T, C.T, 0.5 * (Wx + Wx.T), problem.V, Bw @ problem.S)
    except (np.linalg.LinAlgError, ValueError):
        return "W"
    return None


def small_names() -> tuple[str, ...]:
    """The plants of order <= `SMALL_ORDER` (the ``compleib-small`` suite), in COMPleib's order."""
    return tuple(name for name in NAMES if name not in NOT_POSED and load(name).n_states <= SMALL_ORDER)


def problem_factories() -> dict[str, Any]:
    """``{name: zero-argument builder}`` for the registry's lazily built entries."""
    return {name: (lambda name=name: pose(name)) for name in NAMES if name not in NOT_POSED}


def problem_summaries() -> dict[str, Any]:
    """``{name: zero-argument callable}`` giving the `ProblemSummary` of each posed plant from its data file,
    without posing it (``bench list``, the Gymnasium ids). Every plant is strictly proper: ``y = C x + D21 w``
    has no ``u`` term."""
    def summary(name: str) -> ProblemSummary:
        plant = load(name)
        return ProblemSummary(plant.n_states, plant.B2.shape[1], plant.C.shape[0], _title(plant), True)
    return {name: (lambda name=name: summary(name)) for name in NAMES if name not in NOT_POSED}


def _title(plant: ContinuousPlant) -> str:
    """The problem's title: ``"COMPleib AC1: order 5, 3 inputs, 3 outputs"``."""
    return (f"COMPleib {plant.name}: order {plant.n_states}, {_count(plant.B2.shape[1], 'input')}, "
            f"{_count(plant.C.shape[0], 'output')}")


def _count(k: int, noun: str) -> str:
    """``"1 input"``, ``"3 inputs"``."""
    return f"{k} {noun}" if k == 1 else f"{k} {noun}s"


__all__ = ["EPS", "NAMES", "NOT_POSED", "SMALL_ORDER", "ContinuousPlant", "Posing", "load", "pose", "posing",
           "problem_factories", "problem_summaries", "sample_time", "small_names"]
