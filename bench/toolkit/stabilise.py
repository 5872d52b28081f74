"""A first stabilising policy without a search box: discount annealing (model-free).

Perdomo, Umenberger & Simchowitz, "Stabilizing dynamical systems via policy gradient methods",
NeurIPS 2021 (Figure 1, "discount annealing"): a policy that does not stabilise the plant still has
a finite *discounted* cost for a small enough discount, so policy gradient can start anywhere.
Here the discounted cost is the normalised one of `bench.toolkit.oracle` (the noise-driven loop
started at rest), ``J_gamma = (1 - gamma) sum_t gamma^t E[c_t]``, finite iff ``sqrt(gamma) Acl`` is
(mean-square) stable and nondecreasing in ``gamma``. The algorithm talks only to an
`bench.toolkit.environment.Environment` (``policy_cost`` with ``discount``); it never learns
``rho(A)``.

1. Chains start at ``theta_0 ~ N(0, scale^2 I)`` (`start_points`; tiny, so ``u ~ 0``, and
   random so that the chains differ), drawn with the caller's generator.
2. First discount: ``gamma_0 = 2^-j`` with the least ``j >= 0`` for which ``J_gamma(theta_0)`` is finite
   (halving from 1; at ``u = 0`` this is ``gamma_0 rho(A)^2 < 1``).
3. Repeat per chain until ``gamma = 1``: ``stage_steps`` gradient steps on ``J_gamma`` with the
   backtracking rule of ``rl-search`` (a trial step is accepted only if its cost is finite and
   lower, then the step length doubles, at most to 1; otherwise it halves), in the quasi-Newton
   direction ``-H grad`` of BFGS (``H`` the inverse-Hessian estimate, updated on accepted steps
   only; Nocedal & Wright, *Numerical Optimization*, 2nd ed., Section 6.1), then raise the discount to the
   largest ``gamma'`` in ``(gamma, 1]`` with ``J_gamma'(theta) <= RATIO J_gamma(theta)`` (``RATIO = 2``),
   found by bisection, which is valid because ``J_gamma'`` is nondecreasing in ``gamma'``. The paper
   raises the discount to a ``gamma'`` whose cost lies between ``c1`` and ``c2`` times the current one
   for any constants ``1 < c1 < c2`` (its Figure 1); taking the largest ``gamma'`` with the ratio at
   most ``c2 = 2`` moves at least as far, and jumps to ``gamma = 1`` as soon as ``J_1 <= 2 J_gamma``.
   A chain is done when ``gamma = 1``, where ``J_1 <= 2 J_gamma`` is finite: the policy stabilises
   every plant of the objective.

Plain gradient steps (``H = I``) were too slow here: on open-loop unstable random plants (six states,
two inputs and outputs, spectral radius 1.3) most chains stalled near ``gamma = 0.9`` within 300
steps, while the BFGS direction reached ``gamma = 1`` in 35-60 steps (badly scaled parameters, as
the seed's Doyle ``theta``, make the cost surface ill-conditioned).

The objective may be an expectation over several perturbed plants (input gains and per-step input
noise, as ``rl-search`` draws them, `expected_cost`): then ``J_1`` is finite only if the policy
stabilises all of them. The budget is ``max_steps`` gradient steps per chain; `anneal` raises
`MethodError` if no chain reaches ``gamma = 1`` within it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.kernel.errors import InvalidDataError, MethodError

#: Discount raise rule: the largest gamma' with J_gamma'(theta) <= RATIO J_gamma(theta) (the paper's c2).
RATIO = 2.0
#: Halvings of the discount tried for the first one (gamma_0 >= 2^-60).
_MAX_HALVINGS = 60
#: Backtracking floor: below it a chain's quasi-Newton estimate restarts (`_step`).
ALPHA_MIN = 1e-6

Draw = tuple[np.ndarray, np.ndarray, np.ndarray]


def nominal_draw(n_inputs: int) -> Draw:
    """The nominal plant alone: input gains ones (1, m), no input noise, weight 1."""
    return np.ones((1, n_inputs)), np.zeros((1, n_inputs)), np.ones(1)


def expected_cost(env: Any, par: Any, theta: np.ndarray, draw: Draw, *, gradient: bool = True,
                  discount: float | np.ndarray = 1.0) -> tuple[np.ndarray, np.ndarray | None]:
    """Weighted cost over the plants of ``draw`` per policy (``inf`` unless every one is finite) and its gradient.

    Parameters
    ----------
    env : Environment
        Answers ``policy_cost``.
    par : Parametrisation
        Policy form.
    theta : numpy.ndarray, shape (c, n_theta)
        Policies.
    draw : (gains, var, weights)
        Input gains (S, m), per-step input-noise variances (S, m) and weights (S,) of the plants.
    gradient : bool
        Also return the gradient (c, n_theta).
    discount : float or numpy.ndarray, shape (c,)
        Discount per policy (the same for all its plants).
    """
    gains, var, w = draw
    c, s = theta.shape[0], w.size
    gamma = np.repeat(np.broadcast_to(np.asarray(discount, dtype=float), (c,)), s)
    res = env.policy_cost(par, np.repeat(theta, s, axis=0), np.tile(gains, (c, 1)), np.tile(var, (c, 1)),
                          gradient=gradient, discount=gamma)
    ok = res.stable.reshape(c, s).all(axis=1)
    J = np.where(ok, np.where(np.isfinite(res.cost), res.cost, 0.0).reshape(c, s) @ w, math.inf)
    g = np.einsum("csk,s->ck", res.gradient.reshape(c, s, -1), w) if gradient else None
    return J, g


@dataclass(frozen=True)
class Annealing:
    """What `anneal` returns (row ``i`` belongs to chain ``i``).

    Attributes
    ----------
    theta : numpy.ndarray
        Final iterate per chain, (c, n_theta).
    discount : numpy.ndarray
        Final discount per chain (1 where ``reached``).
    first_discount : numpy.ndarray
        ``gamma_0`` per chain.
    cost : numpy.ndarray
        ``J_gamma`` of the final iterate at its final discount.
    reached : numpy.ndarray
        Boolean: ``gamma = 1`` with a finite cost (the policy stabilises every plant of the objective).
    steps : int
        Gradient steps taken (the most of any chain).
    raises : int
        Discount raises (stages) taken.
    """

    theta: np.ndarray
    discount: np.ndarray
    first_discount: np.ndarray
    cost: np.ndarray
    reached: np.ndarray
    steps: int
    raises: int


def start_points(rng: np.random.Generator, chains: int, n_theta: int, scale: float) -> np.ndarray:
    """``chains`` tiny random policies ``N(0, scale^2 I)`` (``u ~ 0`` for the forms of `bench.toolkit.policies`)."""
    return scale * rng.standard_normal((chains, n_theta))


def anneal(env: Any, par: Any, theta: np.ndarray, *, draw: Draw | None = None, max_steps: int = 1000,
           stage_steps: int = 10, step: float = 1e-3, bisections: int = 10) -> Annealing:
    """Discount annealing from ``theta`` (module docstring) on the expected cost over ``draw``.

    Parameters
    ----------
    env : Environment
        Answers ``policy_cost(..., discount=)``.
    par : Parametrisation
        Policy form.
    theta : numpy.ndarray, shape (c, n_theta)
        Starting policies (`start_points`, or policies to carry on from).
    draw : (gains, var, weights), optional
        Plants of the objective (`expected_cost`); the nominal plant when omitted.
    max_steps : int
        Budget: gradient steps per chain.
    stage_steps : int
        Gradient steps between discount raises.
    step : float
        Length of each chain's first step (the initial inverse-Hessian estimate is ``step / |grad| I``).
    bisections : int
        Bisection steps per raise (the new discount is within ``(1 - gamma) 2^-bisections`` of the largest).

    Returns
    -------
    Annealing

    Raises
    ------
    MethodError
        If no chain reaches ``gamma = 1`` within ``max_steps``.
    InvalidDataError
        Naming ``max_steps``, ``stage_steps`` or ``step`` for a non-positive value.
    """
    for name, value in (("max_steps", max_steps), ("stage_steps", stage_steps), ("step", step)):
        if not value > 0:
            raise InvalidDataError(name, f"must be > 0, got {value!r}")
    theta = np.array(theta, dtype=float)
    draw = nominal_draw(par.n_inputs) if draw is None else draw
    gamma = _first_discount(env, par, theta, draw)
    first = gamma.copy()
    J, g = expected_cost(env, par, theta, draw, discount=gamma)
    H = _scaled_identity(g, step)
    alpha = np.ones(theta.shape[0])
    taken = raises = 0
    J, g, gamma = _raise(env, par, theta, draw, J, g, gamma, bisections)
    while taken < max_steps:
        idx = np.flatnonzero((gamma < 1.0) & np.isfinite(J))
        if idx.size == 0:
            break
        for _ in range(min(stage_steps, max_steps - taken)):
            taken += 1
            theta[idx], J[idx], g[idx], H[idx], alpha[idx] = _step(env, par, draw, theta[idx], J[idx], g[idx],
                                                                 H[idx], alpha[idx], gamma[idx], step)
        J[idx], g[idx], gamma[idx] = _raise(env, par, theta[idx], draw, J[idx], g[idx], gamma[idx], bisections)
        raises += 1
    reached = (gamma >= 1.0) & np.isfinite(J)
    if not reached.any():
        raise MethodError(f"discount annealing: no chain of {theta.shape[0]} reached discount 1 within {max_steps} "
                          f"gradient steps (discounts reached: {np.round(gamma, 6).tolist()}); raise the budget")
    return Annealing(theta=theta, discount=gamma, first_discount=first, cost=J, reached=reached, steps=taken,
                     raises=raises)


def _step(env: Any, par: Any, draw: Draw, theta: np.ndarray, J: np.ndarray, g: np.ndarray, H: np.ndarray,
          alpha: np.ndarray, gamma: np.ndarray, step: float) -> tuple[np.ndarray, ...]:
    """One quasi-Newton step per chain with backtracking: the trial ``theta - alpha H g`` is kept only if its
    cost is finite and lower (then ``alpha`` doubles, at most 1, and ``H`` takes the BFGS update),
    otherwise ``alpha`` halves; below ``ALPHA_MIN`` the chain restarts with ``H = step / |g| I``, ``alpha = 1``."""
    trial = theta - alpha[:, None] * np.einsum("cij,cj->ci", H, g)
    Jt, gt = expected_cost(env, par, trial, draw, discount=gamma)
    ok = np.isfinite(Jt) & (Jt < J)
    theta, J, g, H = theta.copy(), J.copy(), g.copy(), H.copy()
    if ok.any():
        H[ok] = _bfgs(H[ok], trial[ok] - theta[ok], gt[ok] - g[ok])
        theta[ok], J[ok], g[ok] = trial[ok], Jt[ok], gt[ok]
    alpha = np.where(ok, np.minimum(1.0, 2.0 * alpha), 0.5 * alpha)
    # Restart from the scaled gradient direction where backtracking has collapsed (a step of
    # alpha |H g| too short to lower J in floating point, as at the saddle theta = 0 of the bilinear forms).
    stuck = alpha < ALPHA_MIN
    if stuck.any():
        H[stuck] = _scaled_identity(g[stuck], step)
        alpha[stuck] = 1.0
    return theta, J, g, H, alpha


def _scaled_identity(g: np.ndarray, step: float) -> np.ndarray:
    """``step / |g| I`` per chain: an inverse-Hessian estimate whose first step has length ``step``."""
    norm = np.linalg.norm(g, axis=1)
    return (step / np.where(norm > 0, norm, 1.0))[:, None, None] * np.eye(g.shape[1])[None]


def _bfgs(H: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """BFGS update of inverse-Hessian estimates ``H`` (c, n, n) by steps ``s`` and gradient changes ``y``
    (Nocedal & Wright, Numerical Optimization, Eq. (6.17), in its product form, which keeps ``H``
    symmetric positive definite in floating point); skipped where the curvature ``s'y`` is not positive."""
    sy = np.einsum("ci,ci->c", s, y)
    ok = sy > 1e-12 * np.linalg.norm(s, axis=1) * np.linalg.norm(y, axis=1)
    rho = np.where(ok, 1.0 / np.where(ok, sy, 1.0), 0.0)
    n = s.shape[1]
    V = np.eye(n)[None] - rho[:, None, None] * y[:, None, :] * s[:, :, None]
    out = V @ H @ V.swapaxes(1, 2) + rho[:, None, None] * s[:, :, None] * s[:, None, :]
    return np.where(ok[:, None, None], out, H)


