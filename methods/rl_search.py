"""``rl-search``: the seed's policy search (Algorithm 1) with input perturbations (Section III-C).

Model-free: the method sees only the `bench.toolkit.environment.Environment` (sizes, sample time and the
exact cost/gradient oracle ``env.policy_cost``); it never imports ``problems``.

Algorithm (Venkataraman & Seiler, Algorithm 1, vectorised across initialisations)
1. With a box ``[box_low, box_high]`` (the seed's hypercube; the seed's problems carry theirs, `problems.Problem`'s ``settings``):
   draw ``n_init`` (the seed's ``N_ri``) parameter vectors uniformly in the box with ``numpy.random.default_rng(seed)``.
   The training objective is the expected cost over the perturbed plants of a draw, which is
   infinite unless the policy stabilises every one of them (an expectation over ``Delta`` is finite
   only if the loop is stable for all sampled ``Delta``). One batched nominal screen, then the
   objective on the first draw: only policies with a finite expected cost start (the seed's
   Algorithm 1 keeps the best reward; an infinite cost never wins).
   Without a box (every other problem): ``n_init`` chains start at tiny random policies
   (``u ~ 0``) and are made stabilising by discount annealing (`bench.toolkit.stabilise`, Perdomo,
   Umenberger & Simchowitz 2021), first on the nominal plant, then, for the chains whose expected
   cost on the first draw is still infinite, on the plants of that draw; each chain that reaches
   discount 1 within ``anneal_steps`` gradient steps starts step 2. ``n_init`` is therefore the
   number of chains (8 by default for these problems, with ``n_steps = 500``), not of random
   draws. Their first step size is ``1e-2 |theta| / |grad|`` (one percent of the policy), and
   ``scale`` is ignored (there is no box).
2. Step all surviving chains together ``n_steps`` (the seed's ``N_ga``) times (``theta`` may leave the box):
   ``seed``: Algorithm 1 as printed, ``theta <- theta - step * grad`` with a fixed ``step`` on the
   plain gradient (``scale`` is ignored), no step is ever undone, and only the final chains are
   candidates in step 3 (the seed prints no step size; the `paper-seed` suites take the authors'
   published values, docs/rl-search.md).
   ``fixed``: ``theta <- theta - step * W_s grad`` (``W_s = I`` for ``scale=none``;
   ``scale=box``, the default, uses ``W_s = diag(w / max w)^2`` with ``w`` the box widths, i.e.
   plain steps in box-normalised coordinates, which Doyle's badly scaled ``theta`` needs).
   ``backtracking`` (default): each chain keeps its own step size ``eta_i`` (initially ``step``);
   a trial ``theta - eta_i grad`` is accepted only if its expected cost on the same draw is finite
   and lower, and then ``eta_i`` is doubled; otherwise it is rejected and ``eta_i`` halved. On
   Doyle the gradient norm ranges over roughly 1e5..1e8 along a run, so no single fixed step
   serves all chains. With random perturbations every step draws new plants (common to the
   current and the trial point); a chain that does not stabilise one of them has an infinite
   cost and no gradient on that draw and waits for the next. Because the cost grows without bound
   as a sampled gain approaches the edge of the stable range, minimising the expected cost pushes
   the stability margins outwards: this is the seed's robustness knob.
   The deterministic modes (``quadrature``, ``support``, ``step``: a fixed objective) then polish
   the `_POLISH_CHAINS` best chains by `_POLISH_ITERATIONS` L-BFGS iterations on the same exact
   cost and gradient: gradient steps alone stop short of their optimum (flexible, ``support``,
   ``b = 0.4``: the expected cost spread 1.8% over seeds 0-4 after 1000 steps, 0.15% polished).
3. Return the best policy seen, as Algorithm 1 does: the final chains and the starting draws
   (``step_rule=seed``: the final chains only) are ranked together by their expected cost on one evaluation set (a fresh draw; the fixed nodes in
   ``quadrature`` and ``support`` modes), among policies whose nominal loop is stable (if none
   stabilises every plant of that set: the fewest destabilised plants, then the lowest mean cost over
   the others, reported in ``info``). So the result is never worse on that set than the best
   starting draw; ``n_steps = 0`` is pure random search. ``info`` reports how many chains started
   and how many are still finite at the end. A nominally unstable result is never returned
   (`MethodError`, a failed row).

Input perturbations (``perturbation``; ``b`` per channel, a float or a tuple)
``episode``: plant input multiplied by ``Delta_i = 1 + delta_i``, ``delta_i ~ U[-b_i, b_i]``
independent per channel, constant over an evaluation and redrawn for every evaluation (every
gradient step, every chain); the expectation is the mean over ``n_pert`` plants, the first one
nominal. ``quadrature``: the same expectation by ``n_pert``-point Gauss-Legendre per channel
(tensor product for several inputs; deterministic). ``support``: the exact expectation over the whole
support, by ``n_pert``-point Gauss-Lobatto per channel, whose nodes include the support's ends
``1 +- b_i``, so a finite objective needs a loop stable at the edges (Gauss-Legendre's outermost
node is inside, and the search learns exactly that node as its margin); the result must also be
stable on a dense grid of the support (201 gains for one input), checked on the best
`_DENSE_CHECKED` candidates in rank order. ``disk``: ``Delta_i ~ U[1/m_i, m_i]`` with
``m_i = 1 + b_i`` (the seed's footnote; same upper end as ``episode``), first plant nominal.
``step``: ``delta_t`` redrawn at every time step, handled exactly by the generalised Lyapunov
equation with ``var(delta_i) = b_i^2 / 3`` (mean-square stability). See docs/rl-search.md.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping

import numpy as np
import scipy.optimize

from bench.kernel.errors import MethodError
from bench.toolkit.method import ModelFreeMethod, Series, Synthesis
from bench.toolkit.parameters import Param
from bench.toolkit.perturbation import PerturbationLevel
from bench.toolkit.policies import (
    KINDS,
    policy_search_limit,
    search_box,
    search_form,
)
from bench.toolkit.stabilise import anneal, expected_cost, start_points

# Chains and gradient steps for problems without a seed box (each chain is annealed to a stabilising
# policy first, so it starts far from the optimum: on boeing747-lateral 100 steps end at 8.8 x J_LQG,
# 1000 at 1.8 x; 500 keeps an order-10 plant at b = 0.4 near 15 s, docs/rl-search.md).
_ANNEAL_CHAINS = 8
_ANNEAL_N_STEPS = 500
# Standard deviation of the annealing's starting policies (u ~ 0) and the first step of step 2
# relative to the policy's size.
_START_SCALE = 1e-3
_FIRST_STEP = 1e-2
_PERTURBATIONS = ("episode", "quadrature", "support", "disk", "step")
_RULES = ("seed", "fixed", "backtracking")


class RlSearch(ModelFreeMethod):
    """Random-initialisation gradient descent on the exact LQG cost of a fixed-order policy."""

    name: ClassVar[str] = "rl-search"
    series: ClassVar[Series] = Series(split_by=("b",), style="points")
    summary: ClassVar[str] = "seed Algorithm 1: random init in a box + gradient steps, input perturbations"
    parameters: ClassVar[Mapping[str, Param]] = {
        "b": PerturbationLevel.parameter(0.0),
        "n_init": Param(10000, "initial policies drawn uniformly in the box (N_ri)", low=1),
        "n_steps": Param(100, "gradient steps per chain (N_ga; 0: pure random search)", low=0),
        "step": Param(1e-6, "step size (backtracking: initial per-chain step)", low=0.0, low_open=True),
        "step_rule": Param("backtracking", "step rule (seed: Algorithm 1 as printed)",
                           choices=_RULES),
        "n_pert": Param(10, "perturbed plants per evaluation (quadrature, support: points per channel)", low=1),
        "perturbation": Param("episode", "model of Delta (rl-search.md)",
                              choices=_PERTURBATIONS),
        "order": Param(0, "controller order (0: full order n if n <= 10, else 4)", low=0),
        "parametrisation": Param("auto", "form (auto by size)",
                                 choices=("auto",) + KINDS),
        "box_low": Param((), "lower corner of the search box (empty: discount annealing)"),
        "box_high": Param((), "upper corner of the search box (empty: discount annealing)"),
        "scale": Param("box", "step preconditioner: box-normalised coordinates, or plain gradient",
                       choices=("box", "none")),
        "anneal_steps": Param(1000, "no box: discount-annealing gradient steps per chain", low=1),
    }
    grid: ClassVar[Mapping[str, Any]] = {"b": (0.0, 0.2, 0.4)}
    stochastic: ClassVar[bool] = True
    perturbation_parameter: ClassVar[str | None] = "b"

    def supports(self, spec: Any) -> str | None:
        return policy_search_limit(spec.n_states)

    def defaults_for(self, settings: Mapping[str, Any]) -> dict[str, Any]:
        # A problem without its own search box is searched from annealed chains: fewer, longer runs.
        if tuple(settings.get("box_low", ())) or tuple(settings.get("box_high", ())):
            return {}
        return {"n_init": _ANNEAL_CHAINS, "n_steps": _ANNEAL_N_STEPS}

    # ------------------------------------------------------------------ synthesis
    def synthesize(self, env: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        spec = env.spec
        m, p = spec.n_inputs, spec.n_outputs
        par = search_form(params["parametrisation"], params["order"], m, p, spec.n_states)
        box = search_box(params["box_low"], params["box_high"], par)
        level = PerturbationLevel.of(params["b"], m)  # one level per input channel
        b = level.levels
        n_init, n_steps, n_pert = params["n_init"], params["n_steps"], params["n_pert"]
        # Diagonal preconditioner: 'box' steps in coordinates normalised by the box widths
        # (theta_k / w_k), 'none' is the seed's plain gradient step (and the only one without a box).
        precond = np.ones(par.n_theta)
        seed_rule = params["step_rule"] == "seed"
        if box is not None and params["scale"] == "box" and not seed_rule:
            width = np.where(box[1] > box[0], box[1] - box[0], 1.0)
            precond = (width / width.max()) ** 2
        rng = np.random.default_rng(seed)
        sampler = _Sampler(params["perturbation"], level, n_pert, rng)
        start_evals = env.evaluations

        def objective(th: np.ndarray, gradient: bool, draw: _Draw) -> tuple[np.ndarray, np.ndarray | None]:
            """Expected cost over the drawn plants (inf unless every one is stable) and its gradient."""
            return expected_cost(env, par, th, draw, gradient=gradient)

        # 1. starting chains: random draws in the box, or annealed policies (module docstring).
        if box is not None:
            theta, J, g, draw, n_nominal = _box_starts(env, par, box, n_init, b, rng, sampler, objective)
            eta = np.full(theta.shape[0], params["step"])
            annealing: dict[str, Any] = {}
        else:
            theta, J, g, draw, n_nominal, annealing = _annealed_starts(env, par, n_init, params["anneal_steps"],
                                                                      rng, sampler, objective)
            norm = np.linalg.norm(g, axis=1)
            eta = _FIRST_STEP * np.linalg.norm(theta, axis=1) / np.where(norm > 0, norm, 1.0)
        n_stable = int(theta.shape[0])
        starts = theta.copy()  # Algorithm 1 keeps the best policy seen: the starting draws are candidates too

        # 2. gradient steps, all chains at once. A chain whose cost is infinite on the current
        #    draw (a freshly sampled plant it does not stabilise) has no gradient and waits.
        accepted = reverted = 0
        previous = theta.copy()  # each chain's iterate before its last accepted step
        for it in range(n_steps):
            if sampler.random and it > 0:
                draw = sampler.draw()
                J, g = objective(theta, True, draw)
            if sampler.random and it > 0 and not seed_rule:
                # A new plant the chain no longer stabilises shows its last step went too far
                # towards the edge of the support: undo that step (the restoring force that keeps
                # the margins out), and halve the chain's step size.
                back = ~np.isfinite(J) & np.any(previous != theta, axis=1)
                if back.any():
                    theta[back] = previous[back]
                    J[back], g[back] = objective(theta[back], True, draw)
                    eta[back] *= 0.5
                    reverted += int(back.sum())
            live = np.isfinite(J)
            trial = theta - eta[:, None] * (precond * g)
            if params["step_rule"] in ("fixed", "seed"):
                previous = np.where(live[:, None], theta, previous)
                theta = np.where(live[:, None], trial, theta)
                accepted += int(live.sum())
                if not sampler.random:
                    J, g = objective(theta, True, draw)
                continue
            Jt, gt = objective(trial, not sampler.random, draw)
            ok = live & (Jt < J)
            accepted += int(ok.sum())
            previous[ok] = theta[ok]
            theta[ok] = trial[ok]
            if not sampler.random:
                J[ok], g[ok] = Jt[ok], gt[ok]
            eta = np.where(ok, 2.0 * eta, 0.5 * eta)

        # 3. best chain by the expected cost on a fresh draw (the training objective), nominal
        #    stability required. Chains trained on random draws sit close to the edge of the sampled
        #    support, so a fresh draw can contain a plant that no chain stabilises; then the chains
        #    are ranked by how many final plants they destabilise, then by their mean cost on the
        #    others, and `info["final_unstable_samples"]` says so.
        # 2b. deterministic objectives (quadrature, support, step): polish the best chains by L-BFGS on
        #     the same exact expected cost and gradient.
        polished = 0
        if sampler.deterministic:
            J_now, _ = objective(theta, False, draw)
            for i in np.argsort(J_now)[:_POLISH_CHAINS]:
                if np.isfinite(J_now[i]):
                    theta[i], used = _polish(lambda th: objective(th, True, draw), theta[i], np.sqrt(precond),
                                             _POLISH_ITERATIONS)
                    polished += used

        # The final chains and the starting draws are ranked together on one evaluation set, so the
        # result is never worse on it than the best draw the search started from.
        candidates = theta if seed_rule else np.vstack([theta, starts])
        unstable, mean_ok, nominal_ok = _rank(env, par, candidates, sampler.draw())
        order = np.lexsort((mean_ok, unstable))
        if not nominal_ok[order[0]]:
            raise MethodError("rl-search: every chain ended with an unstable nominal loop; lower step or use "
                              "step_rule=backtracking")
        best = int(order[0])
        dense_checked = 0
        if sampler.kind == "support" and level.active:
            # The quadrature nodes are a finite set: the result must also be stable on a dense grid of
            # the whole support (docs/rl-search.md); the best candidates are checked in rank order.
            dense = _dense_support(level)
            passing = [int(i) for i in order[:_DENSE_CHECKED] if unstable[i] == 0
                       and _rank(env, par, candidates[i:i + 1], dense)[0][0] == 0]
            dense_checked = min(_DENSE_CHECKED, order.size)
            if passing:
                best = passing[0]
            else:
                unstable[best] = max(int(unstable[best]), 1)  # not stable over the support: no finite objective
        J_best = float(mean_ok[best]) if unstable[best] == 0 else math.inf
        finite_end = int((unstable[:theta.shape[0]] == 0).sum())
        return Synthesis(
            controller=par.controller(candidates[best], spec.dt),
            iterations=n_steps,
            evaluations=env.evaluations - start_evals,
            converged=None,
            solver_status=f"budget: {int(params['n_steps'])} gradient steps ({params['step_rule']}) from "
                          f"{n_stable} starting chains; {finite_end} finite at the end"
                          + ("; best is a starting draw" if best >= theta.shape[0] and n_steps else ""),
            info={"stabilising_inits": n_stable, "nominally_stabilising_inits": n_nominal, "n_init": n_init,
                  "theta": candidates[best].tolist(), "objective": J_best, "parametrisation": par.name,
                  "final_unstable_samples": int(unstable[best]),
                  "perturbation": params["perturbation"], "b": b.tolist(), "accepted_steps": accepted,
                  "reverted_steps": reverted, "chains_started": n_stable, "chains_finite_at_end": finite_end,
                  "best_is_start": bool(best >= theta.shape[0] or not n_steps), "dense_support_checked": dense_checked,
                  "polish_calls": polished,
                  **annealing},
        )


_Draw = tuple[np.ndarray, np.ndarray, np.ndarray]
# Support mode: candidates checked on the dense grid, and its points per channel (2 inputs: 41^2).
_DENSE_CHECKED = 20
_DENSE_POINTS = 201


# Deterministic modes: chains polished by L-BFGS after the gradient steps, and its iterations.
_POLISH_CHAINS = 5
_POLISH_ITERATIONS = 300


def _polish(objective: Any, theta0: np.ndarray, scale: np.ndarray, maxiter: int) -> tuple[np.ndarray, int]:
    """L-BFGS from ``theta0`` in the coordinates ``theta = scale * y``; returns the best finite point
    evaluated (an infinite cost is reported to the line search as a large finite one, so it backtracks)
    and the number of objective calls."""
    best = [float(objective(theta0[None])[0][0]), theta0.copy()]
    calls = [1]

    def fun(y: np.ndarray) -> tuple[float, np.ndarray]:
        th = scale * y
        J, g = objective(th[None])
        calls[0] += 1
        if not np.isfinite(J[0]):
            return 1e6 * abs(best[0]), np.zeros_like(y)
        if J[0] < best[0]:
            best[0], best[1] = float(J[0]), th.copy()
        return float(J[0]), scale * g[0]

    scipy.optimize.minimize(fun, theta0 / scale, jac=True, method="L-BFGS-B",
                            options={"maxiter": maxiter, "ftol": 1e-15, "gtol": 1e-12})
    return best[1], calls[0]


def _rank(env: Any, par: Any, theta: np.ndarray, draw: _Draw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per policy: the number of plants of ``draw`` it destabilises (``S + 1`` more if its nominal loop is
    unstable), its weighted mean cost over the plants it stabilises, and whether its nominal loop is stable."""
    gains, var, w = draw
    c, s = theta.shape[0], w.size
    nominal_ok = env.policy_cost(par, theta, gradient=False).stable
    res = env.policy_cost(par, np.repeat(theta, s, axis=0), np.tile(gains, (c, 1)), np.tile(var, (c, 1)),
                          gradient=False)
    ok = res.stable.reshape(c, s)
    unstable = (~ok).sum(axis=1) + np.where(nominal_ok, 0, s + 1)
    with np.errstate(invalid="ignore"):
        mean_ok = np.where(ok, res.cost.reshape(c, s), 0.0) @ w / np.maximum(ok @ w, 1e-300)
    return unstable, mean_ok, nominal_ok


