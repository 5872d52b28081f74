"""Shared LTI numerics: Lyapunov solves (single and batched), frequency responses, exact H-infinity norms.

Everything here is a pure function of matrices. Discrete-time systems are handled through the
bilinear map ``z = (1 + s) / (1 - s)``, which sends the unit circle onto the imaginary axis
(``z = e^{j theta}`` <-> ``s = j tan(theta / 2)``) and so preserves the H-infinity norm exactly.

Large systems are reduced once: `SchurForm` holds the real and complex Schur forms of a state
matrix ``A = Zr Tr Zr' = Z T Z^H`` (one O(n^3) reduction), and everything built on the same ``A``
(frequency responses, the bilinear map, the Lyapunov equation, every input/output channel or
scaling of it, `SchurSystem`) reuses it. A frequency response then costs O(n^2) per point
(triangular solves with ``p I - T``), evaluated in chunks, so no array grows like points * n * n.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

# Frequency points per multi-shift triangular solve (working memory n * _CHUNK * inputs complex numbers).
_CHUNK = 256
# Rows per block of the blocked back substitution (the off-diagonal updates are matrix products).
_BLOCK = 64
# Largest Sylvester block handed to LAPACK's unblocked trsyl; bigger ones are split recursively.
_TRSYL_LEAF = 64
# From this order on, peaks are refined by local maximisation before the first Hamiltonian test:
# a 2n-by-2n eigenvalue problem then costs more than the few dozen O(n^2) gain evaluations.
_REFINE_MIN_ORDER = 64
# Peaks refined per Hamiltonian test.
_REFINE_PEAKS = 3
# Up to this order, a few points are solved one by one (a shifted copy of T and LAPACK ztrtrs)
# when that is cheaper than the multi-shift loop, whose Python overhead grows with n (see `resolvent`).
_POINTWISE_MAX_ORDER = 200
# Up to this order the complex Schur form comes from its own LAPACK call (zgees); beyond it from the
# real one by rsf2csf (O(n^2) per 2x2 block), which is cheaper than zgees from about order 30 on.
_DIRECT_COMPLEX_MAX_ORDER = 24
#: Relative gap of the H-infinity norm certificate: `hinf_norm_of` returns a computed gain ``value``
#: with ``value <= ||G||_inf <= value (1 + 2 HINF_TOL)`` (up to rounding in the Hamiltonian eigenvalues).
HINF_TOL = 1e-10


def dlyap(A: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Solve ``X = A X A' + W`` (discrete Lyapunov; ``A`` must be Schur). Symmetrised result."""
    X = scipy.linalg.solve_discrete_lyapunov(A, W)
    return 0.5 * (X + X.T)


def bilinear_to_continuous(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, ...]:
    """Continuous realisation of ``G_c(s) = G_d((1 + s)/(1 - s))``; needs no eigenvalue of ``A`` at -1."""
    n = A.shape[0]
    M = np.linalg.inv(np.eye(n) + A)
    Ac = M @ (A - np.eye(n))
    Bc = np.sqrt(2.0) * M @ B
    Cc = np.sqrt(2.0) * C @ M
    Dc = D - C @ M @ B
    return Ac, Bc, Cc, Dc


