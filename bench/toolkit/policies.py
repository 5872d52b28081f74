"""Policy parametrisations ``theta -> (AK, BK, CK)`` for policy search (seed Section III-B and IV).

Every parametrisation here is *affine* in ``theta``: each entry of ``AK``, ``BK``, ``CK`` is a
constant plus a linear combination of the ``theta_i``. That one representation evaluates on a
single numpy vector, on a batch ``(N, n_theta)`` of vectors, and on casadi symbols (``SX``/``MX``),
so the same object feeds the exact reward oracle (automatic differentiation), rollout-based
searches and the final `Controller`. The feedthrough is zero: the seed's delayed form.

Built-in forms (`make`):

``companion``  (SISO, any order ``k``; the seed's Doyle form, Eq. (lqgcanon), for ``k = 2``)
    ``AK`` has ones on the sub-diagonal and last column ``theta_1..theta_k``, ``BK = e_1``,
    ``CK = [theta_{k+1} .. theta_{2k}]``.
``controllable``  (SISO, any order ``k``; the seed's flexible-system form (Section IV) for ``k = 3``)
    ``AK`` has ones on the super-diagonal and last row ``theta_1..theta_k``, ``BK = e_k``,
    ``CK = [theta_{k+1} .. theta_{2k}]``.
``block-companion``  (MIMO, ``p`` outputs, ``m`` inputs, ``q`` blocks, order ``k = q p``)
    The block version of ``companion``: ``AK`` has ``p x p`` identity blocks on the block
    sub-diagonal and a free last block column ``[T_1; ..; T_q]``, ``BK = [I_p; 0; ..; 0]``
    (the normalisation that removes most of the similarity freedom), ``CK`` free (``m x k``).
    ``theta`` lists ``T_1..T_q`` (row-major) and then ``CK`` (row-major); ``n_theta = q p^2 + m q p``.
    For ``p = m = 1`` it is exactly ``companion``.
``full``  (any sizes, any order ``k``)
    ``AK`` (k x k), ``BK`` (k x p) and ``CK`` (m x k) all free, zero at ``theta = 0``; ``theta`` lists
    ``vec AK``, ``vec BK``, ``vec CK``, each row-major; ``n_theta = k^2 + k p + m k``. Redundant (every
    similarity transform of a policy is another ``theta`` of the same transfer function), but it fits
    any order and any number of outputs.

Both SISO forms realise every strictly proper transfer function of McMillan degree ``<= k``
(``k`` denominator and ``k`` numerator coefficients), so ``2k`` parameters are not redundant.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError, UnknownNameError
from bench.toolkit.method import order_limit

# (matrix index 0/1/2 = AK/BK/CK, row, column, theta index, coefficient)
_Term = tuple[int, int, int, int, float]

KINDS = ("companion", "controllable", "block-companion", "full")


@dataclass(frozen=True, eq=False)
class Parametrisation:
    """An affine policy parametrisation ``theta -> (AK(theta), BK(theta), CK(theta))``.

    Parameters
    ----------
    name : str
        Short id, e.g. ``"companion-2"``.
    order : int
        Controller order ``k``.
    n_inputs, n_outputs : int
        Plant inputs ``m`` (rows of ``CK``) and measurements ``p`` (columns of ``BK``).
    offsets : tuple of numpy.ndarray
        Constant parts of ``AK`` (k, k), ``BK`` (k, p), ``CK`` (m, k).
    terms : tuple
        ``(matrix, row, col, theta_index, coefficient)`` entries of the linear part.
    n_theta : int
        Length of ``theta``.
    labels : tuple of str
        One label per ``theta`` entry (which matrix entry it is).

    Examples
    --------
    >>> from bench.toolkit.policies import make
    >>> par = make("companion", order=2)
    >>> AK, BK, CK = par.matrices([-0.1095, -0.0491, -21.02, 23.21])
    >>> AK.tolist(), BK.ravel().tolist(), CK.tolist()
    ([[0.0, -0.1095], [1.0, -0.0491]], [1.0, 0.0], [[-21.02, 23.21]])
    """

    name: str
    order: int
    n_inputs: int
    n_outputs: int
    offsets: tuple[np.ndarray, np.ndarray, np.ndarray]
    terms: tuple[_Term, ...]
    n_theta: int
    labels: tuple[str, ...] = field(default=())

    @property
    def sizes(self) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
        """Shapes of ``(AK, BK, CK)``."""
        return tuple(o.shape for o in self.offsets)  # type: ignore[return-value]

    # ------------------------------------------------------------- numpy
    def check(self, theta: Any, field_name: str = "theta") -> np.ndarray:
        """``theta`` as a float array whose last axis has length ``n_theta`` (else `InvalidDataError`)."""
        arr = np.asarray(theta, dtype=float)
        if arr.ndim == 0 or arr.shape[-1] != self.n_theta:
            raise InvalidDataError(field_name, f"{self.name} needs {self.n_theta} parameters per policy, "
                                               f"got shape {arr.shape}")
        return arr

    def matrices_batch(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(AK, BK, CK)`` stacked for a batch ``theta`` of shape (N, n_theta)."""
        theta = self.check(theta)
        if theta.ndim != 2:
            raise InvalidDataError("theta", f"a batch must have shape (N, {self.n_theta}), got {theta.shape}")
        N = theta.shape[0]
        mats = [np.broadcast_to(o, (N,) + o.shape).copy() for o in self.offsets]
        for mat, r, c, i, coef in self.terms:
            mats[mat][:, r, c] += coef * theta[:, i]
        return mats[0], mats[1], mats[2]

    def matrices(self, theta: Any) -> tuple[Any, Any, Any]:
        """``(AK, BK, CK)`` for one ``theta``: numpy arrays, or casadi matrices for a casadi symbol."""
        if _is_casadi(theta):
            import casadi as ca

            if theta.numel() != self.n_theta:
                raise InvalidDataError("theta", f"{self.name} needs {self.n_theta} parameters, got {theta.numel()}")
            cls = type(theta)
            mats = [cls(ca.DM(o)) for o in self.offsets]
            for mat, r, c, i, coef in self.terms:
                mats[mat][r, c] = mats[mat][r, c] + coef * theta[i]
            return mats[0], mats[1], mats[2]
        AK, BK, CK = self.matrices_batch(self.check(theta).reshape(1, -1))
        return AK[0], BK[0], CK[0]

    def controller(self, theta: Any, dt: float) -> Controller:
        """The `Controller` ``z+ = AK z + BK y``, ``u = CK z`` for one ``theta`` (numpy)."""
        theta = self.check(theta)
        if theta.ndim != 1:
            raise InvalidDataError("theta", f"one policy needs shape ({self.n_theta},), got {theta.shape}")
        AK, BK, CK = self.matrices(theta)
        return Controller(AK=AK, BK=BK, CK=CK, dt=dt)

    @property
    def key(self) -> tuple[Any, ...]:
        """Hashable identity of the map ``theta -> (AK, BK, CK)`` (equal forms share compiled oracles)."""
        return (self.name, self.order, self.n_inputs, self.n_outputs, self.terms,
                tuple(o.tobytes() for o in self.offsets))

    def to_dict(self) -> dict[str, Any]:
        """Enough to rebuild with `make`: kind, order, sizes."""
        kind = self.name.rsplit("-", 1)[0]
        return {"kind": kind, "order": self.order, "n_inputs": self.n_inputs, "n_outputs": self.n_outputs,
                "n_theta": self.n_theta}

    def __repr__(self) -> str:
        return (f"Parametrisation({self.name!r}, order={self.order}, inputs={self.n_inputs}, "
                f"outputs={self.n_outputs}, n_theta={self.n_theta})")


