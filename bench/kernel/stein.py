"""Batched discrete Lyapunov (Stein) equations and their adjoints in O(n^3) per item.

For a stack of matrices ``A`` (shape (N, n, n)) this solves the pair

    X = A X A' + sum_i s_i (c_i' X c_i) b_i b_i' + F F',
    Y = A' Y A + sum_i s_i (b_i' Y b_i) c_i c_i' + H' H,

where ``Y`` is the adjoint of ``X`` (``tr(H'H X) = tr(Y F F')``). The sum is white multiplicative
noise of variance ``s_i`` on rank-one channels ``E_i = b_i c_i'`` (``sum s_i E_i X E_i'``); with
``s = 0`` both are ordinary Stein equations.

**Method.** One eigendecomposition ``A = V diag(lam) V^-1`` per item serves both equations, since
``A' = V^-H diag(conj(lam)) V^H``:

    X = V [(V^-1 F)(V^-1 F)^H ./ (1 - lam_i conj(lam_j))] V^H,
    Y = V^-H [(H V)^H (H V) ./ (1 - conj(lam_i) lam_j)] V^-1,

evaluated for the whole stack by batched LAPACK (``numpy.linalg.eig``, ``inv``) and batched
products: O(n^3) per item and no Python loop over the batch (numpy releases the GIL in both, so
callers may split a batch over threads). The noise channels enter through
an ``m x m`` system: ``X = X_0 + sum_j s_j y_j P_j`` with ``X_0`` and ``P_j`` the ordinary solutions
for ``F F'`` and ``b_j b_j'``, and ``(I - K) y = y_0``, ``K_ij = s_j c_i' P_j c_i``,
``y_0i = c_i' X_0 c_i`` (likewise for ``Y``).

**Stability.** ``stable`` is true iff ``A`` is Schur (spectral radius below 1 from the same
eigenvalues) and, with noise, the loop is mean-square stable: ``rho(K) < 1``. The map
``X -> Stein(sum_i s_i E_i X E_i')`` factors through ``R^m`` (``X -> (c_i' X c_i)_i``), so its
spectral radius is ``rho(K)``, and for a Schur ``A`` the positive operator
``X -> A X A' + sum_i s_i E_i X E_i'`` has spectral radius below 1 iff that one does (the
regular-splitting theorem for positive operators; Damm, *Rational Matrix Equations in Stochastic
Control*, Springer LNCIS 297, 2004, Ch. 3).

**Fallback.** The eigenvector route loses accuracy like ``kappa(V)^2 eps``. Items whose
``kappa_F(V) = ||V||_F ||V^-1||_F`` exceeds ``cond_limit`` (nearly defective ``A``) are solved
instead by `scipy.linalg.solve_discrete_lyapunov` (its default: the Kronecker ``direct`` solve below
order 10, Bartels-Stewart through the bilinear map from order 10), one item at a time;
``SteinSolution.fallback`` marks them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from bench.kernel.errors import InvalidDataError

# kappa_F(V) above which an item is solved by the Schur-based fallback. Measured on 8 x 8 matrices
# with two nearly parallel eigenvectors (tests/test_stein.py): the eigen route's relative error is
# ~1e-12 at kappa = 4e2, ~1e-10 at 4e3 and ~1e-8 at 4e4, so at 1e4 it stays near 1e-9.
COND_LIMIT = 1e4


@dataclass(frozen=True)
class SteinSolution:
    """Solutions of a batch of Stein pairs in factored form (row ``k`` belongs to ``A[k]``).

    ``X = L Xt L^H``, ``Y = R^H Yt R`` and ``Y A X = R^H core L^H``: for rows solved through the
    eigendecomposition ``L = V``, ``R = V^-1`` and ``core = Yt diag(lam) Xt``; for fallback rows
    ``L = R = I`` and ``core = Y A X``. Products with a few rows or columns of ``X``, ``Y`` or
    ``Y A X`` (what a gradient needs) then cost O(n^2) per row after the one O(n^3) product in
    ``core``.

    Attributes
    ----------
    L, R, Xt, Yt, core : numpy.ndarray
        Complex, shape (N, n, n); zero where not ``stable``.
    stable : numpy.ndarray
        Boolean (N,): ``A`` Schur and, with noise, mean-square stable.
    fallback : numpy.ndarray
        Boolean (N,): solved by the Schur-based fallback (ill-conditioned eigenvectors).
    """

    L: np.ndarray
    R: np.ndarray
    Xt: np.ndarray
    Yt: np.ndarray
    core: np.ndarray
    stable: np.ndarray
    fallback: np.ndarray

    @property
    def X(self) -> np.ndarray:
        """``X`` in full, shape (N, n, n), real symmetric."""
        return _sym((self.L @ self.Xt @ conj_transpose(self.L)).real)

    @property
    def Y(self) -> np.ndarray:
        """``Y`` in full, shape (N, n, n), real symmetric."""
        return _sym((conj_transpose(self.R) @ self.Yt @ self.R).real)


def solve_stein_pair(A: np.ndarray, F: np.ndarray, H: np.ndarray, b: np.ndarray | None = None,
                     c: np.ndarray | None = None, s: np.ndarray | None = None, *,
                     cond_limit: float = COND_LIMIT) -> SteinSolution:
    """Solve ``X = A X A' + sum s_i (c_i'Xc_i) b_i b_i' + FF'`` and its adjoint for a stack of ``A``.

    Parameters
    ----------
    A : array_like, shape (N, n, n)
        Real matrices.
    F : array_like, shape (N, n, r)
        Factor of the forcing term ``F F'``.
    H : array_like, shape (N, q, n)
        Factor of the adjoint forcing term ``H' H``.
    b, c : array_like, shape (N, n, m), optional
        Columns ``b_i``, ``c_i`` of the noise channels ``E_i = b_i c_i'``.
    s : array_like, shape (N, m), optional
        Noise variances (``>= 0``); ``None`` or all zero: ordinary Stein equations.
    cond_limit : float
        Eigenvector condition number above which an item takes the Schur-based fallback.

    Returns
    -------
    SteinSolution

    Examples
    --------
    >>> import numpy as np
    >>> sol = solve_stein_pair(np.array([[[0.5]]]), np.ones((1, 1, 1)), np.ones((1, 1, 1)))
    >>> float(sol.X[0, 0, 0]), bool(sol.stable[0])  # x = 0.25 x + 1
    (1.3333333333333333, True)
    """
    A = np.asarray(A, dtype=float)
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise InvalidDataError("A", f"expected a stack of square matrices (N, n, n), got shape {A.shape}")
    N, n, _ = A.shape
    F = _stack(F, "F", (N, n, None))
    H = _stack(H, "H", (N, None, n))
    noisy = s is not None and np.any(np.asarray(s) != 0)
    if noisy:
        if b is None or c is None:
            raise InvalidDataError("b, c", "noise variances s need the channel columns b and c")
        b, c = _stack(b, "b", (N, n, None)), _stack(c, "c", (N, n, None))
        m = b.shape[2]
        s = np.broadcast_to(np.asarray(s, dtype=float), (N, m))
        if c.shape[2] != m:
            raise InvalidDataError("c", f"needs {m} columns like b, got {c.shape[2]}")
        if np.any(s < 0) or not np.all(np.isfinite(s)):
            raise InvalidDataError("s", "noise variances must be finite and >= 0")
    else:
        b = c = s = None
    return _solve(A, F, H, b, c, s, cond_limit)


def _stack(x: np.ndarray, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 3 or any(want is not None and got != want for got, want in zip(x.shape, shape)):
        want = ", ".join("k" if w is None else str(w) for w in shape)
        raise InvalidDataError(name, f"expected shape ({want}), got {x.shape}")
    return x


def _solve(A: np.ndarray, F: np.ndarray, H: np.ndarray, b: np.ndarray | None, c: np.ndarray | None,
           s: np.ndarray | None, cond_limit: float) -> SteinSolution:
    N, n, _ = A.shape
    finite = np.all(np.isfinite(A), axis=(1, 2))
    if finite.all():
        lam, V = np.linalg.eig(A)  # real LAPACK; complex pairs come back complex
        lam, V = lam.astype(complex, copy=False), V.astype(complex, copy=False)
    else:
        lam = np.full((N, n), np.inf, dtype=complex)
        V = np.zeros((N, n, n), dtype=complex)
        if finite.any():
            lam[finite], V[finite] = np.linalg.eig(A[finite])
    schur = finite & (np.max(np.abs(lam), axis=1) < 1.0)
    Vi = np.zeros_like(V)
    kappa = np.full(N, np.inf)
    rows = _rows(schur)
    if np.any(schur):
        Vi[rows] = _inverse(V[rows])
        with np.errstate(invalid="ignore", over="ignore"):
            kappa[rows] = np.linalg.norm(V[rows], axis=(1, 2)) * np.linalg.norm(Vi[rows], axis=(1, 2))
        kappa[~np.isfinite(kappa)] = np.inf
    eig_ok = schur & (kappa <= cond_limit)
    slow = schur & ~eig_ok
    stable = np.zeros(N, dtype=bool)
    if eig_ok.all():  # the usual case: no copies
        Xt, Yt, stable = _eigen_pair(lam, V, Vi, F, H, b, c, s)
        core = (Yt * lam[:, None, :]) @ Xt
    else:
        Xt, Yt, core = (np.zeros((N, n, n), dtype=complex) for _ in range(3))
        k = eig_ok
        if k.any():
            Xt[k], Yt[k], stable[k] = _eigen_pair(lam[k], V[k], Vi[k], F[k], H[k],
                                                  *(None if x is None else x[k] for x in (b, c, s)))
            core[k] = (Yt[k] * lam[k][:, None, :]) @ Xt[k]
        eye = np.eye(n)
        for i in np.flatnonzero(slow):
            Xi, Yi, stable[i] = _schur_pair(A[i], F[i], H[i], *(None if x is None else x[i] for x in (b, c, s)))
            V[i], Vi[i], Xt[i], Yt[i], core[i] = eye, eye, Xi, Yi, Yi @ A[i] @ Xi
    if not stable.all():
        for arr in (V, Vi, Xt, Yt, core):
            arr[~stable] = 0.0
    return SteinSolution(L=V, R=Vi, Xt=Xt, Yt=Yt, core=core, stable=stable, fallback=slow)


def _rows(mask: np.ndarray) -> slice | np.ndarray:
    """Index for the rows where ``mask`` holds: a slice (a view, no copy) when it holds everywhere."""
    return slice(None) if mask.all() else np.flatnonzero(mask)


def _eigen_pair(lam: np.ndarray, V: np.ndarray, Vi: np.ndarray, F: np.ndarray, H: np.ndarray,
                b: np.ndarray | None, c: np.ndarray | None,
                s: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pair in eigen-coordinates ``Xt``, ``Yt`` (``X = V Xt V^H``, ``Y = V^-H Yt V^-1``; module docstring)."""
    den = 1.0 - lam[:, :, None] * lam.conj()[:, None, :]
    FV = Vi @ F
    Xt = (FV @ conj_transpose(FV)) / den
    HV = H @ V
    Yt = (conj_transpose(HV) @ HV) / den.conj()
    ok = np.ones(lam.shape[0], dtype=bool)
    if s is not None:
        beta, gamma = Vi @ b, conj_transpose(V) @ c  # b_i in X-coordinates; c_i' X c_i = gamma_i^H Xt gamma_i
        Pt = beta.swapaxes(1, 2)[:, :, :, None] * beta.conj().swapaxes(1, 2)[:, :, None, :] / den[:, None]
        Qt = gamma.swapaxes(1, 2)[:, :, :, None] * gamma.conj().swapaxes(1, 2)[:, :, None, :] / den.conj()[:, None]
        Xt, Yt, ok = _with_noise(Xt, Yt, Pt, Qt, gamma, beta, s)
    return Xt, Yt, ok


