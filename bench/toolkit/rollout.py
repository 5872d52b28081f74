"""Simulated rollouts of the noisy plant: one step function for the Gymnasium env and for batches.

`LinearPlant` holds a problem's plant, noise factors and cost weights and advances any batch of
states by one step (leading axes are batch axes), so the single-episode Gymnasium environment
(`bench.gym_env.LqgEnv`) and the vectorised linear-policy rollouts here share the same dynamics
code. Timing and noise-draw order (identical in both, so a one-episode rollout reproduces the
Gymnasium episode with the same seed to rounding):

    t = 0, 1, ...:  v_t ~ N(0, V);  y_t = C x_t + D (Delta u_t) + v_t;  u_t from the policy;
                    stage cost  c_t = x_t' Q x_t + 2 x_t' N u_t + u_t' R u_t  (the *commanded* u_t);
                    w_t ~ N(0, W) given v_t (``S = E[w v'] != 0``: `LinearPlant.process_noise`);
                    x_{t+1} = A x_t + B (Delta u_t) + Bw w_t

with ``x_0 = 0`` and controller state ``z_0 = 0``. ``Delta = diag(1 + delta)`` is the seed's input
perturbation (Section III-C, Fig. "RL Training With Input Perturbations"); the cost weights the
commanded input, exactly as the exact oracle ``Environment.cost(controller, input_gain)`` does
(``B`` replaced by ``B Delta``). The reward is ``-c_t``.

`rollout_costs` runs many episodes of many linear controllers in one numpy loop over time. All
controllers in one call see the same noise sequences and the same per-episode ``Delta``
(common random numbers), which is what a two-point gradient estimator needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError
from bench.kernel.lti import psd_factor
from bench.toolkit.perturbation import PerturbationLevel


@dataclass(frozen=True, eq=False)
class LinearPlant:
    """The plant, noise and cost of a problem, stepped on batches of states.

    Attributes
    ----------
    A, B, Bw, C, D, Q, R : numpy.ndarray
        The problem's matrices (see `problems.Problem`).
    Lw, Lv : numpy.ndarray
        Factors with ``Lw Lw' = W - S V^-1 S'`` (the process noise given ``v``; ``W`` when ``S = 0``)
        and ``Lv Lv' = V`` (eigen-decomposition, so a singular ``W`` is fine).
    dt : float
        Sample time.
    N : numpy.ndarray, optional
        Cross weight of the stage cost (n, m); zero when omitted.
    Kwv : numpy.ndarray, optional
        ``S V^-1`` (q, p), the regression of ``w`` on ``v``; None when the noises are independent.
    """

    A: np.ndarray
    B: np.ndarray
    Bw: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    Lw: np.ndarray
    Lv: np.ndarray
    dt: float
    N: np.ndarray | None = None
    Kwv: np.ndarray | None = None

    @classmethod
    def from_problem(cls, problem: "Problem") -> "LinearPlant":  # noqa: F821
        """Build from a validated `problems.Problem`."""
        W, V, S = problem.W, problem.V, problem.S
        Kwv = np.linalg.solve(V, S.T).T if np.any(S) else None
        Lw = psd_factor(W if Kwv is None else W - Kwv @ S.T)
        return cls(A=problem.A, B=problem.B, Bw=problem.Bw, C=problem.C, D=problem.D, Q=problem.Q,
                   R=problem.R, Lw=Lw, Lv=psd_factor(V), dt=problem.Ts,
                   N=problem.N if np.any(problem.N) else None, Kwv=Kwv)

    @property
    def n_states(self) -> int:
        """Plant order n."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        """Number of measurements p."""
        return self.C.shape[0]

    @property
    def strictly_proper(self) -> bool:
        """True when ``D = 0`` (the measurement does not depend on the current input)."""
        return not np.any(self.D)

    def sensor_noise(self, rng: np.random.Generator, batch: tuple[int, ...] = ()) -> np.ndarray:
        """Draw ``v ~ N(0, V)`` with shape ``batch + (p,)``."""
        return rng.standard_normal(batch + (self.Lv.shape[1],)) @ self.Lv.T

    def process_noise(self, rng: np.random.Generator, batch: tuple[int, ...] = (),
                      v: np.ndarray | None = None) -> np.ndarray:
        """Draw ``w ~ N(0, W)`` with shape ``batch + (q,)``, jointly with the same step's sensor noise ``v``.

        With correlated noises (``S = E[w v'] != 0``) ``w`` is drawn from its conditional law given
        ``v``, ``N(S V^-1 v, W - S V^-1 S')``, so ``(w, v)`` has the joint covariance
        ``[[W, S], [S', V]]``; ``v`` is then required.
        """
        w = rng.standard_normal(batch + (self.Lw.shape[1],)) @ self.Lw.T
        if self.Kwv is not None:
            if v is None:
                raise InvalidDataError("v", "correlated process and sensor noise: pass the step's sensor noise")
            w = w + v @ self.Kwv.T
        return w

    def observe(self, x: np.ndarray, u_applied: np.ndarray | None, v: np.ndarray) -> np.ndarray:
        """``y = C x + D u_applied + v`` (``u_applied`` may be None when ``D = 0``)."""
        y = x @ self.C.T + v
        if u_applied is not None and not self.strictly_proper:
            y = y + u_applied @ self.D.T
        return y

    def step(self, x: np.ndarray, u_applied: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``x+ = A x + B u_applied + Bw w`` for any batch of states."""
        return x @ self.A.T + u_applied @ self.B.T + w @ self.Bw.T

    def stage_cost(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x'Qx + 2x'Nu + u'Ru`` over the last axis (``u`` the commanded input)."""
        cost = np.einsum("...i,ij,...j->...", x, self.Q, x) + np.einsum("...i,ij,...j->...", u, self.R, u)
        if self.N is not None:
            cost = cost + 2.0 * np.einsum("...i,ij,...j->...", x, self.N, u)
        return cost


def rollout_costs(plant: LinearPlant, controllers: Sequence[Controller], *, episodes: int, steps: int,
                  seed: int | np.random.SeedSequence | None, burn_in: int = 0,
                  input_gain: np.ndarray | None = None, b: float | Sequence[float] | None = None,
                  blocks: int = 1) -> np.ndarray:
    """Average stage cost of each controller over simulated episodes (common random numbers).

    Parameters
    ----------
    plant : LinearPlant
        The plant to simulate.
    controllers : sequence of Controller
        Linear policies ``z+ = AK z + BK y``, ``u = CK z + DK y``; orders may differ (zero-padded).
    episodes : int
        Independent episodes per controller (the same ``episodes`` noise sequences for every controller).
    steps : int
        Steps averaged per episode, after ``burn_in``.
    seed : int or numpy.random.SeedSequence or None
        Seed of the noise generator (``numpy.random.default_rng(seed)``).
    burn_in : int
        Steps simulated first and not averaged (the loop starts at ``x_0 = 0, z_0 = 0``).
    input_gain : array_like, optional
        Fixed input perturbation ``Delta``: shape ``(m,)`` for every episode or ``(episodes, m)``.
    b : float or sequence, optional
        Perturbation levels: ``Delta = 1 + U[-b_i, b_i]`` drawn once per episode (before any noise).
        At most one of ``input_gain`` and ``b``.
    blocks : int
        Split the ``steps`` averaged steps into this many consecutive blocks of equal length
        (``steps`` must be a multiple) and average each: a growing sequence of block averages
        is how an agent sees an unstable loop from rewards alone.

    Returns
    -------
    numpy.ndarray
        Shape ``(len(controllers), episodes)``: per-episode average of the stage cost over the
        ``steps`` averaged steps; ``inf`` where the trajectory overflowed (an unstable loop).
        With ``blocks > 1``, shape ``(len(controllers), episodes, blocks)`` of block averages.
    """
    ctrls = list(controllers)
    episodes = _positive_int(episodes, "episodes")
    steps = _positive_int(steps, "steps")
    burn_in = _positive_int(burn_in, "burn_in", allow_zero=True)
    blocks = _positive_int(blocks, "blocks")
    if steps % blocks:
        raise InvalidDataError("blocks", f"steps = {steps} is not a multiple of blocks = {blocks}")
    block_len = steps // blocks
    check_controllers(plant, ctrls)
    n, m = plant.n_states, plant.n_inputs
    if input_gain is not None and b is not None:
        raise InvalidDataError("input_gain", "give either a fixed input_gain or perturbation levels b, not both")
    rng = np.random.default_rng(seed)
    if b is not None:
        gains = PerturbationLevel.of(b, m).draw(rng, episodes, nominal_first=False)
    elif input_gain is not None:
        g = np.asarray(input_gain, dtype=float)
        if g.shape not in ((m,), (episodes, m)) or not np.all(np.isfinite(g)):
            raise InvalidDataError("input_gain", f"expected finite shape ({m},) or ({episodes}, {m}), got {g.shape}")
        gains = np.broadcast_to(g, (episodes, m))
    else:
        gains = None
    AK, BK, CK, DK = stack_controllers(ctrls)  # (P,k,k), (P,k,p), (P,m,k), (P,m,p)
    P, k = AK.shape[0], AK.shape[1]
    feedthrough = bool(np.any(DK))
    algebraic = feedthrough and not plant.strictly_proper
    if algebraic:
        # u = CK z + DK (C x + D Delta u + v)  =>  (I - DK D Delta) u = CK z + DK (C x + v)
        G = np.ones((episodes, m)) if gains is None else gains
        M = np.eye(m) - DK[:, None] @ (plant.D[None, None] * G[None, :, None, :])
        Minv = np.linalg.inv(M)  # (P, E, m, m)
    AKt, BKt, CKt, DKt = (np.swapaxes(X, 1, 2) for X in (AK, BK, CK, DK))
    x = np.zeros((P, episodes, n))
    z = np.zeros((P, episodes, k))
    total = np.zeros((P, episodes, blocks))
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(burn_in + steps):
            v = plant.sensor_noise(rng, (episodes,))
            y0 = plant.observe(x, None, v)  # C x + v
            u = z @ CKt
            if feedthrough:
                u = u + y0 @ DKt
            if algebraic:
                u = (Minv @ u[..., None])[..., 0]
            ua = u if gains is None else u * gains
            y = plant.observe(x, ua, v) if not plant.strictly_proper else y0
            if t >= burn_in:
                total[..., (t - burn_in) // block_len] += plant.stage_cost(x, u)
            w = plant.process_noise(rng, (episodes,), v)
            x = plant.step(x, ua, w)
            z = z @ AKt + y @ BKt
    out = total / block_len
    out[~np.isfinite(out)] = np.inf
    if blocks == 1:
        return out[..., 0]
    out[~np.all(np.isfinite(out), axis=-1)] = np.inf  # an episode that overflowed is inf throughout
    return out


def check_controllers(plant: LinearPlant, ctrls: Sequence[Controller]) -> None:
    """`InvalidDataError` naming ``controllers[i]`` unless each is a `Controller` fitting ``plant`` (sizes, dt)."""
    if not ctrls:
        raise InvalidDataError("controllers", "needs at least one controller")
    m, p = plant.n_inputs, plant.n_outputs
    for i, K in enumerate(ctrls):
        if not isinstance(K, Controller):
            raise InvalidDataError(f"controllers[{i}]", f"must be a bench.Controller, got {type(K).__name__}")
        if K.n_inputs != m or K.n_outputs != p:
            raise InvalidDataError(f"controllers[{i}]", f"maps {K.n_outputs} outputs to {K.n_inputs} inputs; "
                                                        f"the plant has {p} outputs and {m} inputs")
        if not math.isclose(K.dt, plant.dt, rel_tol=1e-9):
            raise InvalidDataError(f"controllers[{i}].dt", f"is {K.dt}, the plant samples at {plant.dt}")


def stack_controllers(ctrls: Sequence[Controller]) -> tuple[np.ndarray, ...]:
    """``(AK, BK, CK, DK)`` stacked on a first axis, zero-padded to the largest order (padded states stay at 0)."""
    k = max(K.order for K in ctrls)
    m, p = ctrls[0].n_inputs, ctrls[0].n_outputs
    P = len(ctrls)
    AK, BK, CK = np.zeros((P, k, k)), np.zeros((P, k, p)), np.zeros((P, m, k))
    DK = np.zeros((P, m, p))
    for i, K in enumerate(ctrls):
        j = K.order
        AK[i, :j, :j], BK[i, :j], CK[i, :, :j], DK[i] = K.AK, K.BK, K.CK, K.DK
    return AK, BK, CK, DK


def _positive_int(value: int, field: str, *, allow_zero: bool = False) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidDataError(field, f"must be an integer, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        raise InvalidDataError(field, f"must be {'>= 0' if allow_zero else '>= 1'}, got {value}")
    return int(value)