def _is_casadi(x: Any) -> bool:
    return type(x).__module__.startswith("casadi")


def _build(name: str, k: int, m: int, p: int, a0: np.ndarray, b0: np.ndarray, c0: np.ndarray,
           terms: list[_Term]) -> Parametrisation:
    offsets = tuple(np.asarray(o, dtype=float) for o in (a0, b0, c0))
    for o in offsets:
        o.setflags(write=False)
    labels = [""] * (max(t[3] for t in terms) + 1)
    for mat, r, c, i, _ in terms:
        labels[i] = f"{('AK', 'BK', 'CK')[mat]}[{r},{c}]"
    return Parametrisation(name=name, order=k, n_inputs=m, n_outputs=p, offsets=offsets,  # type: ignore[arg-type]
                           terms=tuple(terms), n_theta=len(labels), labels=tuple(labels))


def companion(order: int) -> Parametrisation:
    """SISO companion form of order ``k`` (the seed's Doyle form for ``k = 2``; see module docstring)."""
    k = _check_order(order)
    a0 = np.zeros((k, k))
    a0[np.arange(1, k), np.arange(k - 1)] = 1.0
    b0 = np.zeros((k, 1))
    b0[0, 0] = 1.0
    terms = [(0, r, k - 1, r, 1.0) for r in range(k)] + [(2, 0, c, k + c, 1.0) for c in range(k)]
    return _build(f"companion-{k}", k, 1, 1, a0, b0, np.zeros((1, k)), terms)


