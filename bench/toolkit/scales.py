"""Natural sizes of a problem's signals: their stationary spread under the optimal LQG controller.

The Gymnasium environments (`bench.gym_env`) bound and normalise their observation and action
spaces with these sizes, stop episodes whose state has diverged, and the scoring of external
policies (`bench.harness.submit`) applies the same normalisation to a policy trained on those
spaces. With the optimal LQG controller in the loop (`bench.kernel.lqg_solution`), the closed-loop
state ``xi = [x; z]`` is a stationary Gaussian process with covariance ``X = Acl X Acl' + Bw W Bw' +
Bv V Bv'`` (the scorer's Lyapunov equation); from it

* ``sigma_y[i]``: standard deviation of measurement ``y_i = C x + D u + v``;
* ``sigma_u[j]``: standard deviation of input ``u_j = Ux xi + Uv v``;
* ``rms_x``: root-mean-square size of the plant state, ``sqrt(E |x|^2) = sqrt(tr X_xx)``;
* ``cost``: the optimal average cost ``J_LQG = E (x'Qx + u'Ru)``.

These numbers describe the optimal closed loop, so an agent that uses them learns the *scale* of
the optimal actions and measurements (never the plant matrices or the gains).

`Spaces` is the one definition of the observation and action spaces built on them (used by the
Gymnasium environments and by the scoring of policies trained on those spaces):

* observations ``"normalised"``: ``obs = clip(y / sigma_y, -limit, limit)``; ``"bounded"``:
  ``obs = clip(y, -limit sigma_y, limit sigma_y)``; ``"raw"``: ``obs = y``;
* actions ``"normalised"``: ``a`` in ``[-1, 1]``, ``u = limit sigma_u clip(a, -1, 1)``;
  ``"bounded"``: ``u = clip(a, -limit sigma_u, limit sigma_u)``; ``"raw"``: ``u = a``.

A channel the optimal loop leaves unexcited (zero spread) is scaled by 1 instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.kernel.errors import InvalidDataError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.lti import dlyap
from bench.kernel.scoring import closed_loop
from bench.kernel.validation import positive_number

#: Space modes (observations and actions).
SPACE_MODES = ("normalised", "bounded", "raw")
#: Default bound of the bounded and normalised spaces, in LQG standard deviations.
LIMIT = 10.0


@dataclass(frozen=True, eq=False)
class LqgScales:
    """Stationary sizes of the signals of a problem under its optimal LQG controller.

    Attributes
    ----------
    sigma_y : numpy.ndarray
        Shape (p,): standard deviation of each measurement.
    sigma_u : numpy.ndarray
        Shape (m,): standard deviation of each plant input.
    rms_x : float
        ``sqrt(E |x|^2)`` of the plant state.
    cost : float
        The optimal average LQG cost ``J_LQG``.
    """

    sigma_y: np.ndarray
    sigma_u: np.ndarray
    rms_x: float
    cost: float


_CACHE: dict[bytes, LqgScales] = {}


def lqg_scales(problem: "Problem") -> LqgScales:  # noqa: F821
    """The `LqgScales` of ``problem`` (cached per problem data).

    Parameters
    ----------
    problem : problems.Problem
        Any validated problem.

    Returns
    -------
    LqgScales

    Examples
    --------
    >>> import problems
    >>> s = lqg_scales(problems.get("doyle"))
    >>> s.sigma_y.shape, s.sigma_u.shape, bool(s.rms_x > 0)
    ((1,), (1,), True)
    """
    key = problem.fingerprint()
    if key not in _CACHE:
        sol = lqg_solution(problem)
        cl = closed_loop(problem, sol.controller)
        X = dlyap(cl.Acl, cl.state_noise(problem.W, problem.V, problem.S))
        n, p = problem.n_states, problem.n_outputs
        k = sol.controller.order
        # y = C x + D u + v with u = Ux xi + Uv v
        Yx = np.hstack([problem.C, np.zeros((p, k))]) + problem.D @ cl.Ux
        Yv = np.eye(p) + problem.D @ cl.Uv
        cov_y = Yx @ X @ Yx.T + Yv @ problem.V @ Yv.T
        cov_u = cl.Ux @ X @ cl.Ux.T + cl.Uv @ problem.V @ cl.Uv.T
        sigma_y = np.sqrt(np.clip(np.diag(cov_y), 0.0, None))
        sigma_u = np.sqrt(np.clip(np.diag(cov_u), 0.0, None))
        for arr in (sigma_y, sigma_u):
            arr.setflags(write=False)
        _CACHE[key] = LqgScales(sigma_y=sigma_y, sigma_u=sigma_u, rms_x=float(np.sqrt(np.trace(X[:n, :n]))),
                                cost=float(sol.cost))
    return _CACHE[key]


@dataclass(frozen=True, eq=False)
class Spaces:
    """Observation and action spaces on a problem's LQG scales (see the module docstring).

    Attributes
    ----------
    observations, actions : {"normalised", "bounded", "raw"}
        The modes.
    limit : float
        Bound in LQG standard deviations.
    observation_scale : numpy.ndarray
        ``sigma_y`` (shape (p,)): measurement units per unit of normalised observation.
    action_scale : numpy.ndarray
        ``limit * sigma_u`` (shape (m,)): plant-input units per unit of normalised action.
    """

    observations: str
    actions: str
    limit: float
    observation_scale: np.ndarray
    action_scale: np.ndarray

    @classmethod
    def of(cls, problem: "Problem", observations: str = "normalised", actions: str = "normalised",  # noqa: F821
           limit: float = LIMIT) -> "Spaces":
        """The spaces of ``problem`` in the given modes.

        Raises
        ------
        InvalidDataError
            Naming ``observations``, ``actions`` or ``limit`` for a value that is not allowed.
        """
        for field, mode in (("observations", observations), ("actions", actions)):
            if mode not in SPACE_MODES:
                raise InvalidDataError(field, f"must be one of {', '.join(SPACE_MODES)}; got {mode!r}")
        lim = positive_number("limit", limit, "a positive number of standard deviations")
        s = lqg_scales(problem)
        obs_scale = np.where(s.sigma_y > 0, s.sigma_y, 1.0)
        act_scale = lim * np.where(s.sigma_u > 0, s.sigma_u, 1.0)
        for arr in (obs_scale, act_scale):
            arr.setflags(write=False)
        return cls(observations, actions, lim, obs_scale, act_scale)

    def observation_bound(self) -> np.ndarray:
        """Upper bound of each observation (``inf`` for raw observations); the lower bound is its negative."""
        return {"normalised": np.full(self.observation_scale.shape, self.limit),
                "bounded": self.limit * self.observation_scale,
                "raw": np.full(self.observation_scale.shape, np.inf)}[self.observations]

    def action_bound(self) -> np.ndarray:
        """Upper bound of each action (``inf`` for raw actions); the lower bound is its negative."""
        return {"normalised": np.ones(self.action_scale.shape), "bounded": np.array(self.action_scale),
                "raw": np.full(self.action_scale.shape, np.inf)}[self.actions]

    def observe(self, y: np.ndarray) -> np.ndarray:
        """The observation of measurement(s) ``y`` (last axis: outputs), as a new array."""
        if self.observations == "normalised":
            return np.clip(y / self.observation_scale, -self.limit, self.limit)
        if self.observations == "bounded":
            bound = self.limit * self.observation_scale
            return np.clip(y, -bound, bound)
        return np.array(y, dtype=float)

    def command(self, a: np.ndarray) -> np.ndarray:
        """The plant input(s) ``u`` that action(s) ``a`` command (last axis: inputs), clipped to the space."""
        if self.actions == "normalised":
            return self.action_scale * np.clip(a, -1.0, 1.0)
        if self.actions == "bounded":
            return np.clip(a, -self.action_scale, self.action_scale)
        return np.array(a, dtype=float)
