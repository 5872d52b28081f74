"""Bounds on the structured singular value for diagonal complex perturbations (one scalar per channel).

For ``M`` square and the structure ``Delta = diag(delta_1, ..., delta_m)``, ``delta_i`` complex,
``mu(M) = 1 / min{ ||Delta|| : det(I - M Delta) = 0 }``. Two computable bounds bracket it
(Packard & Doyle, 'The complex structured singular value', Automatica 29(1), 1993):

- upper: ``mu(M) <= inf_D sigma_max(D M D^-1)`` over positive diagonal ``D``, equal to ``mu`` for two
  or three channels (``2S + F <= 3`` with ``S = 0`` scalar and ``F = m`` full 1x1 blocks);
  ``sigma_max(e^L M e^-L)`` is convex in ``L = log D`` (Safonov 1982), so a descent method finds it;
- lower: ``mu(M) = max_Q rho(Q M)`` over diagonal unitary ``Q``; every ``Q`` gives a lower bound, and
  a pole of ``(I - M Delta)^-1`` with ``Delta = Q / lambda`` (``lambda`` the eigenvalue of largest
  modulus of ``Q M``), so a perturbation of size ``1 / rho(Q M)`` that makes ``I - M Delta`` singular.

Every function here returns the bound it actually computed (``sigma_max`` at the scaling it returns,
``rho`` at the unitary matrix it returns), never an optimiser's estimate of it.
"""

from __future__ import annotations

import numpy as np

# The log-scalings are kept in [-_LOG_LIMIT, _LOG_LIMIT]: where an off-diagonal entry is zero the
# infimum is only approached as D -> 0 or inf, and a finite scaling is needed to certify a band.
_LOG_LIMIT = 18.0
# Batched gradient steps on the frequency grid (the accurate per-point solve refines where it matters).
_GRID_STEPS = 40
# Osborne balancing sweeps of |M| that start the batched descent.
_OSBORNE_SWEEPS = 8
# Packard-Fan-Doyle power iterations of the lower bound.
_POWER_STEPS = 40


def scaled_gain(M: np.ndarray, logd: np.ndarray) -> np.ndarray:
    """``sigma_max(diag(e^L) M diag(e^-L))`` for a stack ``M`` (K, m, m) and log-scalings ``L`` (K, m)."""
    return np.linalg.svd(_scale(M, logd), compute_uv=False)[:, 0]


def _scale(M: np.ndarray, logd: np.ndarray) -> np.ndarray:
    d = np.exp(logd)
    return d[:, :, None] * M / d[:, None, :]


