"""Random MIMO closed loops and independent references for the multiloop disk margin.

Shared by ``tests/test_multiloop_random.py`` (a small subset) and ``benchmarks/multiloop_accuracy.py``
(the full run). The loops are random discrete plants closed by their LQG controllers
(`bench.kernel.lqg_solution`), detuned per input; the sensitivity is the closed loop's input
sensitivity ``S_i`` (`bench.kernel.scoring.input_sensitivity`). The references use numpy, scipy and
slycot only, never `bench.kernel.margins`, `bench.kernel.mu` or `bench.kernel.lti`:

- `unstructured_alpha`: ``1 / ||S + (sigma-1)/2 I||_inf`` by slycot's ``ab13dd``;
- `reference_sup_mu`: the largest D-scaled upper bound of ``mu`` (slycot's ``ab13md``, one complex
  scalar per channel) over a dense frequency grid, refined by bounded Brent at its largest peaks, with
  ``S(e^{j theta})`` evaluated by dense linear solves (`frequency_response`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.optimize

import problems
from bench.kernel.closed_loop import interconnect
from bench.kernel.controller import Controller
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import input_sensitivity

#: Seed of the family the test (its first loops) and the benchmark (all of them) draw.
SEED = 0
#: The kinds of loop `random_loop` draws, cycled by index (see `loop_case`):
#:
#: - ``generic``: a random plant (spectral radius 0.6..1.15) with dense ``B``, ``C``;
#: - ``lightly-damped``: resonant plant modes of modulus 0.99..0.999 at angles spread over (0, pi),
#:   weakly weighted so the controller leaves them lightly damped; half of these loops are also
#:   pushed to a closed-loop spectral radius in [0.99, 0.999] by a common gain factor;
#: - ``repeated-modes``: one 2 x 2 mode repeated ``k > m`` times: at least ``k - m`` copies are
#:   neither controllable nor observable, so the closed loop keeps that eigenvalue at least
#:   ``2 (k - m)`` times whatever the controller;
#: - ``repeated-plant``: one mode repeated ``2 <= k <= m`` times (the controller moves it);
#: - ``decoupled``: a block-diagonal plant, one SISO block per channel, the same mode in every block;
#:   half of them weakly coupled (off-block ``B``, ``C`` entries 1e-4..1e-2 relative). Uncoupled,
#:   ``S`` is diagonal and ``mu`` equals the largest singular value: the identity scaling is optimal.
KINDS = ("generic", "lightly-damped", "repeated-modes", "repeated-plant", "decoupled")
#: Sample times cycled by index: the margin's frequencies are in rad/s, ``theta / dt``.
SAMPLE_TIMES = (1.0, 0.1, 0.02)
#: Loops are kept only below this closed-loop spectral radius.
MAX_SPECTRAL_RADIUS = 0.9995
#: Plant orders drawn (closed-loop order twice this: the LQG controller is of full order).
PLANT_ORDERS = (2, 30)

_CHUNK = 128  # frequencies per batched dense solve


@dataclass(frozen=True)
class RandomLoop:
    """One random closed loop: the realisation of its input sensitivity and how it was drawn.

    Attributes
    ----------
    index : int
        Position in the family (`random_loop` of ``(seed, index)`` rebuilds it).
    kind : str
        One of `KINDS`.
    m : int
        Number of inputs (= outputs) of the plant: ``S`` is ``m x m``.
    A, B, C, D : numpy.ndarray
        Realisation of ``S_i`` (closed-loop order ``A.shape[0]``).
    dt : float
        Sample time.
    spectral_radius : float
        Largest closed-loop pole modulus.
    """

    index: int
    kind: str
    m: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    spectral_radius: float

    @property
    def order(self) -> int:
        """Closed-loop order."""
        return int(self.A.shape[0])

    @property
    def realisation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C, D)`` of ``S_i``."""
        return self.A, self.B, self.C, self.D


