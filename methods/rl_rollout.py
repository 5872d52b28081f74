"""rl-rollout: the seed's Algorithm 1 with gradients estimated from rollouts only (model-free).

Same structure, policy forms and search boxes as ``rl-search`` (seed Section III-B, Algorithm
1; `methods/rl_search.py`): draw ``n_init`` policies uniformly in the box ``H(box_low,
box_high)``, take ``n_steps`` gradient steps from each, keep the one whose estimated reward is
best. The difference is where the numbers come from: every cost here is an average of simulated
stage costs (`Environment.rollout`), never a Lyapunov solve, and the gradient is the two-point
antithetic estimator of augmented random search (H. Mania, A. Guy, B. Recht, "Simple random
search of static linear policies is competitive for reinforcement learning", NeurIPS 2018):

    g = 1/(2 N nu) sum_k [J(s + nu d_k) - J(s - nu d_k)] d_k,    d_k ~ N(0, I),

in box-normalised coordinates ``s = (theta - box_low) / (box_high - box_low)``; ``g`` estimates
the gradient of the Gaussian-smoothed cost. All points of one step are simulated with common
random numbers (the same noise and the same per-episode input perturbation), which removes most
of the Monte Carlo noise from the differences; the difference of a pair is averaged over the
episodes in which neither trajectory diverged.

Step. The step is taken on ``log J``: ``p = step_size * g / Jbar`` (``Jbar`` the mean cost of the
``2N`` points), clipped to length ``max_step``, so one step size serves problems whose costs
differ by orders of magnitude (ARS instead divides by the standard deviation of the rewards).
The stabilising set is thin (about 3% of the seed's Doyle box) and the cost rises steeply at its
edge, so a fixed step leaves it; each step is therefore a vectorised backtracking search:
``s - p / 2^j`` for ``j = 0..backtracks-1`` and ``s`` itself are simulated together and the best
is kept, compared lexicographically: fewer diverged episodes first, then the mean cost over the
others (rl-search, with exact costs, instead treats any destabilised sampled plant as an infinite
expected cost; from finite episodes divergence is only a count).

Divergence, seen from rewards only. Each episode is split into blocks; an episode *diverged*
if it overflowed or its last block's mean cost exceeds ``growth`` times an earlier block's. A
loop that diverges slowly hides in short episodes (a closed-loop pole at 1.0003 with a weakly
excited mode changes the cost by a few percent over 8000 steps, by e^16 over 24000), so Algorithm 1's final reward
estimate uses long nominal episodes (``final_steps``) and a one-sided t-test across episodes on
``log(block 4 / block 2)`` (``z = growth_z``); a search whose end point fails it is discarded.
Initial draws are screened on the nominal plant (``screen_episodes`` episodes each, the same
block test), up to ``max_draws`` per search, in vectorised batches.

Input perturbation ``Delta = 1 + U[-b_i, b_i]`` (seed Section III-C) is drawn per episode by the
method (passed to the rollout as ``input_gain``), the first episode of each evaluation nominal
as in ``rl-search``; a candidate step whose nominal episode diverged is never taken.
A box is required: on a problem that carries none (`problems.Problem`'s ``settings``: the seed's Doyle
and flexible examples do; elsewhere give ``box_low`` and ``box_high``) the cell is skipped with that reason
(`supports`), since the method has no rollout-only
way to find a first stabilising policy (``rl-search`` anneals the discount, which needs the
discounted cost; a rollout estimate of it is not built).
The budget is counted in environment steps (each episode costs ``burn_in`` plus its averaged
steps); `Synthesis.evaluations` reports the total. See docs/rollouts.md for measurements.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from bench.kernel.errors import InvalidDataError, MethodError
from bench.toolkit.environment import EnvSpec
from bench.toolkit.method import ModelFreeMethod, Series, Synthesis
from bench.toolkit.parameters import Param
from bench.toolkit.perturbation import PerturbationLevel
from bench.toolkit.policies import (
    KINDS,
    policy_search_limit,
    search_box,
    search_form,
)


class RlRollout(ModelFreeMethod):
    """Policy search by Algorithm 1 with two-point zeroth-order gradients from rollouts."""

    name: ClassVar[str] = "rl-rollout"
    series: ClassVar[Series] = Series(split_by=("b",), style="points")
    summary: ClassVar[str] = ("seed Algorithm 1 from rollouts only: random inits in a box, antithetic "
                              "two-point (ARS) gradient steps with common random numbers, keep the best")
    parameters: ClassVar[Mapping[str, Param]] = {
        "b": PerturbationLevel.parameter(0.0, "input perturbation Delta_i = 1 + U[-b_i, b_i], per episode"),
        "n_init": Param(16, "searches: initial policies kept after the screen (N_ri)", low=1),
        "n_steps": Param(30, "gradient steps per search (N_ga)", low=1),
        "parametrisation": Param("auto", "form (auto by size)",
                                 choices=("auto",) + KINDS),
        "order": Param(0, "controller order (0: full order n if n <= 10, else 4)", low=0),
        "box_low": Param((), "lower corner of the search box (required)"),
        "box_high": Param((), "upper corner of the search box (required)"),
        "step_size": Param(0.5, "step on log J, box-normalised coordinates", low=0.0, low_open=True),
        "max_step": Param(0.1, "trust region on one step, box-normalised coordinates", low=0.0, low_open=True),
        "backtracks": Param(4, "step lengths tried per step: p, p/2, p/4, ... (and no step)", low=1),
        "directions": Param(2, "antithetic direction pairs per gradient estimate (N)", low=1),
        "radius": Param(0.01, "smoothing radius nu, box-normalised coordinates", low=0.0, low_open=True),
        "episodes": Param(4, "episodes per point during the search", low=1),
        "episode_steps": Param(1000, "averaged steps per search episode (a multiple of 4)", low=1),
        "burn_in": Param(500, "steps simulated before averaging (episodes start at x0 = 0)", low=0),
        "screen_episodes": Param(4, "nominal episodes per initial draw", low=1),
        "max_draws": Param(200, "initial draws screened per search before giving up", low=1),
        "final_episodes": Param(32, "episodes for the final reward estimate (Algorithm 1 step 9)", low=1),
        "final_steps": Param(24000, "steps per final episode (a multiple of 4; long)",
                             low=1),
        "growth": Param(2.0, "an episode diverged if a later block costs > growth x an earlier one",
                        low=0.0, low_open=True),
        "growth_z": Param(3.0, "final nominal screen: one-sided t statistic on log block ratios",
                          low=0.0, low_open=True),
    }
    grid: ClassVar[Mapping[str, Sequence[Any]]] = {"b": (0.0, 0.4)}
    stochastic: ClassVar[bool] = True
    perturbation_parameter: ClassVar[str | None] = "b"

    def supports(self, spec: Any, params: Mapping[str, Any] | None = None) -> str | None:
        limit = policy_search_limit(spec.n_states)
        if limit is None and params is not None and not tuple(params["box_low"]) and not tuple(params["box_high"]):
            return ("the problem sets no search box (box_low, box_high), and rl-rollout has no rollout-only way "
                    "to find a first stabilising policy without one")
        return limit

    def synthesize(self, env: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        spec: EnvSpec = env.spec
        m, p = spec.n_inputs, spec.n_outputs
        par = search_form(params["parametrisation"], params["order"], m, p, spec.n_states)
        box = search_box(params["box_low"], params["box_high"], par)
        if box is None:
            raise MethodError("rl-rollout: no search box (box_low, box_high), and this method has no rollout-only "
                              "way to find a first stabilising policy without one")
        low, high = box
        level = PerturbationLevel.of(params["b"], m)  # one level per input channel
        levels = level.levels
        pert = level if level.active else None
        ints = {k: params[k] for k in ("n_init", "n_steps", "backtracks", "directions", "episodes",
                                       "episode_steps", "screen_episodes", "max_draws", "final_episodes",
                                       "final_steps")}
        burn = params["burn_in"]
        alpha, nu, max_step, growth, z = (params[k] for k in
                                          ("step_size", "radius", "max_step", "growth", "growth_z"))
        T, E = ints["episode_steps"], ints["episodes"]
        if T % 4 or ints["final_steps"] % 4:
            raise InvalidDataError("episode_steps", "episode_steps and final_steps must be multiples of 4 "
                                                    "(episodes are split into 4 blocks)")
        width = high - low
        shrink = np.append(0.5 ** np.arange(ints["backtracks"]), 0.0)
        rng = np.random.default_rng(seed)
        used = 0

        def simulate(S: np.ndarray, episodes: int, steps: int, perturbed: bool) -> np.ndarray:
            """Block mean costs (len(S), episodes, 4) of the policies S (normalised coordinates)."""
            nonlocal used
            ctrls = [par.controller(low + s * width, spec.dt) for s in S]
            used += len(ctrls) * episodes * (burn + steps)
            gains = None
            if perturbed and pert is not None:  # Delta per episode; episode 0 nominal (as rl-search)
                gains = pert.draw(rng, episodes, nominal_first=True)
            return env.rollout(ctrls, episodes=episodes, steps=steps, burn_in=burn, blocks=4,
                               seed=int(rng.integers(2**63)), input_gain=gains)

        def diverged(q: np.ndarray) -> np.ndarray:
            """Per episode: overflowed, or a later block costs more than growth x an earlier one."""
            return ~np.isfinite(q[..., 0]) | (q[..., 3] > growth * q[..., 0]) | (q[..., 3] > growth * q[..., 1])

        def objective(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """(diverged episodes, mean cost over the other episodes) per policy."""
            div = diverged(q)
            with np.errstate(invalid="ignore"):
                mean = np.where(div, 0.0, q.mean(axis=-1)).sum(axis=-1) / (~div).sum(axis=-1)
            return div.sum(axis=-1), np.where((~div).any(axis=-1), mean, np.inf)

        # Algorithm 1, step 4: uniform draws in the box, screened on the nominal plant.
        kept: list[np.ndarray] = []
        drawn = 0
        batch = max(4 * ints["n_init"], 32)
        while len(kept) < ints["n_init"] and drawn < ints["n_init"] * ints["max_draws"]:
            cand = rng.uniform(size=(batch, par.n_theta))
            ok = ~diverged(simulate(cand, ints["screen_episodes"], T, perturbed=False)).any(axis=1)
            drawn += batch
            kept.extend(cand[ok][: ints["n_init"] - len(kept)])
        if not kept:
            raise MethodError(f"rl-rollout: none of {drawn} initial policies drawn in the box "
                              f"{low.tolist()}..{high.tolist()} passed the stability screen")
        S = np.array(kept)
        n = S.shape[0]
        # Algorithm 1, steps 5-7: gradient steps, all searches advanced in two rollout calls per step.
        dropped = 0
        for _ in range(ints["n_steps"]):
            D = rng.standard_normal((n, ints["directions"], par.n_theta))
            pts = np.concatenate([S[:, None] + nu * D, S[:, None] - nu * D], axis=1)
            q = simulate(pts.reshape(-1, par.n_theta), E, T, perturbed=True).reshape(n, 2, -1, E, 4)
            Jp, Jm = q[:, 0].mean(axis=-1), q[:, 1].mean(axis=-1)  # (n, N, E) episode means
            both = ~diverged(q[:, 0]) & ~diverged(q[:, 1])
            with np.errstate(invalid="ignore"):
                diff = np.where(both, Jp - Jm, 0.0).sum(axis=-1) / both.sum(axis=-1)     # (n, N)
                jbar = np.where(both, Jp + Jm, 0.0).sum(axis=(1, 2)) / (2 * both.sum(axis=(1, 2)))
            good = both.any(axis=-1)
            dropped += int((~good).sum())
            g = np.einsum("nk,nkd->nd", np.where(good, diff, 0.0), D) / (2 * nu * np.maximum(good.sum(axis=1), 1))[:, None]
            step = alpha * g / np.where(np.isfinite(jbar) & (jbar > 0), jbar, np.inf)[:, None]
            norm = np.linalg.norm(step, axis=1, keepdims=True)
            step *= np.minimum(1.0, max_step / np.where(norm > 0, norm, 1.0))
            # backtracking: s - p / 2^j and s itself, common random numbers; lexicographic choice
            cand = S[:, None] - step[:, None] * shrink[None, :, None]
            qc = simulate(cand.reshape(-1, par.n_theta), E, T, perturbed=True).reshape(n, shrink.size, E, 4)
            U, J = objective(qc)
            U = np.where(diverged(qc[..., 0, :]), np.iinfo(np.int64).max, U)  # the nominal episode must not diverge
            pick = np.array([np.lexsort((J[i], U[i]))[0] for i in range(n)])
            S = cand[np.arange(n), pick]
        # Algorithm 1, steps 9-12: long nominal screen, then the perturbed reward estimate; keep the best.
        FE, FT = ints["final_episodes"], ints["final_steps"]
        qn = simulate(S, FE, FT, perturbed=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.log(qn[..., 3] / qn[..., 1])
        se = r.std(axis=1, ddof=1) / math.sqrt(FE) if FE > 1 else np.zeros(n)
        nominal_ok = np.all(np.isfinite(r), axis=1) & (r.mean(axis=1) <= z * se)
        if pert is None:
            U, J = objective(qn)
        else:
            U, J = objective(simulate(S, FE, FT, perturbed=True))
        J = np.where(nominal_ok, J, np.inf)
        best = int(np.lexsort((J, U))[0])
        if not np.isfinite(J[best]):
            raise MethodError("rl-rollout: every search ended at a policy that failed the final stability screen")
        theta = low + S[best] * width
        return Synthesis(
            controller=par.controller(theta, spec.dt),
            iterations=ints["n_steps"],
            evaluations=used,
            converged=None,
            solver_status=f"budget: {int(params['n_steps'])} gradient steps from {n} searches; "
                          f"{int(nominal_ok.sum())} passed the final stability screen",
            info={"theta": theta.tolist(), "estimated_cost": float(J[best]), "diverged_episodes": int(U[best]),
                  "final_estimates": J.tolist(), "searches": n, "initial_draws": drawn,
                  "passed_final_screen": int(nominal_ok.sum()), "dropped_directions": dropped,
                  "env_steps": used, "parametrisation": par.name, "b": levels.tolist()},
        )


ENTRY = RlRollout