def _with_noise(X0: np.ndarray, Y0: np.ndarray, P: np.ndarray, Q: np.ndarray, u: np.ndarray, v: np.ndarray,
                s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Add the noise channels: ``X = X0 + sum_j s_j y_j P_j`` with ``(I - K) y = y0`` (and for ``Y``).

    ``u_i`` reads ``c_i' X c_i = u_i^H X u_i`` in the coordinates of ``X0``, ``P``; ``v_i`` reads
    ``b_i' Y b_i`` in those of ``Y0``, ``Q``. ``P_j``, ``Q_j`` (shape (N, m, n, n)) solve the
    ordinary equations for ``b_j b_j'`` and ``c_j c_j'``.
    """
    m = s.shape[1]
    K = s[:, None, :] * np.einsum("bki,bjkl,bli->bij", u.conj(), P, u).real
    Ks = s[:, None, :] * np.einsum("bki,bjkl,bli->bij", v.conj(), Q, v).real
    ok = np.max(np.abs(np.linalg.eigvals(K)), axis=1) < 1.0
    eye = np.eye(m)
    y = np.zeros((K.shape[0], m))
    z = np.zeros_like(y)
    if ok.any():
        y[ok] = np.linalg.solve(eye - K[ok], _quadratic(X0[ok], u[ok])[..., None])[..., 0]
        z[ok] = np.linalg.solve(eye - Ks[ok], _quadratic(Y0[ok], v[ok])[..., None])[..., 0]
    X = X0 + np.einsum("bj,bjkl->bkl", s * y, P)
    Y = Y0 + np.einsum("bj,bjkl->bkl", s * z, Q)
    return X, Y, ok


def _quadratic(M: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``w_i^H M w_i`` for every column ``i`` of ``w`` (real part), per batch item."""
    return np.einsum("bki,bkl,bli->bi", w.conj(), M, w).real


def _schur_pair(A: np.ndarray, F: np.ndarray, H: np.ndarray, b: np.ndarray | None, c: np.ndarray | None,
                s: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, bool]:
    """One item by scipy's Schur-based solver (the fallback), same formulas in plain coordinates."""
    X = scipy.linalg.solve_discrete_lyapunov(A, F @ F.T)
    Y = scipy.linalg.solve_discrete_lyapunov(A.T, H.T @ H)
    ok = np.ones(1, dtype=bool)
    if s is not None:
        P = np.stack([scipy.linalg.solve_discrete_lyapunov(A, np.outer(bj, bj)) for bj in b.T])
        Q = np.stack([scipy.linalg.solve_discrete_lyapunov(A.T, np.outer(cj, cj)) for cj in c.T])
        X, Y, ok = _with_noise(X[None], Y[None], P[None], Q[None], c[None], b[None], s[None])
        X, Y = X[0], Y[0]
    return _sym(X), _sym(Y), bool(ok[0])


def _inverse(V: np.ndarray) -> np.ndarray:
    """Batched inverse; an exactly singular item (a defective ``A``) becomes ``inf`` instead of failing the batch."""
    try:
        return np.linalg.inv(V)
    except np.linalg.LinAlgError:
        out = np.full_like(V, np.inf)
        for i, Vk in enumerate(V):
            try:
                out[i] = np.linalg.inv(Vk)
            except np.linalg.LinAlgError:
                pass
        return out


def conj_transpose(M: np.ndarray) -> np.ndarray:
    """Conjugate transpose of the last two axes."""
    return M.conj().swapaxes(-1, -2)


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.swapaxes(-1, -2))


__all__ = ["COND_LIMIT", "SteinSolution", "conj_transpose", "solve_stein_pair"]