def _dense_support(level: PerturbationLevel) -> _Draw:
    """Evenly spaced input gains over the whole support ``prod [1 - b_i, 1 + b_i]`` (ends included):
    `_DENSE_POINTS` per channel for one input, fewer per channel for several (at most about 2000 plants)."""
    b = level.levels
    per = max(3, min(_DENSE_POINTS, int(round(2000 ** (1.0 / b.size)))))
    grids = np.meshgrid(*[np.linspace(1.0 - bi, 1.0 + bi, per) for bi in b], indexing="ij")
    gains = np.stack([g.ravel() for g in grids], axis=1)
    return gains, np.zeros_like(gains), np.full(gains.shape[0], 1.0 / gains.shape[0])


def _box_starts(env: Any, par: Any, box: tuple[np.ndarray, np.ndarray], n_init: int, b: np.ndarray,
                rng: np.random.Generator, sampler: "_Sampler", objective: Any) -> tuple[Any, ...]:
    """Step 1 with a box: one batched nominal screen of ``n_init`` uniform draws, then the perturbed
    objective on the first draw; only policies with a finite expected cost start (seed Algorithm 1
    keeps the best reward, and an infinite cost can never be it)."""
    low, high = box
    theta0 = rng.uniform(low, high, size=(n_init, par.n_theta))
    theta = theta0[env.policy_cost(par, theta0, gradient=False).stable]
    n_nominal = int(theta.shape[0])
    draw = sampler.draw()
    J = g = None
    if n_nominal:
        J, g = objective(theta, True, draw)
        keep = np.isfinite(J)
        theta, J, g = theta[keep], J[keep], g[keep]
    if not n_nominal or theta.shape[0] == 0:
        what = "stabilises the plant" if n_nominal == 0 else \
            f"keeps the loop stable for every sampled input perturbation (b = {b.tolist()}; {n_nominal} " \
            f"stabilise the nominal plant)"
        raise MethodError(f"rl-search: none of the {n_init} initial policies drawn in the box "
                          f"{low.tolist()}..{high.tolist()} {what}; raise n_init or change the box")
    return theta, J, g, draw, n_nominal


