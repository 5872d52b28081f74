"""Scores against a whole input-perturbation set, not the plants a search happened to sample.

The seed's perturbation (Section III-C) multiplies plant input ``i`` by ``Delta_i = 1 + delta_i``,
``delta_i ~ U[-b_i, b_i]`` independent per channel, constant over an episode. Its support is the box
``G = prod_i [1 - b_i, 1 + b_i]``. For a controller this module computes

- ``stable``: the loop is stable for every gain in ``G``.
  *One input*: exact, from the exact classical gain margins (`bench.kernel.margins.classical_margins`):
  the stabilising real gains around 1 form the open interval ``(gain_low, gain_high)``, so the
  loop is stable over ``G`` iff ``gain_low < 1 - b`` and ``1 + b < gain_high``.
  *Several inputs*: certified from above by the multiloop disk margin of ``diag(b) (S_i - I)``
  (the complementary sensitivity at the plant input scaled by the levels): if its structured singular
  value is below 1 at every frequency (`bench.kernel.margins.multiloop_disk_margin`, a certified
  bound), the loop is stable for every complex ``|delta_i| <= b_i``, real gains in ``G`` included.
  Otherwise the loop's spectral radius is evaluated on the ``3^m`` grid of ``G`` (vertices, edge and
  face midpoints, centre) and the cost at the quadrature nodes: an unstable point proves
  instability (``False``); if none is found the answer is ``None`` (undetermined) and
  `SupportScores.certificate` says so.
- ``cost_expected``: ``E J(Delta)`` over the uniform distribution on ``G``, ``inf`` unless stable over
  ``G``. One input: adaptive Gauss-Kronrod quadrature (`scipy.integrate.quad`) to a relative error
  estimate of `RTOL`. Several inputs: tensor Gauss-Legendre rules of 8, 16, 32, ... points per channel,
  refined until two successive rules agree to `RTOL` (at most `MAX_NODES` cost evaluations); the
  achieved agreement is `SupportScores.tolerance`. ``J`` is analytic on ``G`` when the loop is stable
  over it, so both converge fast.
- ``cost_worst``: ``max J(Delta)`` over ``G``: the largest cost on a grid (Chebyshev points for one input,
  the tensor nodes and vertices for several), refined by a bounded local maximisation from the best
  grid point; a local maximum, exact to ``1e-9`` in the gain, global over the grid's resolution.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError
from bench.kernel.margins import multiloop_disk_margin
from bench.kernel.scoring import (
    Scores,
    exact_cost,
    input_sensitivity,
    perturbed_loop,
    score,
)

#: Relative tolerance of ``cost_expected`` (quadrature error estimate, or agreement of successive rules).
RTOL = 1e-6
#: Largest number of cost evaluations of the tensor rule (several inputs).
MAX_NODES = 4096
#: Chebyshev grid of one input's ``cost_worst`` search.
_WORST_GRID = 33


@dataclass(frozen=True)
class SupportScores:
    """A controller's scores over the perturbation support ``G = prod [1 - b_i, 1 + b_i]``.

    Attributes
    ----------
    levels : tuple of float
        ``b_i`` per input channel.
    stable : bool or None
        Stable for every gain in ``G``; None when neither certified nor disproved (several inputs).
    certificate : str
        How ``stable`` was decided.
    cost_expected, cost_worst : float
        Expected and largest exact LQG cost over ``G`` (``inf`` when not stable over ``G``; the
        expectation is still computed when ``stable`` is None, over the quadrature nodes).
    worst_gains : tuple of float
        Where ``cost_worst`` occurs (or the destabilising gains found).
    tolerance : float
        Achieved relative accuracy of ``cost_expected`` (``<= RTOL`` unless the node budget ran out).
    evaluations : int
        Exact cost evaluations spent.
    """

    levels: tuple[float, ...]
    stable: bool | None
    certificate: str
    cost_expected: float
    cost_worst: float
    worst_gains: tuple[float, ...]
    tolerance: float
    evaluations: int


def support_scores(problem: "Problem", controller: Controller, levels: float | tuple[float, ...],  # noqa: F821
                   nominal: Scores | None = None) -> SupportScores:
    """Score ``controller`` on ``problem`` over the input-gain box ``prod [1 - b_i, 1 + b_i]``.

    Parameters
    ----------
    problem : problems.Problem
    controller : Controller
    levels : float or tuple of float
        ``b`` (every channel) or one ``b_i`` per input channel, each in ``[0, 1)``.
    nominal : Scores, optional
        ``score(problem, controller)`` when already computed (its gain margins and stability are used).

    Returns
    -------
    SupportScores

    Raises
    ------
    InvalidDataError
        If the levels are not in ``[0, 1)`` or their count is neither 1 nor the number of inputs.

    Examples
    --------
    >>> import problems
    >>> from bench.kernel.lqg_solution import lqg_solution
    >>> p = problems.get("doyle")
    >>> s = support_scores(p, lqg_solution(p).controller, 0.1)  # LQG's gain margins are [0.98, 1.0007]
    >>> s.stable, s.cost_expected
    (False, inf)
    """
    m = problem.n_inputs
    b = np.array(levels if np.ndim(levels) else [levels] * m, dtype=float).reshape(-1)
    if b.size == 1 and m > 1:
        b = np.full(m, b[0])
    if b.size != m:
        raise InvalidDataError("levels", f"gives {b.size} levels; the plant has {m} inputs")
    if not np.all((b >= 0) & (b < 1)):
        raise InvalidDataError("levels", f"must lie in [0, 1), got {b.tolist()}")
    if m == 1:
        return _one_input(problem, controller, float(b[0]), nominal or score(problem, controller))
    return _several_inputs(problem, controller, b, nominal)


class _Cost:
    """``J(Delta)`` with a count of evaluations."""

    def __init__(self, problem: "Problem", controller: Controller) -> None:  # noqa: F821
        self.problem, self.controller, self.count = problem, controller, 0

    def __call__(self, gains: np.ndarray) -> float:
        self.count += 1
        return exact_cost(self.problem, self.controller, input_gain=np.atleast_1d(gains))


def _one_input(problem: "Problem", controller: Controller, b: float,  # noqa: F821
               nominal: Scores) -> SupportScores:
    from scipy import integrate, optimize  # imported on first use: keeps ``import bench`` light
    levels = (b,)
    if not nominal.stable:
        return SupportScores(levels, False, "nominal loop unstable", math.inf, math.inf, (1.0,), 0.0, 0)
    low, high = nominal.gain_margin_low, nominal.gain_margin_high
    if b == 0.0:
        return SupportScores(levels, True, "nominal (b = 0)", nominal.cost, nominal.cost, (1.0,), 0.0, 0)
    if not (low < 1.0 - b and 1.0 + b < high):
        edge = high if high <= 1.0 + b else low
        return SupportScores(levels, False, f"gain margins [{low:.6g}, {high:.6g}] do not contain the support",
                             math.inf, math.inf, (float(edge),), 0.0, 0)
    J = _Cost(problem, controller)
    integral, error = integrate.quad(lambda g: J(np.array([g])), 1.0 - b, 1.0 + b, epsabs=0.0,
                                     epsrel=RTOL, limit=200)
    expected = integral / (2.0 * b)
    grid = 1.0 + b * np.cos(np.linspace(0.0, np.pi, _WORST_GRID))  # Chebyshev points, ends included
    values = np.array([J(np.array([g])) for g in grid])
    k = int(np.argmax(values))
    worst, where = float(values[k]), float(grid[k])
    lo, hi = grid[min(k + 1, grid.size - 1)], grid[max(k - 1, 0)]  # the grid descends
    if hi > lo:
        res = optimize.minimize_scalar(lambda g: -J(np.array([g])), bounds=(lo, hi), method="bounded",
                                       options={"xatol": 1e-9})
        if -res.fun > worst:
            worst, where = float(-res.fun), float(res.x)
    return SupportScores(levels, True, "exact gain margins", float(expected), worst, (where,),
                         float(abs(error) / max(abs(integral), 1e-300)), J.count)


def _spectral_radius(problem: "Problem", controller: Controller, gains: np.ndarray) -> float:  # noqa: F821
    Acl = perturbed_loop(problem, controller, gains).Acl
    return float(np.max(np.abs(np.linalg.eigvals(Acl)))) if Acl.size else 0.0


def _several_inputs(problem: "Problem", controller: Controller, b: np.ndarray,  # noqa: F821
                    nominal: Scores | None) -> SupportScores:
    from scipy import optimize  # imported on first use: keeps ``import bench`` light
    levels = tuple(float(x) for x in b)
    m = b.size
    stable = nominal.stable if nominal is not None else _spectral_radius(problem, controller, np.ones(m)) < 1.0
    if not stable:
        return SupportScores(levels, False, "nominal loop unstable", math.inf, math.inf, (1.0,) * m, 0.0, 0)
    if not np.any(b):
        c = nominal.cost if nominal is not None else exact_cost(problem, controller)
        return SupportScores(levels, True, "nominal (b = 0)", c, c, (1.0,) * m, 0.0, 0)
    # mu(diag(b) (S_i - I)) < 1 at every frequency: stable for every complex |delta_i| <= b_i.
    A, B, C, D = input_sensitivity(perturbed_loop(problem, controller, None))
    mu = multiloop_disk_margin(A, B, b[:, None] * C, b[:, None] * (D - np.eye(m)), problem.Ts, skew=1.0)
    certified = mu.alpha > 1.0
    J = _Cost(problem, controller)
    stable: bool | None = True if certified else None
    certificate = (f"certified: multiloop disk margin of diag(b)(S_i - I) is {mu.alpha:.6g} > 1" if certified
                   else f"undetermined: multiloop disk margin of diag(b)(S_i - I) is {mu.alpha:.6g} <= 1 and no "
                        f"destabilising gain was found")
    corners = np.array(list(itertools.product(*[(1.0 - bi, 1.0, 1.0 + bi) for bi in b])))
    if not certified:
        for g in corners:
            if _spectral_radius(problem, controller, g) >= 1.0:
                return SupportScores(levels, False, f"unstable at input gains {np.round(g, 6).tolist()}",
                                     math.inf, math.inf, tuple(float(x) for x in g), 0.0, J.count)
    expected, tolerance, nodes, values = _tensor_expectation(J, b)
    if not np.all(np.isfinite(values)):
        g = nodes[int(np.argmax(~np.isfinite(values)))]
        return SupportScores(levels, False, f"unstable at input gains {np.round(g, 6).tolist()}",
                             math.inf, math.inf, tuple(float(x) for x in g), tolerance, J.count)
    candidates = np.vstack([nodes, corners])
    cvals = np.concatenate([values, [J(g) for g in corners]])
    k = int(np.argmax(cvals))
    worst, where = float(cvals[k]), candidates[k]
    bounds = list(zip(1.0 - b, 1.0 + b))
    res = optimize.minimize(lambda g: -J(g), where, method="L-BFGS-B", bounds=bounds,
                            options={"maxiter": 50})
    if np.isfinite(res.fun) and -res.fun > worst:
        worst, where = float(-res.fun), res.x
    return SupportScores(levels, stable, certificate, expected, worst, tuple(float(x) for x in where), tolerance,
                         J.count)


def _tensor_expectation(J: _Cost, b: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Tensor Gauss-Legendre expectation over the box, 8, 16, 32, ... points per channel (fewer to start
    with when ``16^m`` exceeds `MAX_NODES`) until two successive rules agree to `RTOL` or the next rule
    would exceed `MAX_NODES`; returns the value, the agreement reached (``inf`` after a single rule),
    and the last rule's nodes and costs."""
    m = b.size
    previous, tolerance = math.nan, math.inf
    n = min(8, max(2, int(MAX_NODES ** (1.0 / m)) // 2))  # so that two rules fit in the budget
    while True:
        x, w = np.polynomial.legendre.leggauss(n)
        nodes = np.array(list(itertools.product(*[1.0 + bi * x for bi in b])))
        weights = np.prod(np.array(list(itertools.product(*[w / 2.0] * m))), axis=1)
        values = np.array([J(g) for g in nodes])
        if not np.all(np.isfinite(values)):
            return math.inf, tolerance, nodes, values
        value = float(weights @ values)
        if math.isfinite(previous):
            tolerance = abs(value - previous) / abs(value)
        if tolerance <= RTOL or (2 * n) ** m > MAX_NODES:
            return value, tolerance, nodes, values
        previous, n = value, 2 * n