def mu_upper(M: np.ndarray, logd: np.ndarray | None = None, *, accurate: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The D-scaled upper bound of ``mu`` for each matrix of a stack.

    Parameters
    ----------
    M : numpy.ndarray
        Complex matrices, shape (K, m, m).
    logd : numpy.ndarray, optional
        Starting log-scalings (K, m); default: Osborne balancing of ``|M|``.
    accurate : bool
        For three channels or more, finish each matrix with BFGS on ``log sigma_max`` (per matrix;
        for the few frequencies where the bound decides the result) instead of the batched descent.

    Returns
    -------
    value : numpy.ndarray
        ``sigma_max(D M D^-1)`` at the returned scaling, an upper bound on ``mu`` (K,), never above
        ``sigma_max(M)`` (the identity is one of the scalings tried).
    logd : numpy.ndarray
        Log-scalings ``L`` (K, m) with ``L[:, 0] = 0``.

    Notes
    -----
    One channel: ``|M|``. Two channels: closed form. With ``r = d_1 / d_2`` the scaled matrix has
    off-diagonal entries ``r m_12`` and ``m_21 / r``, and ``sigma_max^2 = F/2 + sqrt(F^2/4 - |det M|^2)``
    with ``F = |m_11|^2 + |m_22|^2 + r^2 |m_12|^2 + |m_21|^2 / r^2`` (the Frobenius norm squared), which
    increases with ``F``, so ``r^2 = |m_21| / |m_12|`` is optimal. More channels: Osborne balancing, then
    descent along ``d log sigma_max / d L_i = |u_i|^2 - |v_i|^2`` (``u``, ``v`` the singular vectors of
    ``sigma_max``, wherever it is simple).
    """
    M = np.asarray(M, dtype=complex)
    K, m, _ = M.shape
    if m == 1:
        return np.abs(M[:, 0, 0]), np.zeros((K, 1))
    if m == 2:
        a12, a21 = np.abs(M[:, 0, 1]), np.abs(M[:, 1, 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            log_r = 0.5 * (np.log(a21) - np.log(a12))
        log_r = np.clip(np.nan_to_num(log_r, nan=0.0, posinf=_LOG_LIMIT, neginf=-_LOG_LIMIT), -_LOG_LIMIT, _LOG_LIMIT)
        L = np.column_stack([np.zeros(K), -log_r])
        return scaled_gain(M, L), L
    L = _osborne(M) if logd is None else _normalise(np.asarray(logd, dtype=float).reshape(K, m))
    if accurate:
        out = [_bfgs(M[k], L[k]) for k in range(K)]
        L = np.array([x for x, _ in out])
        return np.array([v for _, v in out]), L
    return _descend(M, L)


def _normalise(L: np.ndarray) -> np.ndarray:
    return np.clip(L - L[:, :1], -_LOG_LIMIT, _LOG_LIMIT)


def _osborne(M: np.ndarray) -> np.ndarray:
    """Log-scalings that balance the off-diagonal row and column sums of ``|M|`` (Osborne 1960)."""
    A = np.abs(M).copy()
    K, m, _ = A.shape
    idx = np.arange(m)
    A[:, idx, idx] = 0.0
    L = np.zeros((K, m))
    tiny = 1e-300
    for _ in range(_OSBORNE_SWEEPS):
        for i in range(m):
            d = np.exp(L)
            row = np.sum(A[:, i, :] / d, axis=1) * d[:, i]
            col = np.sum(A[:, :, i] * d, axis=1) / d[:, i]
            L[:, i] += 0.5 * (np.log(col + tiny) - np.log(row + tiny)) * ((row > tiny) & (col > tiny))
    return _normalise(L)


def _value_and_gradient(M: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sigma_max`` of the scaled stack and the gradient of its log in ``L``."""
    U, s, Vh = np.linalg.svd(_scale(M, L))
    u, v = U[:, :, 0], Vh[:, 0, :]
    g = np.abs(u) ** 2 - np.abs(v) ** 2
    g[:, 0] = 0.0
    return s[:, 0], g


def _descend(M: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched gradient descent on ``log sigma_max`` with a backtracking step per matrix."""
    f, g = _value_and_gradient(M, L)
    step = np.ones(L.shape[0])
    for _ in range(_GRID_STEPS):
        trial = _normalise(L - step[:, None] * g)
        f_trial, g_trial = _value_and_gradient(M, trial)
        better = f_trial < f
        L = np.where(better[:, None], trial, L)
        f = np.where(better, f_trial, f)
        g = np.where(better[:, None], g_trial, g)
        step = np.where(better, 2.0 * step, 0.25 * step)
        if np.all(step < 1e-12):
            break
    # The identity is one admissible scaling: the bound is never above sigma_max(M).
    plain = np.linalg.svd(M, compute_uv=False)[:, 0]
    worse = plain < f
    return np.where(worse, plain, f), np.where(worse[:, None], 0.0, L)


def _bfgs(M: np.ndarray, L0: np.ndarray) -> tuple[np.ndarray, float]:
    """BFGS on ``log sigma_max(e^L M e^-L)`` over ``L[1:]`` (``L[0] = 0``) from ``L0``."""
    from scipy import optimize  # imported on first use: keeps ``import bench`` light
    M1 = M[None]

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        L = np.concatenate([[0.0], np.clip(x, -_LOG_LIMIT, _LOG_LIMIT)])[None]
        f, g = _value_and_gradient(M1, L)
        return float(np.log(f[0])), g[0, 1:]

    x0 = (L0 - L0[0])[1:]
    res = optimize.minimize(fun, x0, jac=True, method="BFGS", options={"gtol": 1e-10, "maxiter": 200})
    candidates = [x0, np.clip(res.x, -_LOG_LIMIT, _LOG_LIMIT), np.zeros_like(x0)]
    values = [scaled_gain(M1, np.concatenate([[0.0], x])[None])[0] for x in candidates]
    k = int(np.argmin(values))
    return np.concatenate([[0.0], candidates[k]]), float(values[k])


def spectral_radius(M: np.ndarray) -> np.ndarray:
    """Largest eigenvalue modulus of each matrix of a stack (K, m, m); closed form for 2 x 2."""
    if M.shape[-1] == 2:
        tr = M[:, 0, 0] + M[:, 1, 1]
        det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
        disc = np.sqrt(tr * tr - 4.0 * det)
        return np.maximum(np.abs(tr + disc), np.abs(tr - disc)) / 2.0
    return np.max(np.abs(np.linalg.eigvals(M)), axis=-1)


def mu_lower(M: np.ndarray, logd: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """A lower bound ``rho(Q M)`` on ``mu(M)`` and its diagonal unitary ``Q`` (as the vector of its diagonal).

    Parameters
    ----------
    M : numpy.ndarray
        Complex square matrix (m, m).
    logd : numpy.ndarray, optional
        Log-scalings of the upper bound at ``M`` (`mu_upper`): its singular vectors start the search.

    Returns
    -------
    value : float
        ``rho(Q M) <= mu(M)``.
    q : numpy.ndarray
        The diagonal of ``Q`` (unit moduli, ``q[0] = 1``).

    Notes
    -----
    At the optimal scaling with ``sigma_max`` simple, ``|u_i| = |v_i|`` and ``Q = diag(v_i / u_i)``
    gives ``Q M~ v = sigma_max v`` for ``M~ = D M D^-1``, so ``rho(Q M) = rho(Q M~) = mu``. From that
    start: the power iteration of Packard, Fan & Doyle (Proc. 27th IEEE CDC, 1988; Packard & Doyle
    1993, Sec. 9) for complex scalar blocks, then a local maximisation of ``rho(Q M)`` over the phases.
    """
    M = np.asarray(M, dtype=complex)
    m = M.shape[0]
    if m == 1:
        return float(abs(M[0, 0])), np.ones(1, dtype=complex)
    # The power iteration finds a local maximum of rho(Q M): it starts from the given scaling, the
    # identity and the Osborne balancing, and the best phases found are polished.
    starts = [np.zeros(m), _osborne(M[None])[0]]
    if logd is not None:
        starts.insert(0, np.asarray(logd, dtype=float))
    theta = np.concatenate([_power_phases(M, L) for L in starts])
    values = spectral_radius(np.exp(1j * theta)[:, :, None] * M[None])
    best = theta[int(np.argmax(values))][1:]
    best, value = _polish(M, best)
    return value, np.exp(1j * np.concatenate([[0.0], best]))


def _power_phases(M: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Phases ``theta`` (rows, ``theta[:, 0] = 0``) of the candidates ``Q = diag(e^{j theta})`` met by the
    power iteration started from the singular vectors of ``D M D^-1``, ``D = diag(e^L)``."""
    d = np.exp(L)
    Mt = d[:, None] * M / d[None, :]
    U, _, Vh = np.linalg.svd(Mt)
    a, b = U[:, 0], Vh[0].conj()
    phases = [np.angle(b) - np.angle(a)]
    # Power iteration: beta a = M~ b, z_i = a_i |w_i| / |a_i|, beta w = M~^H z, b_i = w_i |a_i| / |w_i|.
    w = a.copy()
    for _ in range(_POWER_STEPS):
        a = Mt @ b
        na = np.linalg.norm(a)
        if na == 0.0:
            break
        a /= na
        z = _phase(a) * np.abs(w)
        w = Mt.conj().T @ z
        nw = np.linalg.norm(w)
        if nw == 0.0:
            break
        w /= nw
        b = _phase(w) * np.abs(a)
        phases.append(np.angle(b) - np.angle(a))
    return np.array([p - p[0] for p in phases])


def _phase(x: np.ndarray) -> np.ndarray:
    mag = np.abs(x)
    return np.where(mag > 0, x / np.where(mag > 0, mag, 1.0), 1.0)


def _polish(M: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, float]:
    """Local maximisation of ``rho(diag(1, e^{j theta}) M)`` from ``theta`` (Brent in one angle, else
    Nelder-Mead); returns the better of the start and the result."""
    from scipy import optimize  # imported on first use: keeps ``import bench`` light
    def rho(t: np.ndarray) -> float:
        q = np.exp(1j * np.concatenate([[0.0], np.atleast_1d(t)]))
        return float(spectral_radius((q[:, None] * M)[None])[0])

    start = rho(theta)
    if theta.size == 1:
        t0 = float(theta[0])
        res = optimize.minimize_scalar(lambda t: -rho(np.array([t])), bounds=(t0 - 0.5, t0 + 0.5),
                                       method="bounded", options={"xatol": 1e-12})
        x = np.array([res.x])
    else:
        res = optimize.minimize(lambda t: -rho(t), theta, method="Nelder-Mead",
                                options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 200 * theta.size})
        x = res.x
    value = rho(x)
    return (x, value) if value > start else (theta, start)