class SchurForm:
    """One O(n^3) reduction of a state matrix, shared by everything built on it.

    Parameters
    ----------
    A : numpy.ndarray
        Real state matrix (n, n).
    dt : float, optional
        Sample time of a discrete system; ``None`` for continuous time.

    Attributes
    ----------
    Tr, Zr : numpy.ndarray
        Real Schur form ``A = Zr Tr Zr'`` (``Tr`` upper quasi-triangular).
    T, Z : numpy.ndarray
        Complex Schur form ``A = Z T Z^H`` (``T`` upper triangular): from the real one by
        ``rsf2csf`` above order `_DIRECT_COMPLEX_MAX_ORDER`, by its own ``zgees`` call below.
    poles : numpy.ndarray
        Eigenvalues of ``A`` (the diagonal of ``T``).
    """

    def __init__(self, A: np.ndarray, dt: float | None = None) -> None:
        self.A = np.atleast_2d(np.asarray(A, dtype=float))
        self.dt = dt
        self.order = self.A.shape[0]
        if self.order:
            self.Tr, self.Zr, self.T, self.Z = _schur_forms(self.A)
        else:
            self.Tr = self.Zr = np.zeros((0, 0))
            self.T = self.Z = np.zeros((0, 0), dtype=complex)
        self.poles = np.diag(self.T).copy()

    @property
    def discrete(self) -> bool:
        """True for a discrete-time system."""
        return self.dt is not None

    @property
    def spectral_radius(self) -> float:
        """Largest eigenvalue modulus of ``A``."""
        return float(np.max(np.abs(self.poles))) if self.order else 0.0

    @cached_property
    def negated_T(self) -> np.ndarray:
        """``-T`` in Fortran order (copied and shifted for pointwise triangular solves)."""
        return np.asfortranarray(-self.T)

    @cached_property
    def inverse_shift(self) -> np.ndarray:
        """``M = (I + A)^-1``, the bilinear map's resolvent (discrete systems only)."""
        return np.linalg.inv(np.eye(self.order) + self.A)

    @cached_property
    def continuous_A(self) -> np.ndarray:
        """State matrix of the continuous realisation: ``A`` itself, or ``(A + I)^-1 (A - I) = I - 2M``."""
        if not self.discrete:
            return self.A
        return np.eye(self.order) - 2.0 * self.inverse_shift

    @cached_property
    def continuous_poles(self) -> np.ndarray:
        """Poles in the continuous (bilinear) domain: ``(z - 1)/(z + 1)`` of each discrete pole."""
        if not self.discrete:
            return self.poles
        return (self.poles - 1.0) / (self.poles + 1.0)

    @cached_property
    def continuous_quasi_triangular(self) -> np.ndarray:
        """``Zr' Ac Zr`` with ``Ac`` the continuous state matrix: the bilinear map of ``Tr``, upper
        quasi-triangular with the diagonal blocks of ``Tr`` (rounding below them is dropped)."""
        full = self.Zr.T @ self.continuous_A @ self.Zr
        Tq = np.triu(full)
        idx = np.nonzero(np.diagonal(self.Tr, -1))[0]
        Tq[idx + 1, idx] = full[idx + 1, idx]
        return Tq

    def points(self, w: np.ndarray) -> np.ndarray:
        """Complex points of the continuous-domain frequencies ``w``: ``j w``, or for a discrete
        system ``(1 + j w)/(1 - j w) = exp(2 j atan w)`` (``-1`` at ``w = inf``)."""
        if not self.discrete:
            return 1j * np.asarray(w, dtype=float)
        return np.exp(2j * np.arctan(w))