def _first_discount(env: Any, par: Any, theta: np.ndarray, draw: Draw) -> np.ndarray:
    """``gamma_0 = 2^-j`` per chain, the least ``j`` with a finite ``J_gamma(theta)`` (no gradient)."""
    gamma = np.ones(theta.shape[0])
    todo = np.arange(theta.shape[0])
    for _ in range(_MAX_HALVINGS):
        J, _ = expected_cost(env, par, theta[todo], draw, gradient=False, discount=gamma[todo])
        todo = todo[~np.isfinite(J)]
        if todo.size == 0:
            break
        gamma[todo] *= 0.5
    return gamma


def _raise(env: Any, par: Any, theta: np.ndarray, draw: Draw, J: np.ndarray, g: np.ndarray, gamma: np.ndarray,
           bisections: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The largest ``gamma'`` in ``[gamma, 1]`` with ``J_gamma' <= RATIO J_gamma`` per chain (bisection), and
    the cost and gradient there. ``J_gamma'`` is nondecreasing in ``gamma'``, so the feasible set is an interval."""
    todo = np.flatnonzero((gamma < 1.0) & np.isfinite(J))
    if todo.size == 0:
        return J, g, gamma
    target = RATIO * J[todo]
    J1, _ = expected_cost(env, par, theta[todo], draw, gradient=False, discount=1.0)
    lo, hi = gamma[todo].copy(), np.ones(todo.size)
    done = J1 <= target
    lo[done] = 1.0
    open_ = np.flatnonzero(~done)
    for _ in range(bisections if open_.size else 0):
        mid = 0.5 * (lo[open_] + hi[open_])
        Jm, _ = expected_cost(env, par, theta[todo[open_]], draw, gradient=False, discount=mid)
        fits = Jm <= target[open_]
        lo[open_[fits]] = mid[fits]
        hi[open_[~fits]] = mid[~fits]
    gamma = gamma.copy()
    gamma[todo] = lo
    J, g = J.copy(), g.copy()
    J[todo], g[todo] = expected_cost(env, par, theta[todo], draw, discount=lo)
    return J, g, gamma


__all__ = ["RATIO", "Annealing", "Draw", "anneal", "expected_cost", "nominal_draw", "start_points"]