def controllable(order: int) -> Parametrisation:
    """SISO controllable canonical form of order ``k`` (the seed's flexible-system form for ``k = 3``)."""
    k = _check_order(order)
    a0 = np.zeros((k, k))
    a0[np.arange(k - 1), np.arange(1, k)] = 1.0
    b0 = np.zeros((k, 1))
    b0[k - 1, 0] = 1.0
    terms = [(0, k - 1, c, c, 1.0) for c in range(k)] + [(2, 0, c, k + c, 1.0) for c in range(k)]
    return _build(f"controllable-{k}", k, 1, 1, a0, b0, np.zeros((1, k)), terms)


def block_companion(blocks: int, n_inputs: int, n_outputs: int) -> Parametrisation:
    """MIMO block-companion form with ``blocks`` blocks of size ``n_outputs`` (order ``blocks * n_outputs``)."""
    q = _check_order(blocks)
    m, p = int(n_inputs), int(n_outputs)
    if m < 1 or p < 1:
        raise InvalidDataError("n_inputs/n_outputs", f"must be >= 1, got {n_inputs}, {n_outputs}")
    k = q * p
    a0 = np.zeros((k, k))
    for j in range(1, q):
        a0[j * p:(j + 1) * p, (j - 1) * p:j * p] = np.eye(p)
    b0 = np.zeros((k, p))
    b0[:p, :p] = np.eye(p)
    terms: list[_Term] = []
    idx = 0
    for r in range(k):                      # last block column [T_1; ..; T_q], row-major
        for c in range(k - p, k):
            terms.append((0, r, c, idx, 1.0))
            idx += 1
    for r in range(m):                      # CK, row-major
        for c in range(k):
            terms.append((2, r, c, idx, 1.0))
            idx += 1
    return _build(f"block-companion-{k}", k, m, p, a0, b0, np.zeros((m, k)), terms)


def full(order: int, n_inputs: int, n_outputs: int) -> Parametrisation:
    """Every entry of ``AK`` (k x k), ``BK`` (k x p), ``CK`` (m x k) free, all zero at ``theta = 0``."""
    k = _check_order(order)
    m, p = int(n_inputs), int(n_outputs)
    if m < 1 or p < 1:
        raise InvalidDataError("n_inputs/n_outputs", f"must be >= 1, got {n_inputs}, {n_outputs}")
    terms: list[_Term] = []
    for mat, (rows, cols) in enumerate(((k, k), (k, p), (m, k))):
        for r in range(rows):
            for c in range(cols):
                terms.append((mat, r, c, len(terms), 1.0))
    return _build(f"full-{k}", k, m, p, np.zeros((k, k)), np.zeros((k, p)), np.zeros((m, k)), terms)