def loop_case(index: int) -> tuple[int, str]:
    """``(m, kind)`` of loop ``index``: ``m`` cycles through 2, 3, 4 and the kind through `KINDS`,
    so every fifteen consecutive loops hold each pair once."""
    return (2, 3, 4)[index % 3], KINDS[(index // 3) % len(KINDS)]


def _orthogonal(rng: np.random.Generator, n: int) -> np.ndarray:
    Q, R = np.linalg.qr(rng.standard_normal((n, n)))
    return Q * np.sign(np.diag(R))


def _rotation(radius: float, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return radius * np.array([[c, -s], [s, c]])


def _random_stable_block(rng: np.random.Generator, n: int, low: float, high: float) -> np.ndarray:
    A = rng.standard_normal((n, n))
    return A * (rng.uniform(low, high) / max(abs(np.linalg.eigvals(A)))) if n else A


def _block_diagonal(blocks: list[np.ndarray]) -> np.ndarray:
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    out = np.zeros((rows, cols))
    i = j = 0
    for b in blocks:
        out[i:i + b.shape[0], j:j + b.shape[1]] = b
        i, j = i + b.shape[0], j + b.shape[1]
    return out


def _plant(rng: np.random.Generator, kind: str, n: int, m: int) -> tuple[np.ndarray, ...]:
    """``(A, B, C, Q)`` of a plant of the given kind, in a random orthogonal basis of its state;
    ``Q`` is the state weight (and the process noise covariance)."""
    weights = np.ones(n)
    B, C = rng.standard_normal((n, m)), rng.standard_normal((m, n))
    mode = _rotation(rng.uniform(0.85, 0.995), rng.uniform(0.05, np.pi - 0.05))
    if kind == "generic":
        A = _random_stable_block(rng, n, 0.6, 1.15)
    elif kind == "lightly-damped":
        k = int(rng.integers(1, max(1, (n - 1) // 3) + 1))
        angles = (np.arange(k) + rng.uniform(0.1, 0.9, k)) * (np.pi / k)
        rest = n - 2 * k
        A = _block_diagonal([_random_stable_block(rng, rest, 0.5, 1.1)]
                            + [_rotation(rng.uniform(0.99, 0.999), a) for a in angles])
        weights[rest:] = 10.0 ** rng.uniform(-4.0, 0.0)
    elif kind in ("repeated-modes", "repeated-plant"):
        k = int(rng.integers(m + 1, m + 3)) if kind == "repeated-modes" else int(rng.integers(2, m + 1))
        k = max(1, min(k, (n - 2) // 2))
        A = _block_diagonal([_random_stable_block(rng, n - 2 * k, 0.5, 1.1)] + [mode] * k)
    else:
        sizes = 2 + rng.multinomial(n - 2 * m, np.ones(m) / m)
        A = _block_diagonal([_block_diagonal([mode, _random_stable_block(rng, s - 2, 0.5, 1.1)]) for s in sizes])
        B = _block_diagonal([rng.standard_normal((s, 1)) for s in sizes])
        C = _block_diagonal([rng.standard_normal((1, s)) for s in sizes])
        if rng.uniform() < 0.5:
            eps = 10.0 ** rng.uniform(-4.0, -2.0)
            B += eps * (B == 0) * rng.standard_normal(B.shape)
            C += eps * (C == 0) * rng.standard_normal(C.shape)
    T = _orthogonal(rng, n)
    Q = (T * weights) @ T.T
    return T @ A @ T.T, T @ B, C @ T.T, 0.5 * (Q + Q.T)


def _closed_loop(p: problems.Problem, gains: np.ndarray):
    K = lqg_solution(p).controller
    K = Controller(AK=K.AK, BK=K.BK, CK=gains[:, None] * K.CK, DK=K.DK, dt=p.Ts)
    return interconnect(p.A, p.B, p.Bw, p.C, p.D, K)


def random_loop(seed: int, index: int) -> RandomLoop:
    """Loop ``index`` of the family of ``seed``: a random stable closed loop of the kind `loop_case` gives.

    Parameters
    ----------
    seed : int
        Seed of the family; each loop draws from ``numpy.random.default_rng([seed, index])``, so a
        subset is built without the loops before it.
    index : int
        Position in the family.

    Returns
    -------
    RandomLoop
        A loop with closed-loop spectral radius below `MAX_SPECTRAL_RADIUS`.

    Notes
    -----
    The plant ``(A, B, C)`` (see `KINDS`) has ``m`` inputs and outputs and ``Bw = I``; the LQG weights
    are ``Q = W`` (identity, or weak on the resonant modes of the lightly damped kind), ``R = r I`` and
    ``V = v I`` (``r``, ``v`` log-uniform). The controller's gains are detuned by a random factor per
    input in [0.4, 1.6]. Draws that are not stable (or fail to pose) are redrawn from the same generator.
    """
    m, kind = loop_case(index)
    rng = np.random.default_rng([seed, index])
    dt = SAMPLE_TIMES[(index // (3 * len(KINDS))) % len(SAMPLE_TIMES)]
    low, high = PLANT_ORDERS
    minimum = {"generic": low, "lightly-damped": 3, "repeated-modes": 2 * m + 4, "repeated-plant": 6,
               "decoupled": 2 * m}[kind]
    while True:
        n = int(rng.integers(minimum, high + 1))
        A, B, C, Q = _plant(rng, kind, n, m)
        try:
            p = problems.Problem(name="random", A=A, B=B, Bw=np.eye(n), C=C, Q=Q,
                                 R=10.0 ** rng.uniform(-1.5, 0.7) * np.eye(m), W=Q,
                                 V=10.0 ** rng.uniform(-2.0, 0.0) * np.eye(m), Ts=dt)
            gains = rng.uniform(0.4, 1.6, m)
            cl = _closed_loop(p, gains)
            if kind == "lightly-damped" and rng.uniform() < 0.5:
                cl = _near_instability(p, gains, rng.uniform(0.99, 0.999)) or cl
        except Exception:  # noqa: BLE001 - an ill-posed draw is redrawn
            continue
        radius = cl.spectral_radius()
        if radius < MAX_SPECTRAL_RADIUS:
            A_s, B_s, C_s, D_s = input_sensitivity(cl)
            return RandomLoop(index, kind, m, A_s, B_s, C_s, D_s, dt, radius)


def _near_instability(p: problems.Problem, gains: np.ndarray, target: float):
    """The closed loop with ``gains`` scaled by the factor (bisected in [1, 20]) that puts its
    spectral radius just below ``target``; ``None`` when no factor in that range reaches it."""
    lo, hi = 1.0, 20.0
    if _closed_loop(p, gains).spectral_radius() >= target or _closed_loop(p, hi * gains).spectral_radius() < target:
        return None
    for _ in range(60):
        mid = np.sqrt(lo * hi)
        if _closed_loop(p, mid * gains).spectral_radius() < target:
            lo = mid
        else:
            hi = mid
    return _closed_loop(p, lo * gains)


def random_loops(count: int, seed: int) -> list[RandomLoop]:
    """Loops ``0 .. count - 1`` of the family of ``seed`` (see `random_loop`)."""
    return [random_loop(seed, i) for i in range(count)]


def frequency_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                       theta: np.ndarray) -> np.ndarray:
    """``C (e^{j theta} I - A)^-1 B + D`` by dense linear solves, shape ``(len(theta), p, m)``."""
    z = np.exp(1j * np.atleast_1d(np.asarray(theta, dtype=float)))
    n = A.shape[0]
    out = np.empty((z.size, C.shape[0], B.shape[1]), dtype=complex)
    for i in range(0, z.size, _CHUNK):
        zz = z[i:i + _CHUNK]
        X = np.linalg.solve(zz[:, None, None] * np.eye(n) - A, np.broadcast_to(B, (zz.size, *B.shape)))
        out[i:i + _CHUNK] = C @ X + D
    return out


def shifted(D: np.ndarray, skew: float = 0.0) -> np.ndarray:
    """The feedthrough of ``M = S + (sigma - 1)/2 I`` (``sigma = skew``)."""
    return D + 0.5 * (skew - 1.0) * np.eye(D.shape[0])


def unstructured_alpha(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, *, skew: float = 0.0,
                       tol: float = 1e-12) -> tuple[float, float]:
    """``1 / ||S + (sigma-1)/2 I||_inf`` by slycot's ``ab13dd`` (discrete time), and the peak's angle.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        Realisation of ``S`` (stable, discrete time).
    skew : float
        Disk skew sigma.
    tol : float
        ``ab13dd``'s relative tolerance.

    Returns
    -------
    alpha : float
        ``1 / g`` for ``ab13dd``'s peak gain ``g``.
    theta : float
        Angle (rad per sample) of the peak.

    Notes
    -----
    ``ab13dd`` returns a gain it evaluated at one frequency, after finding no unit-circle eigenvalue of
    the symplectic pencil at ``(1 + tol) g``: ``g <= ||M||_inf <= (1 + tol) g``. So ``alpha`` is at or
    above the true unstructured margin, by at most ``tol`` relative.
    """
    import slycot

    n, m = A.shape[0], B.shape[1]
    g, theta = slycot.ab13dd("D", "I", "N", "D", n, m, C.shape[0], A, np.eye(n), B, C, shifted(D, skew), tol)
    return 1.0 / float(g), float(theta)


def mu_upper_bound(M: np.ndarray) -> float:
    """Upper bound of ``mu`` of ``M`` for ``m`` complex scalars by slycot's ``ab13md``.

    Parameters
    ----------
    M : numpy.ndarray
        Complex ``m x m`` matrix.

    Returns
    -------
    float
        The bound (Fan, Tits & Doyle): with no real blocks, the optimal constant D-scaling
        ``min_D sigma_max(D M D^-1)``.

    Notes
    -----
    ``ab13md`` stops at its internal threshold ``100 sqrt(eps)`` (about 1.5e-6): against a multi-start
    Nelder-Mead over the scalings it was measured within 3e-9 relative on 2 x 2 matrices and up to 1.7e-6
    above on badly scaled 3 x 3 and 4 x 4 ones (about 1e-12 on well scaled ones); at the peaks of the
    weakly coupled loops of the ``decoupled`` kind, up to 8.4e-7 (3 x 3) and 1.1e-6 (4 x 4) above a
    Nelder-Mead polish started from its own scaling. Always a cold start:
    its warm start (``x`` from a previous call) from a matrix that is not close stopped it up to 7e-4
    above the optimum on random 3 x 3 matrices.
    """
    import slycot

    ones = np.ones(M.shape[0], dtype=int)
    return float(slycot.ab13md(M, ones, 2 * ones)[0])


def balanced_upper_bound(M: np.ndarray, sweeps: int = 12) -> np.ndarray:
    """A cheap upper bound of ``mu`` of each matrix of ``M`` (shape ``(K, m, m)``): ``sigma_max(D M D^-1)``
    with ``D`` from Osborne balancing of ``|M|`` (any positive diagonal ``D`` gives an upper bound), or
    ``sigma_max(M)`` where smaller."""
    a = np.abs(M) ** 2
    idx = np.arange(M.shape[-1])
    a[:, idx, idx] = 0.0
    d = np.ones(M.shape[:2])
    for _ in range(sweeps):
        for i in idx:
            row = (a[:, i, :] * (d[:, i, None] / d) ** 2).sum(axis=1)
            col = (a[:, :, i] * (d / d[:, i, None]) ** 2).sum(axis=1)
            ok = (row > 0) & (col > 0)
            d[ok, i] *= (col[ok] / row[ok]) ** 0.25
    scaled = d[:, :, None] * M / d[:, None, :]
    return np.minimum(np.linalg.norm(scaled, 2, axis=(1, 2)), np.linalg.norm(M, 2, axis=(1, 2)))


@dataclass(frozen=True)
class MuReference:
    """The reference's ``sup_theta`` of the D-scaled bound of ``mu``.

    Attributes
    ----------
    value : float
        The largest ``ab13md`` bound found (on the grid and by the refinement).
    theta : float
        Its angle (rad per sample); the frequency in rad/s is ``theta / dt``.
    grid_points : int
        Size of the frequency grid.
    calls : int
        ``ab13md`` calls made.
    ab13md_seconds : float
        Time spent inside those calls.
    seconds : float
        Time taken in all.
    """

    value: float
    theta: float
    grid_points: int
    calls: int
    ab13md_seconds: float
    seconds: float

    @property
    def alpha(self) -> float:
        """``1 / value``: for up to three channels (``mu`` equals its D-scaled bound) the margin ``alpha*``."""
        return 1.0 / self.value


def frequency_grid(A: np.ndarray, points: int) -> np.ndarray:
    """Angles in ``[0, pi]``: ``points`` uniform ones and, for each pole ``r e^{j phi}``, ``|phi|`` and
    ``|phi| +- k (1 - r)`` for ``k`` in 0.5, 1, 2 (a resonance's half width is about ``1 - r``)."""
    poles = np.linalg.eigvals(A)
    phi, width = np.abs(np.angle(poles)), np.maximum(1.0 - np.abs(poles), 1e-9)
    extra = [phi] + [phi + s * k * width for k in (0.5, 1.0, 2.0) for s in (-1.0, 1.0)]
    theta = np.concatenate([np.linspace(0.0, np.pi, points), *extra])
    return np.unique(np.clip(theta, 0.0, np.pi))


def reference_sup_mu(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, *, skew: float = 0.0,
                     points: int = 2000, peaks: int = 4, fraction: float = 0.9,
                     xatol: float = 1e-10) -> MuReference:
    """``sup_theta`` of slycot's D-scaled upper bound of ``mu(S(e^{j theta}) + (sigma-1)/2 I)``.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        Realisation of the square, stable, discrete-time ``S``.
    skew : float
        Disk skew sigma.
    points : int
        Uniform grid points in ``[0, pi]`` (`frequency_grid` adds the poles' angles).
    peaks : int
        Largest grid peaks refined by bounded Brent in ``theta``.
    fraction : float
        Only peaks at least this fraction of the grid's largest are refined.
    xatol : float
        Brent's tolerance in ``theta``.

    Returns
    -------
    MuReference

    Notes
    -----
    ``ab13md`` is called at a grid point only where `balanced_upper_bound` (itself an upper bound of
    the D-scaled bound) reaches ``fraction`` of the largest ``ab13md`` value found so far, the points
    taken in decreasing order of that cheap bound. A point skipped is below ``fraction`` of the grid's
    largest ``ab13md`` value (up to ``ab13md``'s own accuracy, see `mu_upper_bound`), so the grid's
    maximum, and each of its local maxima at or above that fraction, are those of ``ab13md`` on the
    whole grid.
    """
    start = time.perf_counter()
    Dm = shifted(D, skew)
    theta = frequency_grid(A, points)
    M = frequency_response(A, B, C, Dm, theta)
    cheap = balanced_upper_bound(M)
    values = np.full(theta.size, -np.inf)
    best, calls, inside = 0.0, 0, 0.0
    for k in np.argsort(-cheap):
        if cheap[k] < fraction * best:
            break
        tic = time.perf_counter()
        values[k] = mu_upper_bound(M[k])
        inside += time.perf_counter() - tic
        calls += 1
        best = max(best, values[k])
    left = np.concatenate([[-np.inf], values[:-1]])
    right = np.concatenate([values[1:], [-np.inf]])
    top = np.nonzero((values >= left) & (values >= right) & (values >= fraction * best))[0]
    top = top[np.argsort(-values[top])][:peaks]
    k_best = int(np.argmax(values))
    result = [float(values[k_best]), float(theta[k_best])]

    def negative(t: float) -> float:
        nonlocal calls, inside
        G = frequency_response(A, B, C, Dm, [t])[0]
        tic = time.perf_counter()
        value = mu_upper_bound(G)
        inside += time.perf_counter() - tic
        calls += 1
        if value > result[0]:
            result[:] = [value, t]
        return -value

    for k in top:
        lo, hi = theta[max(k - 1, 0)], theta[min(k + 1, theta.size - 1)]
        if hi > lo:
            scipy.optimize.minimize_scalar(negative, bounds=(lo, hi), method="bounded", options={"xatol": xatol})
    return MuReference(result[0], result[1], int(theta.size), calls, inside, time.perf_counter() - start)


def destabilises(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, theta: float,
                 perturbation: np.ndarray, *, skew: float = 0.0) -> float:
    """``|det(I - M Delta)| / (1 + ||M Delta||)`` at angle ``theta`` for ``Delta = diag(perturbation)``,
    ``M = S + (sigma-1)/2 I``: 0 for a destabilising perturbation."""
    M = frequency_response(A, B, C, shifted(D, skew), [theta])[0]
    MD = M @ np.diag(np.asarray(perturbation, dtype=complex))
    return float(abs(np.linalg.det(np.eye(M.shape[0]) - MD)) / (1.0 + np.linalg.norm(MD, 2)))
