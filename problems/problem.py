"""The `Problem` type: validated discrete-time LQG data with its provenance.

A problem is the plant ``x+ = A x + B u + Bw w``, ``y = C x + D u + v`` with white
Gaussian noises ``E[w w'] = W``, ``E[v v'] = V``, ``E[w v'] = S`` and the average cost
``lim 1/N E sum(x'Qx + 2 x'N u + u'Ru)`` (seed, Section II-A, with the cross terms ``N`` and ``S``
of a generalised plant; both are zero unless given). Validation lives here and
only here: every built-in and plugin problem passes through `Problem.__post_init__`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import scipy.linalg

from bench.kernel.errors import InvalidProblemError
from bench.kernel.lti import psd_factor
from bench.kernel.validation import (
    SAMPLE_TIME,
    as_matrix,
    check_definite,
    positive_number,
)

# A mode is "on or outside the unit circle" for the PBH tests when |lambda| >= 1 - _UNIT_TOL.
_UNIT_TOL = 1e-9


@dataclass(frozen=True)
class ContinuousOrigin:
    """The continuous-time model a discrete problem was sampled from.

    Attributes
    ----------
    A, B, Bw, C : numpy.ndarray
        Continuous-time matrices, ``xdot = A x + B u + Bw w``, ``y = C x``.
    method : str
        Discretisation used (``"zoh"``: zero-order hold on ``[B Bw]`` jointly).
    note : str
        Where the numbers come from and anything a reader should know.
    C1, D11, D12, D21 : numpy.ndarray, optional
        For a generalised plant (COMPleib): performance output ``z = C1 x + D11 w + D12 u`` and
        the noise feedthrough of the measurement ``y = C x + D21 w``; None otherwise.
    sampling : str
        Why the sample time is what it is (the rule and its numbers), when a rule chose it.
    """

    A: np.ndarray
    B: np.ndarray
    Bw: np.ndarray
    C: np.ndarray
    method: str = "zoh"
    note: str = ""
    C1: np.ndarray | None = None
    D11: np.ndarray | None = None
    D12: np.ndarray | None = None
    D21: np.ndarray | None = None
    sampling: str = ""


@dataclass(frozen=True)
class ProblemSummary:
    """What a problem is, told without posing it: the registry's ``SUMMARIES`` entries return one.

    Attributes
    ----------
    n_states, n_inputs, n_outputs : int
        Sizes of the posed problem.
    title : str
        Its one-line title.
    strictly_proper : bool
        Whether the posed plant has ``D = 0`` (what a Gymnasium step needs).
    """

    n_states: int
    n_inputs: int
    n_outputs: int
    title: str
    strictly_proper: bool


@dataclass(frozen=True, eq=False)
class Problem:
    """A validated discrete-time LQG problem.

    Parameters
    ----------
    name : str
        Registry name (lower case, e.g. ``"doyle"``).
    A, B, Bw, C : array_like
        Plant matrices of shapes (n, n), (n, m), (n, q), (p, n).
    Q, R, W, V : array_like
        State weight (n, n) PSD, input weight (m, m) PD, process-noise
        covariance (q, q) PSD, sensor-noise covariance (p, p) PD.
    Ts : float
        Sample time in seconds, > 0.
    D : array_like, optional
        Feedthrough (p, m); zero when omitted.
    N : array_like, optional
        Cross weight (n, m) of the stage cost ``x'Qx + 2 x'N u + u'Ru`` (python-control's ``N``
        of ``dlqr``); zero when omitted. ``[[Q, N], [N', R]]`` must be PSD.
    S : array_like, optional
        Cross covariance ``E[w v']`` (q, p) of process and sensor noise; zero when omitted.
        ``[[W, S], [S', V]]`` must be PSD.
    title : str
        One-line human description.
    citation : str
        Where the numbers come from.
    origin : ContinuousOrigin, optional
        The continuous-time model and discretisation, when there is one.
    reference : mapping
        Published reference values (``"J_lqg"``, ``"K"``, ``"L"``, ``"m_d"``, ...; ``"K"`` and ``"L"`` are the seed's names of the LQR gain ``F`` and the Kalman predictor gain ``H``),
        as printed in the cited source.
    notes : str
        Choices made here (noise and cost data) and why.
    settings : mapping
        Method settings this problem carries for itself (configuration, not model data): scope ->
        ``{parameter: value}``. Scope ``"*"`` applies to every method that declares the parameter
        (a policy form, a search box); a method's name scopes to that method alone (a step size),
        and every parameter named there must be one that method declares. The harness applies
        them before a cell runs, so no method looks a problem up by name: a method's declared
        defaults < these settings < suite values < ``--param NAME=V`` < ``--param PROBLEM:NAME=V``.
        Values must be JSON values (numbers, strings, booleans, lists or tuples of them).

    Raises
    ------
    InvalidProblemError
        Naming the field: wrong shape, NaN/inf, non-symmetric or indefinite
        weights, ``Ts <= 0``, ``(A, B)`` not stabilisable, ``(A, C)`` not
        detectable, or a unit-circle mode that makes the LQG Riccati equations
        lack a stabilising solution.

    Examples
    --------
    >>> import problems
    >>> p = problems.get("doyle")
    >>> p.n_states, p.n_inputs, p.n_outputs
    (2, 1, 1)
    """

    name: str
    A: Any
    B: Any
    Bw: Any
    C: Any
    Q: Any
    R: Any
    W: Any
    V: Any
    Ts: float
    D: Any = None
    N: Any = None
    S: Any = None
    title: str = ""
    citation: str = ""
    origin: ContinuousOrigin | None = None
    reference: Mapping[str, Any] = field(default_factory=dict)
    notes: str = ""
    settings: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        err = InvalidProblemError
        if not isinstance(self.name, str) or not self.name:
            raise err("name", "must be a non-empty string")
        object.__setattr__(self, "settings", _checked_settings(self.settings))
        A = as_matrix(self.A, "A", error=err)
        n = A.shape[0]
        if A.shape[1] != n:
            raise err("A", f"must be square, got shape {A.shape}")
        B = as_matrix(self.B, "B", rows=n, error=err)
        m = B.shape[1]
        Bw = as_matrix(self.Bw, "Bw", rows=n, error=err)
        C = as_matrix(self.C, "C", cols=n, error=err)
        p = C.shape[0]
        D = as_matrix(np.zeros((p, m)) if self.D is None else self.D, "D", rows=p, cols=m, error=err)
        Q = as_matrix(self.Q, "Q", rows=n, cols=n, error=err)
        R = as_matrix(self.R, "R", rows=m, cols=m, error=err)
        W = as_matrix(self.W, "W", rows=Bw.shape[1], cols=Bw.shape[1], error=err)
        V = as_matrix(self.V, "V", rows=p, cols=p, error=err)
        check_definite(Q, "Q", strict=False, error=err)
        check_definite(R, "R", strict=True, error=err)
        check_definite(W, "W", strict=False, error=err)
        check_definite(V, "V", strict=True, error=err)
        q = Bw.shape[1]
        N = as_matrix(np.zeros((n, m)) if self.N is None else self.N, "N", rows=n, cols=m, error=err)
        S = as_matrix(np.zeros((q, p)) if self.S is None else self.S, "S", rows=q, cols=p, error=err)
        if np.any(N):
            check_definite(np.block([[Q, N], [N.T, R]]), "N", strict=False, error=err,
                           what="the joint cost weight [[Q, N], [N', R]]")
        if np.any(S):
            check_definite(np.block([[W, S], [S.T, V]]), "S", strict=False, error=err,
                           what="the joint noise covariance [[W, S], [S', V]]")
        Ts = positive_number("Ts", self.Ts, SAMPLE_TIME, error=err)
        for name, value in dict(A=A, B=B, Bw=Bw, C=C, D=D, Q=Q, R=R, W=W, V=V, N=N, S=S, Ts=Ts).items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "reference", dict(self.reference))
        _check_lqg_solvable(A, B, C, Q, R, N, Bw @ W @ Bw.T, V, Bw @ S)

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        """Plant order n."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of control inputs m."""
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        """Number of measurements p."""
        return self.C.shape[0]

    @property
    def cost_weight(self) -> np.ndarray:
        """The joint stage-cost weight ``[[Q, N], [N', R]]`` on ``[x; u]``, (n + m, n + m)."""
        return np.block([[self.Q, self.N], [self.N.T, self.R]])

    @property
    def noise_covariance(self) -> np.ndarray:
        """The joint covariance ``[[W, S], [S', V]]`` of ``[w; v]``, (q + p, q + p)."""
        return np.block([[self.W, self.S], [self.S.T, self.V]])

    @property
    def is_siso(self) -> bool:
        """True for one input and one output."""
        return self.n_inputs == 1 and self.n_outputs == 1

    def fingerprint(self) -> bytes:
        """Bytes identifying the numbers of the problem (for caches keyed by problem data)."""
        parts = [self.A, self.B, self.Bw, self.C, self.D, self.Q, self.R, self.W, self.V, self.N, self.S]
        shapes = repr([x.shape for x in parts]).encode()
        return shapes + b"".join(np.ascontiguousarray(x).tobytes() for x in parts) + repr(self.Ts).encode()

    # ------------------------------------------------------------ conversions
    def plant(self) -> "control.StateSpace":  # noqa: F821 - python-control type
        """The plant from ``u`` to ``y`` as a discrete `control.StateSpace` (``dt = Ts``)."""
        import control

        return control.ss(self.A, self.B, self.C, self.D, self.Ts)

    @classmethod
    def from_continuous(
        cls,
        name: str,
        origin: ContinuousOrigin,
        Ts: float,
        *,
        Q: Any,
        R: Any,
        W: Any,
        V: Any,
        **metadata: Any,
    ) -> "Problem":
        """Sample a continuous-time plant with a zero-order hold on ``[B Bw]``.

        The noise ``w`` is treated like a held input, as the seed does for Doyle's
        example; ``W`` and ``V`` are the discrete-time covariances.
        """
        Ac = as_matrix(origin.A, "origin.A", error=InvalidProblemError)
        n = Ac.shape[0]
        Bc = as_matrix(origin.B, "origin.B", rows=n, error=InvalidProblemError)
        Bwc = as_matrix(origin.Bw, "origin.Bw", rows=n, error=InvalidProblemError)
        Cc = as_matrix(origin.C, "origin.C", cols=n, error=InvalidProblemError)
        Ad, Bd, Bwd = zoh(Ac, Bc, Bwc, Ts)
        return cls(name=name, A=Ad, B=Bd, Bw=Bwd, C=Cc, Q=Q, R=R, W=W, V=V, Ts=Ts,
                   origin=origin, **metadata)


#: The scope of a setting that applies to every method declaring the parameter.
ANY_METHOD = "*"


def _setting_value(value: Any, where: str) -> Any:
    """A JSON value (tuples for lists, so settings stay hashable-friendly and immutable)."""
    if isinstance(value, (bool, int, float, str)) or value is None:
        if isinstance(value, float) and not np.isfinite(value):
            raise InvalidProblemError(where, f"must be finite, got {value!r}")
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_setting_value(v.item() if isinstance(v, np.generic) else v, where) for v in value)
    if isinstance(value, np.generic):
        return _setting_value(value.item(), where)
    raise InvalidProblemError(where, f"must be a number, string, boolean or a list of them, got "
                                     f"{type(value).__name__}")


def _checked_settings(settings: Any) -> dict[str, dict[str, Any]]:
    """``settings`` validated: scope -> {parameter name: JSON value} (`Problem`'s ``settings``)."""
    if not isinstance(settings, Mapping):
        raise InvalidProblemError("settings", f"must be a mapping of scope to {{parameter: value}}, got "
                                              f"{type(settings).__name__}")
    out: dict[str, dict[str, Any]] = {}
    for scope, values in settings.items():
        if not isinstance(scope, str) or not scope:
            raise InvalidProblemError("settings", f"scope must be {ANY_METHOD!r} or a method name, got {scope!r}")
        if not isinstance(values, Mapping):
            raise InvalidProblemError(f"settings[{scope!r}]", f"must be a mapping of parameter to value, got "
                                                              f"{type(values).__name__}")
        out[scope] = {}
        for key, value in values.items():
            if not isinstance(key, str) or not key:
                raise InvalidProblemError(f"settings[{scope!r}]", f"parameter names must be strings, got {key!r}")
            out[scope][key] = _setting_value(value, f"settings[{scope!r}][{key!r}]")
    return out


def zoh(Ac: np.ndarray, Bc: np.ndarray, Bwc: np.ndarray, Ts: float) -> tuple[np.ndarray, ...]:
    """Zero-order-hold sampling of ``xdot = Ac x + Bc u + Bwc w`` (exact, via one matrix exponential).

    Returns ``(A, B, Bw)`` with ``A = exp(Ac Ts)`` and ``[B Bw] = int_0^Ts exp(Ac t) dt [Bc Bwc]``.
    """
    n, m, q = Ac.shape[0], Bc.shape[1], Bwc.shape[1]
    block = np.zeros((n + m + q, n + m + q))
    block[:n, :n] = Ac
    block[:n, n:n + m] = Bc
    block[:n, n + m:] = Bwc
    phi = scipy.linalg.expm(block * Ts)
    return phi[:n, :n], phi[:n, n:n + m], phi[:n, n + m:]


def _uncontrollable_unstable_mode(A: np.ndarray, B: np.ndarray, *, on_circle_only: bool) -> complex | None:
    """PBH test: an eigenvalue of A (|lambda| >= 1, or on the circle) that B cannot move, else None."""
    n = A.shape[0]
    scale = max(1.0, np.linalg.norm(A, 2), np.linalg.norm(B, 2) if B.size else 0.0)
    for lam in np.linalg.eigvals(A):
        mag = abs(lam)
        if on_circle_only and abs(mag - 1.0) > 1e-7:
            continue
        if not on_circle_only and mag < 1.0 - _UNIT_TOL:
            continue
        pencil = np.hstack([A - lam * np.eye(n), B])
        sv = np.linalg.svd(pencil, compute_uv=False)
        if sv[n - 1] <= 1e-9 * scale:
            return lam
    return None


def _check_lqg_solvable(A: np.ndarray, B: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray,
                        N: np.ndarray, Wx: np.ndarray, V: np.ndarray, Sx: np.ndarray) -> None:
    """Existence of the stabilising solutions of both LQG Riccati equations (``Wx = Bw W Bw'``,
    ``Sx = Bw S``): stabilisability, detectability, and no unit-circle mode of the cross-term-free
    forms ``(A - B R^-1 N', Q - N R^-1 N')`` and ``(A - Sx V^-1 C, Wx - Sx V^-1 Sx')`` that the
    weight does not see or the noise does not reach."""
    err = InvalidProblemError
    lam = _uncontrollable_unstable_mode(A, B, on_circle_only=False)
    if lam is not None:
        raise err("B", f"(A, B) is not stabilisable: mode {lam:.6g} of A cannot be moved by B")
    lam = _uncontrollable_unstable_mode(A.T, C.T, on_circle_only=False)
    if lam is not None:
        raise err("C", f"(A, C) is not detectable: mode {lam:.6g} of A is unobservable from C")
    NR = np.linalg.solve(R, N.T).T
    Ac, Qc = A - B @ NR.T, Q - NR @ N.T
    lam = _uncontrollable_unstable_mode(Ac.T, psd_factor(0.5 * (Qc + Qc.T)), on_circle_only=True)
    if lam is not None:
        raise err("Q", f"mode {lam:.6g} of A - B R^-1 N' on the unit circle is not penalised by Q - N R^-1 N'; "
                       "the LQR Riccati equation has no stabilising solution")
    SV = np.linalg.solve(V, Sx.T).T
    Af, Wf = A - SV @ C, Wx - SV @ Sx.T
    lam = _uncontrollable_unstable_mode(Af, psd_factor(0.5 * (Wf + Wf.T)), on_circle_only=True)
    if lam is not None:
        raise err("W", f"mode {lam:.6g} of A - Bw S V^-1 C on the unit circle is not excited by "
                       "Bw (W - S V^-1 S') Bw'; the Kalman filter Riccati equation has no stabilising solution")