def _annealed_starts(env: Any, par: Any, chains: int, budget: int, rng: np.random.Generator, sampler: "_Sampler",
                     objective: Any) -> tuple[Any, ...]:
    """Step 1 without a box: ``chains`` tiny random policies annealed to stabilising ones, nominally
    and then on the first draw's plants (`bench.toolkit.stabilise.anneal`; module docstring)."""
    nominal = anneal(env, par, start_points(rng, chains, par.n_theta, _START_SCALE), max_steps=budget)
    theta = nominal.theta[nominal.reached]
    n_nominal = int(theta.shape[0])
    draw = sampler.draw()
    steps, raises = nominal.steps, nominal.raises
    if draw[2].size > 1 or np.any(draw[1]) or np.any(draw[0] != 1.0):
        try:
            robust = anneal(env, par, theta, draw=draw, max_steps=budget)
        except MethodError as exc:
            raise MethodError(f"rl-search: {n_nominal} annealed policies stabilise the nominal plant, but {exc}") \
                from None
        theta = robust.theta[robust.reached]
        steps, raises = steps + robust.steps, raises + robust.raises
    J, g = objective(theta, True, draw)
    info = {"annealing_steps": steps, "annealing_raises": raises,
            "first_discounts": nominal.first_discount.tolist(), "annealed_chains": int(theta.shape[0])}
    return theta, J, g, draw, n_nominal, info


