"""Order of a minimal realisation: the controllable-and-observable part of ``(A, B, C)``.

Method
------
Two orthogonal controllability staircases (Van Dooren 1981; Varga 1990). On ``(A, B)``: take the
SVD of the input block ``Z = B``, keep its ``r`` singular values above the threshold, rotate the
remaining states so that ``Z`` lives in the first ``r`` of them, and continue with the block of
``A`` that couples those ``r`` states to the rest; stop when a block has rank zero (the rest is
uncontrollable) or every state is reached. The states reached span the controllable subspace, and
in that basis ``A`` is block upper triangular, so ``(Ac, Bc, Cc)``, the leading part, has the same
transfer function. The same staircase on the dual ``(Ac', Cc')`` removes the unobservable part of
that, and what is left is minimal (Kalman decomposition): its dimension is the McMillan degree.
Every step is an orthogonal similarity, so the computed staircase is exact for matrices within
``O(n eps)`` of the given ones, relative to their norms, which is what the threshold is measured
against. The answer is therefore the order of a nearby system: one within the tolerance of a lower
order counts as that order.

Scaling
-------
The rank decisions are invariant under orthogonal changes of state only; a diagonal similarity
changes which couplings look small. Controllers from policy search are realised in arbitrary
coordinates (a free parametrisation drifts along its similarity orbit): a uniform scaling
``(A, s B, C / s)`` with ``s = 1e4`` puts every block of ``C`` below ``tol * ||B||`` and the order at
0. So the states may first be balanced by a diagonal similarity of powers of 2 (exact): LAPACK's
``gebal`` on the system matrix ``[A B; C 0]``, as SLICOT's ``TB01ID`` does. Balancing has its own
failure: it evens each state's row and column sizes, so in a structured realisation (a cascade, a
companion form, the toolkit's Youla controller with ``Q = 0`` up to rounding) a chain of states
coupled one way by rounding (1e-17) and the other way by 1 comes out coupled both ways by far more
than the tolerance, and is counted. By default (``balance=None``) the balancing is applied only
where it matters: when it shrinks ``||[A B; C 0]||_F`` more than 100 times (``_BALANCE_GAIN``),
i.e. where the given coordinates inflate the size the threshold is measured against. Random
systems hidden by state scalings spread over 4 to 12 decades shrink 2 to 4e10 times, chains with
rounding-level couplings at most 7 times; the rule counts every one of them right, where never
balancing miscounts most of those scaled over 8 decades or more and always balancing most of the
chains.

A small count can be right where the impulse response looks long: a zero close to a pole of
high multiplicity is a near-cancellation, since a perturbation ``e`` moves a pole of multiplicity
``k`` by ``e^(1/k)``. The FIR ``sum_k q_k z^-k`` of length 8 with ``q_8 = 1e-4`` (a zero near
``z = -q_8 / q_7``) has a last staircase block of 4e-18 and counts 7, as it does for ``TB01PD``.

References
----------
P. Van Dooren, "The generalized eigenstructure problem in linear system theory", IEEE Trans.
Automatic Control 26(1):111-129, 1981.
A. Varga, "Computation of irreducible generalized state-space realizations", Kybernetika
26(2):89-106, 1990.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

from bench.kernel.errors import InvalidDataError
from bench.kernel.validation import as_matrix

#: Relative rank tolerance of `minimal_order`: a singular value of a staircase block counts as zero
#: when it is at most ``MINIMAL_ORDER_TOL * max(1, ||A||_F, ||B||_F, ||C||_F)``. Rounding enters the
#: blocks at ``n eps`` (1e-14 here) but the staircase can amplify it: in 1800 random non-minimal
#: systems of order up to 30, their structure hidden by a similarity of condition number up to 100,
#: the block that should vanish exceeded 1e-8 relative once (6 miscounted at 1e-10, that one at 1e-9
#: and 1e-8, none at 1e-7 or 1e-6), while genuine blocks fall below 1e-5 in a few of them (3 miscounted
#: at 1e-5; 48 of 1000 minimal systems at 1e-4). 1e-7 sits between the two with a decade to spare on
#: either side, and a state reached only through a coupling of 1e-7 of the system's size moves a
#: controller's transfer function by about that much.
MINIMAL_ORDER_TOL = 1e-7

# With ``balance=None``, balance when that shrinks ||[A B; C 0]||_F more than this many times.
# Structured realisations with rounding-level one-way couplings shrink by less than 10; the
# unbalanced staircase stays right up to state scalings that inflate the norm about 1000 times.
_BALANCE_GAIN = 100.0


def minimal_order(A: np.ndarray, B: np.ndarray, C: np.ndarray, *, tol: float = MINIMAL_ORDER_TOL,
                  balance: bool | None = None) -> int:
    """Order of a minimal realisation of ``x+ = A x + B u, y = C x (+ D u)`` (its McMillan degree).

    Parameters
    ----------
    A : (n, n) array_like
        State matrix (real; any float or integer dtype, computed in float64).
    B : (n, m) array_like
        Input matrix.
    C : (p, n) array_like
        Output matrix. The feedthrough does not enter.
    tol : float, optional
        Relative rank tolerance (`MINIMAL_ORDER_TOL`): a singular value of a staircase block is zero
        when it is at most ``tol * max(1, ||A||_F, ||B||_F, ||C||_F)`` (Frobenius norms, of the
        balanced matrices where they are balanced). ``tol = 0`` decides exact ranks. Data of lower
        precision are taken as exact; pass a ``tol`` of their precision (e.g. 1e-5 for results
        computed in float32) to treat their rounding as zero.
    balance : bool or None, optional
        Scale the states first by the diagonal similarity of powers of 2 that balances the row
        norms of ``[A B]`` against the column norms of ``[A; C]`` (`scipy.linalg.matrix_balance`
        of the system matrix, as SLICOT's ``TB01ID``). ``None`` (default): only when that shrinks
        ``||[A B; C 0]||_F`` more than 100 times (see the module's notes on scaling); ``True``:
        always; ``False``: decide in the coordinates given.

    Returns
    -------
    int
        Dimension of the controllable-and-observable part; 0 when ``n = 0`` or ``B`` or ``C`` is
        zero (or has no columns or rows).

    Raises
    ------
    InvalidDataError
        A matrix that is not 2-D, real and finite, shapes that do not agree (the field is named),
        or a tolerance that is negative or not finite.

    See Also
    --------
    minimal_realisation : the minimal ``(Ar, Br, Cr)`` itself.

    Examples
    --------
    Two copies of the same first-order state in parallel realise ``2 / (z - 0.5)``, of order 1:

    >>> import numpy as np
    >>> A = np.diag([0.5, 0.5])
    >>> B = np.array([[1.0], [1.0]])
    >>> C = np.array([[1.0, 1.0]])
    >>> minimal_order(A, B, C)
    1
    >>> minimal_order(A, np.zeros((2, 1)), C)
    0
    """
    return int(minimal_realisation(A, B, C, tol=tol, balance=balance)[0].shape[0])


def minimal_realisation(A: np.ndarray, B: np.ndarray, C: np.ndarray, *, tol: float = MINIMAL_ORDER_TOL,
                        balance: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimal ``(Ar, Br, Cr)`` with the transfer function of ``(A, B, C)`` (see `minimal_order`).

    Parameters
    ----------
    A, B, C : array_like
        The realisation, shapes ``(n, n)``, ``(n, m)``, ``(p, n)``.
    tol : float, optional
        Relative rank tolerance, as in `minimal_order`.
    balance : bool or None, optional
        Balance the states first, as in `minimal_order`.

    Returns
    -------
    Ar : (r, r) ndarray
        State matrix of the minimal part, in the basis of the dual staircase.
    Br : (r, m) ndarray
        Its input matrix.
    Cr : (p, r) ndarray
        Its output matrix; ``Cr Ar^k Br = C A^k B`` for every ``k``, up to rounding and to the
        couplings the tolerance discards.
    """
    A, B, C = _checked(A, B, C)
    if not np.isfinite(tol) or tol < 0:
        raise InvalidDataError("tol", f"the rank tolerance must be finite and non-negative, got {tol!r}")
    if balance is not False and A.shape[0] > 0:
        balanced = _balanced(A, B, C)
        if balance or _BALANCE_GAIN * _size(*balanced) < _size(A, B, C):
            A, B, C = balanced
    threshold = tol * max(1.0, *(float(np.linalg.norm(M)) for M in (A, B, C)))
    Ac, Bc, Cc = _controllable_part(A, B, C, threshold)
    At, Ct, Bt = _controllable_part(Ac.T, Cc.T, Bc.T, threshold)  # the dual: observability
    return At.T, Bt.T, Ct.T


def _checked(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three matrices as finite float arrays (`bench.kernel.validation.as_matrix`: a 1-D ``B`` is a
    column), or `InvalidDataError` naming the one that is wrong."""
    A = as_matrix(A, "A")
    n = A.shape[0]
    if A.shape != (n, n):
        raise InvalidDataError("A", f"must be square, got shape {A.shape}")
    return A, as_matrix(B, "B", rows=n), as_matrix(C, "C", cols=n)


def _size(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> float:
    """``||[A B; C 0]||_F``."""
    return float(np.sqrt(sum(np.linalg.norm(M) ** 2 for M in (A, B, C))))


def _balanced(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(D^-1 A D, D^-1 B, C D)`` with ``D`` the state scaling that balances ``[A B; C 0]``.

    ``gebal`` (no permutations) on ``S = [[A, B], [C, 0]]`` padded to a square matrix: the input
    rows and output columns of the padding are zero, so ``gebal`` leaves their scales at 1 and the
    state scales balance the row norms of ``[A B]`` against the column norms of ``[A; C]``.
    """
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    S = np.zeros((n + m + p, n + m + p))
    S[:n, :n], S[:n, n:n + m], S[n + m:, :n] = A, B, C
    _, (d, _) = scipy.linalg.matrix_balance(S, permute=False, separate=True)
    d = d[:n]
    return A * (d[np.newaxis, :] / d[:, np.newaxis]), B / d[:, np.newaxis], C * d[np.newaxis, :]


def _controllable_part(A: np.ndarray, B: np.ndarray, C: np.ndarray,
                       threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Ac, Bc, Cc)``: the controllable part of ``(A, B, C)`` by the orthogonal staircase.

    After step ``j`` the first ``k`` states, in blocks of ``r_1 >= r_2 >= ...``, are those reached
    from the input in ``j`` steps, and ``A[k:, :k]`` is zero up to singular values not above
    ``threshold`` (Van Dooren 1981, Sec. III; Varga 1990, Sec. 3).
    """
    A, B, C = A.copy(), B.copy(), C.copy()
    n = A.shape[0]
    k = 0
    block = B
    while k < n and block.shape[1] > 0:
        # The block's left singular vectors, as Householder reflectors Q (applied in O(n (n - k) c),
        # not as a dense (n - k)-square matrix) times the left singular vectors U of the small R.
        qr, tau, _, info = lapack.dgeqrf(block)
        if info != 0:
            raise ValueError(f"dgeqrf: illegal argument {-info}")
        lead = min(block.shape)
        U, s, _ = np.linalg.svd(np.triu(qr[:lead, :]))
        r = int(np.count_nonzero(s > threshold))
        if r == 0:
            break
        # the state change x = diag(I_k, Q diag(U, I)) x~: the block's range becomes the next r states
        A[k:, :] = _reflect(qr, tau, A[k:, :], "L", "T")
        A[:, k:] = _reflect(qr, tau, A[:, k:], "R", "N")
        B[k:, :] = _reflect(qr, tau, B[k:, :], "L", "T")
        C[:, k:] = _reflect(qr, tau, C[:, k:], "R", "N")
        rows = slice(k, k + lead)
        A[rows, :] = U.T @ A[rows, :]
        A[:, rows] = A[:, rows] @ U
        B[rows, :] = U.T @ B[rows, :]
        C[:, rows] = C[:, rows] @ U
        block = A[k + r:, k:k + r]
        k += r
    return A[:k, :k], B[:k, :], C[:, :k]


def _reflect(qr: np.ndarray, tau: np.ndarray, M: np.ndarray, side: str, trans: str) -> np.ndarray:
    """``Q' M`` (``side = "L"``, ``trans = "T"``) or ``M Q`` (``"R"``, ``"N"``) for the Householder
    reflectors of a raw QR factorisation (LAPACK ``dormqr``)."""
    if M.size == 0 or tau.size == 0:
        return M
    out, _, info = lapack.dormqr(side, trans, qr[:, :tau.size], tau, M, max(1, 64 * max(M.shape)), overwrite_c=0)
    if info != 0:
        raise ValueError(f"dormqr: illegal argument {-info}")
    return out