def make(kind: str, order: int, n_inputs: int = 1, n_outputs: int = 1) -> Parametrisation:
    """Build a parametrisation by name.

    Parameters
    ----------
    kind : {"companion", "controllable", "block-companion", "full"}
        The form (module docstring).
    order : int
        Controller order ``k``. For ``block-companion`` it must be a multiple of ``n_outputs``.
    n_inputs, n_outputs : int
        Plant input and measurement counts; the SISO forms need both equal to 1.

    Raises
    ------
    UnknownNameError
        For an unknown ``kind``.
    InvalidDataError
        For an order that does not fit the form or sizes a SISO form cannot serve.
    """
    order = _check_order(order)
    if kind == "block-companion":
        if order % int(n_outputs):
            raise InvalidDataError("order", f"block-companion needs a multiple of n_outputs = {n_outputs}, got {order}")
        return block_companion(order // int(n_outputs), n_inputs, n_outputs)
    if kind == "full":
        return full(order, n_inputs, n_outputs)
    if kind not in KINDS:
        raise UnknownNameError("parametrisation", kind, KINDS)
    if (n_inputs, n_outputs) != (1, 1):
        raise InvalidDataError("parametrisation", f"{kind} is single-input single-output; the problem has "
                                                  f"{n_inputs} inputs and {n_outputs} outputs (use block-companion)")
    return companion(order) if kind == "companion" else controllable(order)


def _check_order(order: Any) -> int:
    try:
        k = int(order)
    except (TypeError, ValueError):
        raise InvalidDataError("order", f"must be a positive integer, got {order!r}") from None
    if k != order or k < 1:
        raise InvalidDataError("order", f"must be a positive integer, got {order!r}")
    return k


# ------------------------------------------------------------- search configuration
#: Plants up to this order get a full-order policy by default (`default_order`); larger ones a low order.
FULL_ORDER_MAX = 10
#: The default policy order for plants above `FULL_ORDER_MAX` states.
LOW_ORDER = 4


def default_order(n_states: int) -> int:
    """The default policy order (what ``order=0`` means): full order ``n`` for plants of at most
    `FULL_ORDER_MAX` (10) states, where the optimal LQG controller has that order, and `LOW_ORDER` (4)
    above, where a full-order search is too costly (closed loops of ``n + 4`` states).

    Examples
    --------
    >>> default_order(2), default_order(10), default_order(48)
    (2, 10, 4)
    """
    n = int(n_states)
    if n < 1:
        raise InvalidDataError("n_states", f"must be a positive integer, got {n_states!r}")
    return n if n <= FULL_ORDER_MAX else LOW_ORDER


#: Largest plant order the policy searches (rl-search, rl-rollout, structured-frontier) run on at
#: their default budgets: above it the default low-order policy closes loops of more than 24 states,
#: which those budgets were not sized for (the ``compleib-small`` suite is exactly the plants up to it).
POLICY_SEARCH_MAX_ORDER = 20


def policy_search_limit(n_states: int) -> str | None:
    """`Method.supports` reason of the policy searches for a plant above `POLICY_SEARCH_MAX_ORDER`."""
    return order_limit(n_states, POLICY_SEARCH_MAX_ORDER, "the policy searches' default budgets are sized for "
                       "plants up to this order (bench.toolkit.policies.POLICY_SEARCH_MAX_ORDER)")


def auto_kind(order: int, n_inputs: int, n_outputs: int) -> str:
    """The form ``parametrisation="auto"`` picks: ``companion`` for a single-input single-output plant,
    ``block-companion`` when the order is a multiple of the outputs ``p`` (``n_theta = k p + m k``, the
    normalised form), otherwise ``full``."""
    if (n_inputs, n_outputs) == (1, 1):
        return "companion"
    return "block-companion" if order % n_outputs == 0 else "full"


def search_form(kind: str, order: int, n_inputs: int, n_outputs: int, n_states: int) -> Parametrisation:
    """The policy form a search uses: ``order=0`` means `default_order` of ``n_states``, and
    ``kind="auto"`` is `auto_kind` for that order."""
    k = int(order) or default_order(n_states)
    if kind == "auto":
        kind = auto_kind(k, int(n_inputs), int(n_outputs))
    return make(kind, k, n_inputs, n_outputs)


def search_box(box_low: Any, box_high: Any, par: Parametrisation) -> tuple[np.ndarray, np.ndarray] | None:
    """The search hypercube ``H`` as arrays, or ``None`` when both bounds are empty (no box: a search
    then starts from stabilising policies found by discount annealing, `bench.toolkit.stabilise`).

    Raises
    ------
    InvalidDataError
        Naming ``box_low``/``box_high`` for a wrong length, non-finite entries, ``high < low``, or
        one bound given without the other.
    """
    low, high = tuple(box_low), tuple(box_high)
    if not low and not high:
        return None
    lo, hi = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    for name, v in (("box_low", lo), ("box_high", hi)):
        if v.shape != (par.n_theta,) or not np.all(np.isfinite(v)):
            raise InvalidDataError(name, f"needs {par.n_theta} finite entries for {par.name}, got {list(v.ravel())}")
    if np.any(hi < lo):
        raise InvalidDataError("box_high", "must be >= box_low entrywise")
    return lo, hi


__all__ = ["FULL_ORDER_MAX", "KINDS", "LOW_ORDER", "Parametrisation", "auto_kind", "block_companion",
           "companion", "controllable", "default_order", "full", "make", "search_box", "search_form"]