def _lobatto(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Lobatto nodes and weights on ``[-1, 1]`` (both ends among the ``n`` nodes; exact for
    polynomials of degree ``2n - 3``): the interior nodes are the roots of ``P'_{n-1}``, the weights
    ``2 / (n (n - 1) P_{n-1}(x)^2)`` (Abramowitz & Stegun 25.4.32)."""
    P = np.polynomial.legendre.Legendre.basis(n - 1)
    x = np.concatenate([[-1.0], np.sort(P.deriv().roots().real), [1.0]])
    return x, 2.0 / (n * (n - 1) * P(x) ** 2)


class _Sampler:
    """Perturbation samples for one evaluation: input gains (S, m), step variances (S, m), weights (S,)."""

    def __init__(self, kind: str, level: PerturbationLevel, n_pert: int, rng: np.random.Generator) -> None:
        self.kind, self.level, self.n, self.rng = kind, level, n_pert, rng
        b, m = level.levels, level.n_channels
        self.random = kind in ("episode", "disk") and level.active and n_pert > 1
        # A fixed, perturbed objective (not the nominal one, which the seed's search leaves as it is).
        self.deterministic = kind in ("quadrature", "support", "step") and level.active
        if not level.active:
            self.fixed = (np.ones((1, m)), np.zeros((1, m)), np.ones(1))
        elif kind == "step":
            self.fixed = (np.ones((1, m)), level.step_variance()[None], np.ones(1))
        elif kind in ("quadrature", "support"):
            x, w = np.polynomial.legendre.leggauss(n_pert) if kind == "quadrature" else _lobatto(max(n_pert, 3))
            grids = np.meshgrid(*[1.0 + bi * x for bi in b], indexing="ij")
            weights = np.prod(np.meshgrid(*[w / 2.0] * m, indexing="ij"), axis=0)
            gains = np.stack([gr.ravel() for gr in grids], axis=1)
            self.fixed = (gains, np.zeros_like(gains), weights.ravel())
        elif n_pert == 1:
            self.fixed = (np.ones((1, m)), np.zeros((1, m)), np.ones(1))

    def draw(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.random:
            return self.fixed
        # the nominal plant is always one of the samples (the first)
        if self.kind == "episode":
            gains = self.level.draw(self.rng, self.n, nominal_first=True)
        else:  # disk: Delta ~ U[1/m_d, m_d], m_d = 1 + b
            gains = self.level.draw_disk(self.rng, self.n, nominal_first=True)
        return gains, np.zeros_like(gains), np.full(self.n, 1.0 / self.n)


ENTRY = RlSearch