def _schur_forms(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Real and complex Schur forms ``(Tr, Zr, T, Z)`` of a real matrix (LAPACK ``dgees``/``zgees``)."""
    n = A.shape[0]
    if n > _DIRECT_COMPLEX_MAX_ORDER:
        Tr, Zr = scipy.linalg.schur(A, output="real", check_finite=False)
        T, Z = scipy.linalg.rsf2csf(Tr, Zr, check_finite=False)
        return Tr, Zr, T, Z
    # Small matrices: the LAPACK drivers directly, with their minimal workspace (no size query).
    Tr, _, _, _, Zr, _, info = lapack.dgees(_no_sort, A, compute_v=1)
    T, _, _, Z, _, info_c = lapack.zgees(_no_sort, A.astype(complex), compute_v=1)
    if info != 0 or info_c != 0:
        raise np.linalg.LinAlgError(f"Schur decomposition did not converge (info = {info}, {info_c})")
    return Tr, Zr, T, Z


def _no_sort(*_: object) -> None:
    """LAPACK select callback for an unsorted Schur form."""
    return None


def shifted_solve(T: np.ndarray, points: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Solve ``(p_k I - T) X_k = R_k`` for upper triangular ``T`` and every point ``p_k``.

    ``R`` is (n, m), shared by every point, or (n, len(points), m). Returns ``X`` of shape
    (n, len(points), m). Blocked back substitution: O(n^2 m) per point, the off-diagonal work in
    matrix products.
    """
    n, K = T.shape[0], points.size
    if R.ndim == 2:
        m = R.shape[1]
        X = np.tile(R.astype(complex), (1, K))  # column k*m + j: column j of R, for point k
    else:
        m = R.shape[2]
        X = R.astype(complex).reshape(n, K * m)
    inv = 1.0 / (np.repeat(points, m)[None, :] - np.diagonal(T)[:, None])
    for j1 in range(n, 0, -_BLOCK):
        j0 = max(0, j1 - _BLOCK)
        for i in range(j1 - 1, j0, -1):
            X[i] *= inv[i]
            X[j0:i] += T[j0:i, i, None] * X[i]
        X[j0] *= inv[j0]
        if j0:
            X[:j0] += T[:j0, j0:j1] @ X[j0:j1]
    return X.reshape(n, K, m)


def resolvent(form: SchurForm, points: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``(p_k I - T)^-1 R_k`` for every point, as `shifted_solve` returns it.

    A few points on a small ``T`` are solved one by one with LAPACK ``ztrtrs`` on ``p I - T``
    (about 5 us + n^2 / 1000 us each against 3 n + 25 us for the loop of `shifted_solve`, measured
    on the project's 2-core machine); everything else goes through `shifted_solve`.
    """
    n, K = form.order, points.size
    if n > _POINTWISE_MAX_ORDER or K * (5.0 + n * n / 1000.0) >= 3.0 * n + 25.0:
        return shifted_solve(form.T, points, R)
    X = np.empty((n, K, R.shape[-1]), dtype=complex)
    for k in range(K):
        M = form.negated_T.copy(order="F")
        M.flat[:: n + 1] += points[k]
        X[:, k, :], info = lapack.ztrtrs(M, R if R.ndim == 2 else R[:, k, :])
        if info > 0:
            raise np.linalg.LinAlgError(f"the point {points[k]} is an eigenvalue of A")
    return X


def eigenvalues(M: np.ndarray) -> np.ndarray:
    """Eigenvalues of a real square matrix (LAPACK ``dgeev`` without vectors; ``M`` is overwritten).

    Small matrices go to scipy's ``dgeev`` wrapper directly (less Python overhead), large ones
    to numpy's, which queries the optimal workspace.
    """
    if M.shape[0] > 64:
        return np.linalg.eigvals(M)
    wr, wi, _, _, info = lapack.dgeev(M, compute_vl=0, compute_vr=0, overwrite_a=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"dgeev did not converge (info = {info})")
    return wr + 1j * wi


@dataclass(frozen=True, eq=False)
class SchurSystem:
    """A realisation ``(A, B, C, D)`` whose ``A`` is held as a `SchurForm`, with its continuous
    (bilinear) counterpart ``(Ac, Bc, Cc, Dc)`` for a discrete system.

    Channels, scalings and feedthrough changes (`channel`, `scaled`, `with_feedthrough`) share the
    form and transform ``B, C, D`` (and ``Bc, Cc, Dc``) directly, so they cost O(n m) each, not
    another reduction. Build one with `schur_system`.

    Attributes
    ----------
    form : SchurForm
        The reduction of ``A``.
    B, C, D : numpy.ndarray
        Input, output and feedthrough matrices (real).
    Bt, Ct : numpy.ndarray
        ``Z^H B`` and ``C Z`` (the system in Schur coordinates).
    Bc, Cc, Dc : numpy.ndarray
        ``sqrt(2) M B``, ``sqrt(2) C M`` and ``D - C M B`` with ``M = (I + A)^-1`` (discrete), or
        ``B, C, D`` (continuous): with ``form.continuous_A`` the real continuous realisation.
    """

    form: SchurForm
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Bt: np.ndarray
    Ct: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray

    @property
    def dt(self) -> float | None:
        """Sample time, or ``None`` for continuous time."""
        return self.form.dt

    @property
    def continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Real continuous realisation ``(Ac, Bc, Cc, Dc)`` with the same frequency response
        (through the bilinear map for a discrete system; `bilinear_to_continuous`)."""
        return self.form.continuous_A, self.Bc, self.Cc, self.Dc

    def channel(self, i: int) -> "SchurSystem":
        """The SISO system from input ``i`` to output ``i``."""
        j = [i]
        return SchurSystem(self.form, self.B[:, j], self.C[j, :], self.D[j][:, j], self.Bt[:, j], self.Ct[j, :],
                           self.Bc[:, j], self.Cc[j, :], self.Dc[j][:, j])

    def scaled(self, d: np.ndarray) -> "SchurSystem":
        """``diag(d) G diag(d)^-1`` for a positive vector ``d``."""
        inv = 1.0 / d
        return SchurSystem(self.form, self.B * inv, d[:, None] * self.C, d[:, None] * self.D * inv, self.Bt * inv,
                           d[:, None] * self.Ct, self.Bc * inv, d[:, None] * self.Cc, d[:, None] * self.Dc * inv)

    def with_feedthrough(self, D: np.ndarray) -> "SchurSystem":
        """The same system with feedthrough ``D`` (``Dc`` moves by the same amount)."""
        D = np.asarray(D, dtype=float)
        return SchurSystem(self.form, self.B, self.C, D, self.Bt, self.Ct, self.Bc, self.Cc, self.Dc + (D - self.D))

    def response(self, w: np.ndarray) -> np.ndarray:
        """Frequency response at continuous-domain frequencies ``w`` (``inf`` allowed); shape (len(w), p, m).

        For a discrete system ``w = tan(theta / 2)`` (the bilinear map), i.e. ``G(e^{j theta})``.
        """
        w = np.atleast_1d(np.asarray(w, dtype=float))
        if self.form.discrete or not np.isinf(w).any():
            return self.at_points(self.form.points(w))
        out = np.empty((w.size,) + self.D.shape, dtype=complex)
        finite = np.isfinite(w)
        out[finite] = self.at_points(self.form.points(w[finite]))
        out[~finite] = self.D
        return out

    def at_points(self, points: np.ndarray) -> np.ndarray:
        """``G(p) = C (p I - A)^-1 B + D`` at finite complex points ``p``; shape (len(p), p, m)."""
        points = np.atleast_1d(np.asarray(points, dtype=complex))
        n = self.form.order
        p, m = self.D.shape
        out = np.empty((points.size, p, m), dtype=complex)
        out[:] = self.D
        for k0 in range(0, points.size if n else 0, _CHUNK):
            pts = points[k0:k0 + _CHUNK]
            X = resolvent(self.form, pts, self.Bt)
            out[k0:k0 + pts.size] += (self.Ct @ X.reshape(n, -1)).reshape(p, pts.size, m).transpose(1, 0, 2)
        return out

    def response_slope(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The response and its derivative in ``w`` at finite continuous-domain frequencies ``w``.

        ``dG/dw = -C (p I - A)^-2 B dp/dw`` with ``p = j w`` (``dp/dw = j``) or, for a discrete
        system, ``p = exp(2 j atan w)`` (``dp/dw = 2 j p / (1 + w^2)``).
        """
        w = np.atleast_1d(np.asarray(w, dtype=float))
        pts = self.form.points(w)
        dp = 2j * pts / (1.0 + w ** 2) if self.form.discrete else np.full(w.size, 1j)
        n = self.form.order
        p, m = self.D.shape
        G = np.empty((w.size, p, m), dtype=complex)
        dG = np.empty_like(G)
        for k0 in range(0, w.size, _CHUNK):
            sl = slice(k0, k0 + _CHUNK)
            X = resolvent(self.form, pts[sl], self.Bt)
            Y = resolvent(self.form, pts[sl], X)
            K = X.shape[1]
            G[sl] = (self.Ct @ X.reshape(n, -1)).reshape(p, K, m).transpose(1, 0, 2) + self.D
            dG[sl] = -(self.Ct @ Y.reshape(n, -1)).reshape(p, K, m).transpose(1, 0, 2) * dp[sl, None, None]
        return G, dG

    def gain(self, w: np.ndarray) -> np.ndarray:
        """Largest singular value of the response at continuous-domain frequencies ``w``."""
        G = self.response(w)
        if G.shape[1] == 1 and G.shape[2] == 1:
            return np.abs(G[:, 0, 0])
        if G.shape[1] == 1 or G.shape[2] == 1:
            return np.sqrt(np.sum(G.real ** 2 + G.imag ** 2, axis=(1, 2)))
        return np.linalg.svd(G, compute_uv=False)[:, 0]


def schur_system(form: SchurForm, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> SchurSystem:
    """Attach input/output matrices to a reduced state matrix (and map them bilinearly if discrete)."""
    B = np.asarray(B, dtype=float).reshape(form.order, -1)
    C = np.asarray(C, dtype=float).reshape(-1, form.order)
    D = np.atleast_2d(np.asarray(D, dtype=float))
    if form.discrete and form.order:
        M = form.inverse_shift
        MB = M @ B
        Bc, Cc, Dc = np.sqrt(2.0) * MB, np.sqrt(2.0) * (C @ M), D - C @ MB
    else:
        Bc, Cc, Dc = B, C, D
    return SchurSystem(form, B, C, D, form.Z.conj().T @ B, C @ form.Z, Bc, Cc, Dc)


def freqresp(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``G(p) = C (p I - A)^-1 B + D`` at complex points ``p`` (``s`` or ``z``); shape (len(p), ny, nu).

    One Schur reduction of ``A``, then O(n^2) per point in chunks (`SchurSystem.at_points`).
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    return schur_system(SchurForm(A), B, C, D).at_points(points)


def dlyap_schur(form: SchurForm, W: np.ndarray) -> np.ndarray:
    """Solve ``X = A X A' + W`` (``A`` Schur) through ``form``; symmetrised result.

    The bilinear map turns it into ``Ac X + X Ac' = -2 M W M'`` with ``M = (I + A)^-1`` and
    ``Ac = I - 2M`` (the map scipy's ``solve_discrete_lyapunov`` uses), solved in the real Schur
    basis, where ``Zr' Ac Zr`` is quasi-triangular, by the recursive blocked Bartels-Stewart
    algorithm of Jonsson & Kagstrom (ACM TOMS 28(4), 2002) with LAPACK ``dtrsyl`` at the leaves.
    """
    n = form.order
    if n == 0:
        return np.zeros((0, 0))
    G = form.Zr.T @ form.inverse_shift
    rhs = -2.0 * (G @ W @ G.T)
    Tq = form.continuous_quasi_triangular
    Y = _sylvester_quasi(Tq, Tq, 0.5 * (rhs + rhs.T))
    X = form.Zr @ Y @ form.Zr.T
    return 0.5 * (X + X.T)


def _split(T: np.ndarray) -> int:
    """A split point near the middle of quasi-triangular ``T`` that does not cut a 2x2 block."""
    k = T.shape[0] // 2
    return k + 1 if T[k, k - 1] != 0.0 else k


def _sylvester_quasi(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Solve ``A X + X B' = C`` for upper quasi-triangular ``A`` and ``B`` (recursive blocked)."""
    m, n = C.shape
    if m <= _TRSYL_LEAF and n <= _TRSYL_LEAF:
        X, scale, info = lapack.dtrsyl(A, B, C, trana="N", tranb="T")
        if info < 0:
            raise ValueError(f"dtrsyl: illegal argument {-info}")
        return X / scale
    if m >= n:
        k = _split(A)
        X2 = _sylvester_quasi(A[k:, k:], B, C[k:])
        X1 = _sylvester_quasi(A[:k, :k], B, C[:k] - A[:k, k:] @ X2)
        return np.vstack([X1, X2])
    # X B' = [X1 B11' + X2 B12', X2 B22'] for B = [[B11, B12], [0, B22]].
    k = _split(B)
    X2 = _sylvester_quasi(A, B[k:, k:], C[:, k:])
    X1 = _sylvester_quasi(A, B[:k, :k], C[:, :k] - X2 @ B[:k, k:].T)
    return np.hstack([X1, X2])


@dataclass(frozen=True)
class HinfNorm:
    """An H-infinity norm and where it peaks.

    Attributes
    ----------
    value : float
        The norm (a lower bound within relative ``2 tol`` of the certified upper bound).
    frequency : float
        Peak frequency in rad/s (for discrete systems: in ``[0, pi/dt]``); ``inf`` at ``s = inf``.
    """

    value: float
    frequency: float


def hinf_norm(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float | None = None,
              *, tol: float = HINF_TOL) -> HinfNorm:
    """Exact H-infinity norm of a stable system by the Boyd-Balakrishnan / Bruinsma-Steinbuch algorithm.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        Realisation; ``A`` must be Hurwitz (continuous) or Schur (discrete).
    dt : float, optional
        Sample time for a discrete system; ``None`` for continuous time.
    tol : float
        The certificate's relative gap: see Returns.

    Returns
    -------
    HinfNorm
        ``value`` satisfies ``value <= ||G||_inf <= value * (1 + 2 tol)`` up to rounding in the
        Hamiltonian eigenvalues. The value is attained at ``frequency`` (it is a computed gain).

    Notes
    -----
    See `hinf_norm_of`, which does the work on a `SchurSystem`.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    if A.size == 0:
        return HinfNorm(float(np.linalg.norm(np.atleast_2d(np.asarray(D, dtype=float)), 2)), 0.0)
    return hinf_norm_of(schur_system(SchurForm(A, dt), B, C, D), tol=tol)


def hinf_norm_of(sys: SchurSystem, *, tol: float = HINF_TOL) -> HinfNorm:
    """H-infinity norm of a stable `SchurSystem`, certified as in `hinf_norm`.

    Notes
    -----
    Bruinsma & Steinbuch, "A fast algorithm to compute the H-infinity-norm of a transfer function
    matrix", Systems & Control Letters 14(4) (1990) 287-293. For each trial level
    ``gamma`` the imaginary-axis eigenvalues of the Hamiltonian (Zhou, Doyle & Glover 1996,
    Lemma 4.7) give the frequencies where a singular value crosses ``gamma``; the gain at the
    interval midpoints raises the lower bound until no crossing remains at
    ``gamma = (1 + 2 tol) * value``. The starting bound is the gain at 0, infinity, the pole
    frequencies, a coarse log grid and the midpoints between them (BS's heuristic, widened); from order `_REFINE_MIN_ORDER` on, the best
    peaks (and later the best interval) are first maximised locally in frequency (bounded Brent), so
    that usually one Hamiltonian eigenvalue computation certifies the result.
    """
    form = sys.form
    if form.order == 0:
        return HinfNorm(_norm2(sys.D), 0.0)
    refine = form.order >= _REFINE_MIN_ORDER
    w_try = start_frequencies(form.continuous_poles)
    g_try = sys.gain(w_try)
    i = int(np.argmax(g_try))
    lb, w_peak = float(g_try[i]), float(w_try[i])
    if refine:
        lb, w_peak = _refine_peaks(sys, w_try, g_try, lb, w_peak)
    d_norm = _norm2(sys.Dc)
    if d_norm > lb:
        lb, w_peak = d_norm, np.inf
    if lb == 0.0:
        return HinfNorm(0.0, 0.0)
    # The start grid's neighbours of its best point: the bracket of the first check below.
    bracket = (float(w_try[max(i - 1, 0)]), float(w_try[min(i + 1, w_try.size - 1)])) if np.isfinite(w_peak) else None
    for _ in range(100):
        w_cross = _crossings(sys.continuous, (1.0 + 2.0 * tol) * lb)
        if w_cross.size == 0:
            # Near a flat peak the two crossings at a level just below it are a nearly double Hamiltonian
            # eigenvalue, which rounding can push off the axis (~sqrt(eps) relative), so "no crossing" is
            # checked by maximising the gain on the last crossing interval: a value above the level
            # resumes the iteration from there.
            if bracket is None or refine:
                break
            g_max, w_max = _maximise(sys, *bracket, lb, w_peak)
            bracket = None
            w_max = float(w_max)
            if g_max <= (1.0 + 2.0 * tol) * lb:
                break
            lb, w_peak = g_max, w_max
            continue
        # Midpoints between consecutive crossings (a lone crossing is tested at itself).
        mids = 0.5 * (w_cross[:-1] + w_cross[1:]) if w_cross.size > 1 else w_cross
        g_mid = sys.gain(mids)
        j = int(np.argmax(g_mid))
        if g_mid[j] <= lb * (1.0 + 1e-15):
            break
        lb, w_peak = float(g_mid[j]), float(mids[j])
        bracket = (float(w_cross[j]), float(w_cross[j + 1])) if w_cross.size > 1 else None
        if refine and w_cross.size > 1:
            lb, w_peak = _maximise(sys, w_cross[j], w_cross[j + 1], lb, w_peak)
    return HinfNorm(lb, to_rad_s(form, w_peak))


def to_rad_s(form: SchurForm, w: float) -> float:
    """A continuous-domain (bilinear) frequency ``w`` in rad/s: ``w`` itself, or ``2 atan(w) / dt``
    for a discrete system (``pi / dt`` at ``w = inf``)."""
    if not form.discrete:
        return float(w)
    return float(2.0 * np.arctan(w) / form.dt) if np.isfinite(w) else float(np.pi / form.dt)


def bands_above(sys: SchurSystem, gamma: float, lo: float = 0.0, hi: float = np.inf) -> list[tuple[float, ...]]:
    """The intervals of ``[lo, hi]`` where ``sigma_max(G(jw)) > gamma``, certified.

    Parameters
    ----------
    sys : SchurSystem
        A stable system.
    gamma : float
        The level.
    lo, hi : float
        The band, in continuous-domain (bilinear) frequencies as `SchurSystem.response` takes them
        (``hi = inf`` allowed).

    Returns
    -------
    list of tuple
        ``(a, b, w, g)`` for each interval ``(a, b)`` with ``sigma_max > gamma`` inside, ``g`` the
        gain at its test point ``w``; empty when ``sigma_max <= gamma`` on the whole band.

    Notes
    -----
    The imaginary-axis eigenvalues of the Hamiltonian at level ``gamma`` (Zhou, Doyle & Glover 1996,
    Lemma 4.7; Bruinsma & Steinbuch 1990) are the frequencies where some singular value equals
    ``gamma``. Between consecutive ones inside the band (the band's ends included as interval ends)
    ``sigma_max - gamma`` keeps its sign, so one gain per interval decides it.
    """
    try:
        w_cross = _crossings(sys.continuous, gamma)
    except np.linalg.LinAlgError:  # gamma is a singular value of the feedthrough: the band is not decided
        w_cross = np.array([])
        ends = np.array([lo, hi])
    else:
        ends = np.concatenate([[lo], w_cross[(w_cross > lo) & (w_cross < hi)], [hi]])
    a, b = ends[:-1], ends[1:]
    keep = b > a
    a, b = a[keep], b[keep]
    w = np.where(np.isfinite(b), 0.5 * (a + b), np.maximum(2.0 * a, 1.0))
    g = sys.gain(w)
    return [(float(a[k]), float(b[k]), float(w[k]), float(g[k])) for k in np.nonzero(g > gamma)[0]]


def band_hinf_norm(sys: SchurSystem, lo: float, hi: float, *, tol: float = HINF_TOL) -> HinfNorm:
    """``sup sigma_max(G(jw))`` over the band ``lo <= w <= hi`` (continuous-domain frequencies),
    certified as in `hinf_norm`: ``value <= sup <= value (1 + 2 tol)``.

    The band-limited Bruinsma-Steinbuch iteration: the gain at the band's ends and at a log grid
    inside it is a first value; `bands_above` at ``(1 + 2 tol) value`` either certifies it or
    returns intervals whose test gains raise it. The frequency is returned in rad/s.
    """
    inner = start_frequencies(sys.form.continuous_poles)
    inner = inner[(inner > lo) & (inner < hi)]
    if lo > 0 and np.isfinite(hi):
        inner = np.concatenate([inner, np.geomspace(lo, hi, 17)])
    w = np.concatenate([[lo], inner, [hi]])
    g = sys.gain(w)
    k = int(np.argmax(g))
    lb, w_peak = float(g[k]), float(w[k])
    for _ in range(100):
        above = bands_above(sys, (1.0 + 2.0 * tol) * lb, lo, hi)
        if not above:
            break
        _, _, w_peak, lb = max(above, key=lambda x: x[3])
    return HinfNorm(lb, to_rad_s(sys.form, w_peak))


def _norm2(M: np.ndarray) -> float:
    """Spectral norm (no SVD for a row or a column)."""
    return float(np.linalg.norm(M)) if min(M.shape) == 1 else float(np.linalg.norm(M, 2))


def start_frequencies(poles: np.ndarray) -> np.ndarray:
    """Sorted start frequencies: 0, each pole's modulus and imaginary part and a 40-point log grid
    two decades beyond them, merged where closer than 1e-6 relative, plus the geometric midpoint of
    each neighbouring pair (a peak between two resonances, e.g. above a band of modes, is then
    sampled near its top)."""
    mags = np.abs(poles)
    mags = mags[(mags > 0) & np.isfinite(mags)]
    imag = np.abs(poles.imag)
    imag = imag[(imag > 0) & np.isfinite(imag)]
    span = mags if mags.size else np.array([1.0])
    grid = np.logspace(np.log10(span.min()) - 2, np.log10(span.max()) + 2, 40)
    w = np.sort(np.concatenate([mags, imag, grid]))
    w = w[np.concatenate([[True], np.diff(w) > 1e-6 * w[1:]])]
    mids = np.sqrt(w[:-1] * w[1:])
    return np.concatenate([[0.0], np.sort(np.concatenate([w, mids]))])


def _refine_peaks(sys: SchurSystem, w: np.ndarray, g: np.ndarray, lb: float, w_peak: float) -> tuple[float, float]:
    """Maximise the gain locally around the best few local maxima of the sampled gain ``g(w)``."""
    inner = (g[1:-1] >= g[:-2]) & (g[1:-1] >= g[2:])
    peaks = np.nonzero(np.concatenate([[g[0] >= g[1]], inner, [g[-1] >= g[-2]]]))[0]
    best = peaks[np.argsort(g[peaks])[::-1][:_REFINE_PEAKS]]
    for k in best:
        lo, hi = w[max(k - 1, 0)], w[min(k + 1, w.size - 1)]
        lb, w_peak = _maximise(sys, lo, hi, lb, w_peak)
    return lb, w_peak


def _maximise(sys: SchurSystem, lo: float, hi: float, lb: float, w_peak: float) -> tuple[float, float]:
    """Bounded Brent maximisation of the gain on ``[lo, hi]`` (in log frequency where ``lo > 0``);
    returns the better of the result and ``(lb, w_peak)``."""
    from scipy import optimize  # imported on first use: keeps ``import bench`` light
    if not hi > lo:
        return lb, w_peak
    if lo > 0:
        res = optimize.minimize_scalar(lambda t: -sys.gain(np.exp(t))[0], bounds=(np.log(lo), np.log(hi)),
                                       method="bounded", options={"xatol": 1e-10})
        w_best = float(np.exp(res.x))
    else:
        res = optimize.minimize_scalar(lambda t: -sys.gain(t)[0], bounds=(lo, hi), method="bounded",
                                       options={"xatol": 1e-10 * hi})
        w_best = float(res.x)
    g_best = -float(res.fun)
    return (g_best, w_best) if g_best > lb else (lb, w_peak)


def _crossings(realisation: tuple[np.ndarray, ...], gamma: float) -> np.ndarray:
    """Sorted frequencies ``w >= 0`` where a singular value of the continuous system equals ``gamma``:
    the imaginary-axis eigenvalues of its Hamiltonian (Zhou, Doyle & Glover 1996, Lemma 4.7)."""
    A, B, C, D = realisation
    n, m = B.shape
    if m == 1 and D.shape[0] == 1:
        Rinv = np.array([[1.0 / (gamma ** 2 - D[0, 0] ** 2)]])
    else:
        Rinv = np.linalg.inv(gamma ** 2 * np.eye(m) - D.T @ D)
    DR = D @ Rinv
    H = np.empty((2 * n, 2 * n))
    H[:n, :n] = A + B @ (DR.T @ C)
    H[:n, n:] = B @ (Rinv @ B.T)
    H[n:, :n] = -(C.T @ C + C.T @ (DR @ (D.T @ C)))
    H[n:, n:] = -H[:n, :n].T
    eigs = eigenvalues(H)
    scale = max(1.0, float(np.max(np.abs(eigs))))
    on_axis = eigs[(np.abs(eigs.real) < 1e-8 * scale) & (eigs.imag >= 0)]
    return np.sort(on_axis.imag)


def psd_factor(M: np.ndarray) -> np.ndarray:
    """``F`` with ``F F' = M`` for a symmetric PSD ``M`` (eigen-decomposition, so singular ``M`` is fine)."""
    vals, vecs = np.linalg.eigh(0.5 * (M + M.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def is_schur(A: np.ndarray, margin: float = 0.0) -> bool:
    """True when every eigenvalue of ``A`` has modulus below ``1 - margin``.

    A positive ``margin`` treats modes on the unit circle that rounding put just inside it (a
    sampled integrator has ``|z| = 1 - 2e-16``) as not stable.
    """
    return A.size == 0 or float(np.max(np.abs(np.linalg.eigvals(A)))) < 1.0 - margin
