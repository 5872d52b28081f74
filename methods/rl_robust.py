"""``rl-robust``: a model-free policy search that takes a disk-margin target and meets it at least cost.

Model-free: the method receives only the `bench.toolkit.environment.Environment` (sizes, sample time,
oracles); it never imports ``problems``. Where ``rl-search`` makes the loop robust indirectly, by
averaging the cost over randomly perturbed plants (the seed's knob ``b``, Section III-C), this method
is given the target ``m_d`` (a disk gain margin at the plant input) and measures the quantity that
defines it: the loop's response to a probe added at the plant input, the input sensitivity ``S_i``,
whose peak ``||S_i - I/2||_inf = 1/alpha`` gives the symmetric disk margin
``m_d = (2 + alpha)/(2 - alpha)`` (seed, Section II; `bench.kernel.margins`). It then solves

    minimise J(theta)  subject to  sigma_max(S_i(theta, e^{j w}) - I/2) <= 1/alpha_t  for all w,

``alpha_t`` the target's disk size, with the local search of `bench.toolkit.margin_search` (SLSQP on
``log J``, the constraint imposed on a frequency grid plus the peaks found, re-solved until the
measured peak meets the target; the same search as ``structured-frontier``, which computes the same
quantities from the plant). What the agent sees beyond ``rl-search``:

``oracle=exact`` (the paper's abstraction: exact expected values, no noise)
    ``policy_cost`` (cost and gradient, as ``rl-search``); ``input_sensitivity`` (``S_i`` at frequencies
    the agent chooses and its gradient: the steady-state response to a sinusoidal probe at the
    plant input, differentiated as the cost is); ``sensitivity_peak`` (the peak of ``S_i - I/2`` and
    its frequency: what power-iteration experiments converge to). Instability is seen only as an
    infinite cost or an unmeasurable response; the closed loop's poles are never seen.
``oracle=rollout`` (finite data, the plant's noise)
    ``rollout`` (per-episode average costs) and ``probe`` (``S_i`` estimated from multisine experiments,
    one input channel at a time; `bench.toolkit.probe.probe_sensitivity`). Every call within one start
    uses the same noise (common random numbers), so the estimated cost and response are smooth
    functions of ``theta``: the search minimises this sample-average problem (sample-average
    approximation; A. Shapiro, D. Dentcheva, A. Ruszczynski, *Lectures on Stochastic Programming*,
    2009, Chapter 5), with gradients by central differences (``2 n_theta + 1`` controllers per
    call, simulated together). The probe amplitude is scaled once per start so that the estimated
    response's median relative standard error is ``probe_rse``. Every measured ``sigma_max(S_i - I/2)``
    is taken at its upper confidence bound ``sigma + z ||se||`` (``z = check_z``), in the constraints
    and in the margin check, which probes every bin of the period with ``check_periods`` periods: a
    policy is accepted only if that bound meets the target at every bin.

Starts, as ``rl-search``'s: with a search box (the seed's problems carry theirs), uniform draws in the
box with ``numpy.random.default_rng(seed)``, screened for stability (exact: one batched
``policy_cost`` call on ``n_screen`` draws; rollout: short episodes in batches, with the block
divergence test of ``rl-rollout``), the first ``n_starts`` kept; without a box (exact mode only),
discount annealing (`bench.toolkit.stabilise`). The cheapest start whose measured margin meets the
target is returned; none meeting it is a `MethodError` (a failed row).

A relative target (``m_d_factor`` times the LQG controller's margin) is a specification: the harness
turns it into the absolute ``m_d`` before the method starts (`bench.toolkit.targets.absolute_target`),
so the method is told one number, the target, and nothing about the plant. For several inputs the
constraint bounds the unstructured norm, whose margin is a lower bound on the scorer's
all-channels-at-once margin. See docs/rl-robust.md for the design and the measurements.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping

import numpy as np

from bench.kernel import blas_threads
from bench.kernel.errors import InvalidDataError, MethodError
from bench.kernel.margins import alpha_of, m_d_of
from bench.toolkit.frequencies import frequency_grid
from bench.toolkit.margin_search import solve_start
from bench.toolkit.method import ModelFreeMethod, Series, Synthesis
from bench.toolkit.parameters import Param
from bench.toolkit.policies import (
    KINDS,
    Parametrisation,
    policy_search_limit,
    search_box,
    search_form,
)
from bench.toolkit.stabilise import anneal, start_points
from bench.toolkit.targets import RELATIVE_TARGETS, TARGET_PARAMETERS

_ORACLES = ("exact", "rollout")
# Central-difference step in box-normalised coordinates (rollout mode): the sample-average cost and
# response are smooth in theta, so truncation error is O(h^2) and rounding error O(eps/h).
_FD_STEP = 1e-5
# Screening episodes (rollout mode): episodes, averaged steps (4 blocks), burn-in, draws per batch.
_SCREEN = (2, 800, 200, 256)
# Divergence test of a rollout: last block's mean cost above this times the second block's.
_GROWTH = 2.0


def _sigma(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Largest singular value of each ``M[f]`` (F, m, m) and its left/right singular vectors (F, m)."""
    if M.shape[-1] == 1:  # the SVD of a scalar
        sig = np.abs(M[:, 0, 0])
        return sig, (M[:, 0, 0] / np.maximum(sig, 1e-300))[:, None], np.ones((M.shape[0], 1))
    U, s, Vh = np.linalg.svd(M)
    return s[:, 0], U[:, :, 0], np.conj(Vh[:, 0, :])


def _upper(S: np.ndarray, stderr: np.ndarray, z: float) -> np.ndarray:
    """``sigma_max(S - I/2) + z ||se||_F`` per frequency: an upper confidence bound on the measured peak.

    ``sigma_max`` is 1-Lipschitz in the matrix's Frobenius norm, so ``z`` standard errors of every
    entry move it by at most ``z ||se||_F``.
    """
    return _sigma(S - 0.5 * np.eye(S.shape[-1]))[0] + z * np.linalg.norm(stderr, axis=(1, 2))


class _ExactLoop:
    """The `bench.toolkit.margin_search.MarginLoop` of ``oracle=exact``: every number from the environment."""

    radius = None

    def __init__(self, env: Any, par: Parametrisation) -> None:
        self.env, self.par, self.dt, self.m = env, par, env.spec.dt, env.spec.n_inputs
        self.j_ref = 1.0
        self._last: tuple[bytes, Any] | None = None

    def cost(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        r = self.env.policy_cost(self.par, theta[None])
        return float(r.cost[0]), r.gradient[0]

    def sensitivity_peaks(self, theta: np.ndarray, freqs: np.ndarray,
                          grad: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        # SLSQP asks for the values and then the gradient at the same point: one measurement serves both.
        key = theta.tobytes() + freqs.tobytes()
        if self._last is None or self._last[0] != key:
            self._last = (key, self.env.input_sensitivity(self.par, theta[None], freqs, gradient=True))
        res = self._last[1]
        F = freqs.size
        if not res.stable[0]:
            return np.full(F, math.inf), np.zeros((F, self.par.n_theta))
        sig, u, v = _sigma(res.response[0] - 0.5 * np.eye(self.m))
        # d sigma_max = Re(u' dS v) for a simple largest singular value.
        g = np.einsum("fa,fabi,fb->fi", np.conj(u), res.gradient[0], v).real
        return sig, g

    def exact_alpha(self, theta: np.ndarray) -> tuple[float, float]:
        peak = self.env.sensitivity_peak(self.par.controller(theta, self.dt))
        value = float(peak.value[0])
        return (1.0 / value if math.isfinite(value) and value > 0 else 0.0), float(peak.frequency[0])


class _RolloutLoop:
    """The `MarginLoop` of ``oracle=rollout``: sample-average costs and probe estimates, central differences.

    ``width`` maps box-normalised steps to ``theta`` (the differences are taken in those coordinates).
    """

    radius = None

    def __init__(self, env: Any, par: Parametrisation, width: np.ndarray, params: Mapping[str, Any],
                 seed: int) -> None:
        self.env, self.par, self.dt, self.m = env, par, env.spec.dt, env.spec.n_inputs
        self.p = params
        self.seed = seed
        self.j_ref = 1.0
        n = par.n_theta
        self.offsets = np.vstack([np.zeros(n), _FD_STEP * np.diag(width), -_FD_STEP * np.diag(width)])
        self.h = _FD_STEP * width
        self.amplitude = float(params["probe_amplitude"])
        self._last: tuple[bytes, Any] | None = None

    def _controllers(self, theta: np.ndarray) -> list[Any]:
        return [self.par.controller(th, self.dt) for th in theta[None] + self.offsets]

    def _differences(self, values: np.ndarray) -> np.ndarray:
        """Central differences along each parameter of ``values`` (2n+1, ...), one-sided where a side is not finite."""
        n = self.par.n_theta
        f0, fp, fm = values[0], values[1:n + 1], values[n + 1:]
        with np.errstate(invalid="ignore"):
            central = (fp - fm) / (2.0 * self.h.reshape((-1,) + (1,) * (values.ndim - 1)))
            forward = (fp - f0) / self.h.reshape((-1,) + (1,) * (values.ndim - 1))
            backward = (f0 - fm) / self.h.reshape((-1,) + (1,) * (values.ndim - 1))
        g = np.where(np.isfinite(central), central, np.where(np.isfinite(forward), forward, backward))
        return np.nan_to_num(np.moveaxis(g, 0, -1), nan=0.0, posinf=0.0, neginf=0.0)

    def cost(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        p = self.p
        out = self.env.rollout(self._controllers(theta), episodes=p["episodes"], steps=p["episode_steps"],
                               seed=self.seed, burn_in=p["burn_in"], blocks=4)
        bad = ~np.all(np.isfinite(out), axis=(1, 2)) | np.any(out[..., 3] > _GROWTH * out[..., 1], axis=1)
        J = np.where(bad, np.inf, out.mean(axis=(1, 2)))
        if not math.isfinite(J[0]):
            return math.inf, np.zeros(self.par.n_theta)
        return float(J[0]), self._differences(J)

    def measure(self, theta: np.ndarray, freqs: np.ndarray, *, period: int, periods: int,
                offsets: bool = True) -> Any:
        ctrls = self._controllers(theta) if offsets else [self.par.controller(theta, self.dt)]
        return self.env.probe(ctrls, freqs, period=period, periods=periods, burn_in=self.p["burn_in"],
                              amplitude=self.amplitude, seed=self.seed + 1)

    def sensitivity_peaks(self, theta: np.ndarray, freqs: np.ndarray,
                          grad: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        key = theta.tobytes() + freqs.tobytes()
        if self._last is None or self._last[0] != key:
            res = self.measure(theta, freqs, period=self.p["probe_period"], periods=self.p["probe_periods"])
            sig = np.array([_upper(S, se, self.p["check_z"]) if ok else np.full(freqs.size, math.inf)
                            for S, se, ok in zip(res.response, res.stderr, res.stable)])
            self._last = (key, sig)
        sig = self._last[1]
        if not math.isfinite(sig[0].max()):
            return np.full(freqs.size, math.inf), np.zeros((freqs.size, self.par.n_theta))
        return sig[0], self._differences(sig)

    def calibrate(self, theta: np.ndarray, freqs: np.ndarray) -> float:
        """Scale the probe amplitude so that the median relative standard error of ``S_i - I/2`` is ``probe_rse``.

        Returns the new amplitude, or NaN if the loop diverged in the experiment (the start is dropped).
        """
        res = self.measure(theta, freqs, period=self.p["probe_period"], periods=self.p["probe_periods"],
                           offsets=False)
        if not res.stable[0]:
            return math.nan
        M = res.response[0] - 0.5 * np.eye(self.m)
        rse = float(np.median(np.linalg.norm(res.stderr[0], axis=(1, 2)) / np.linalg.norm(M, axis=(1, 2))))
        self.amplitude *= max(rse / self.p["probe_rse"], 1e-3)
        self._last = None
        return self.amplitude

    def exact_alpha(self, theta: np.ndarray) -> tuple[float, float]:
        """``1 /`` the upper confidence bound of the peak, from a longer probe on every bin of the period."""
        period = self.p["probe_period"]
        bins = 2.0 * math.pi * np.arange(1, period // 2) / period
        res = self.measure(theta, bins, period=period, periods=self.p["check_periods"], offsets=False)
        if not res.stable[0]:
            return 0.0, math.nan
        upper = _upper(res.response[0], res.stderr[0], self.p["check_z"])
        k = int(np.argmax(upper))
        return 1.0 / upper[k], float(res.frequencies[k])


class RlRobust(ModelFreeMethod):
    """Least-cost policy meeting a disk-margin target, from cost and probe measurements (model-free)."""

    name: ClassVar[str] = "rl-robust"
    series: ClassVar[Series] = Series(split_by=("oracle",))
    summary: ClassVar[str] = ("model-free: min cost s.t. disk margin >= m_d, measured by probes at the plant "
                              "input (exact or from rollouts)")
    parameters: ClassVar[Mapping[str, Param]] = {
        **TARGET_PARAMETERS,
        "oracle": Param("exact", "exact oracles, or rollouts and probe experiments", choices=_ORACLES),
        "n_starts": Param(4, "SLSQP starts (the first stabilising draws)", low=1),
        "n_screen": Param(10000, "policies drawn in the box and screened for stability", low=1),
        "order": Param(0, "controller order (0: full order n if n <= 10, else 4)", low=0),
        "parametrisation": Param("auto", "form (auto by size)", choices=("auto",) + KINDS),
        "box_low": Param((), "lower corner of the search box (empty: discount annealing)"),
        "box_high": Param((), "upper corner of the search box (empty: discount annealing)"),
        "maxiter": Param(200, "SLSQP iterations per solve", low=1),
        "n_freq": Param(128, "frequencies of the coarse constraint grid on (0, pi]", low=1),
        "anneal_steps": Param(1000, "no box: discount-annealing gradient steps per chain", low=1),
        "episodes": Param(8, "rollout: episodes per cost estimate", low=1),
        "episode_steps": Param(2000, "rollout: averaged steps per episode (a multiple of 4)", low=4),
        "burn_in": Param(500, "rollout: steps before averaging or recording", low=0),
        "probe_period": Param(1024, "rollout: samples per probe period (resolution 2 pi / period)", low=8),
        "probe_periods": Param(4, "rollout: probe periods recorded per estimate", low=2),
        "probe_amplitude": Param(1.0, "rollout: first probe amplitude per sinusoid (then calibrated)",
                                 low=0.0, low_open=True),
        "probe_rse": Param(0.01, "rollout: median relative standard error the probe is scaled to",
                           low=0.0, low_open=True),
        "check_periods": Param(16, "rollout: periods of the margin check (every bin of the period)", low=2),
        "check_z": Param(2.0, "rollout: standard errors added to each measured peak", low=0.0),
    }
    grid: ClassVar[Mapping[str, Any]] = {"m_d_factor": RELATIVE_TARGETS}
    stochastic: ClassVar[bool] = True

    def supports(self, spec: Any, params: Mapping[str, Any] | None = None) -> str | None:
        limit = policy_search_limit(spec.n_states)
        if limit is not None:
            return limit
        params = params or {}
        if params.get("oracle") == "rollout" and not (tuple(params.get("box_low", ())) or
                                                      tuple(params.get("box_high", ()))):
            return ("oracle=rollout needs a search box (box_low, box_high): there is no rollout-only way here to "
                    "find a first stabilising policy")
        return None

    def synthesize(self, env: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        target = float(params["m_d"])
        if not target > 1.0:
            raise InvalidDataError("m_d", f"rl-robust needs an absolute target m_d > 1, got {target!r} (under the "
                                          f"harness a relative m_d_factor is turned into one before the method runs)")
        if params["episode_steps"] % 4:
            raise InvalidDataError("episode_steps", f"must be a multiple of 4, got {params['episode_steps']}")
        alpha_t = alpha_of(target)
        spec = env.spec
        par = search_form(params["parametrisation"], params["order"], spec.n_inputs, spec.n_outputs, spec.n_states)
        box = search_box(params["box_low"], params["box_high"], par)
        rollout = params["oracle"] == "rollout"
        rng = np.random.default_rng(seed)
        if box is not None:
            low, high = box
            starts = (_rollout_starts if rollout else _exact_starts)(env, par, box, params, rng, seed)
            centre = 0.5 * (low + high)
            width = np.where(high > low, 0.5 * (high - low), 1.0)
        elif rollout:
            raise MethodError(self.supports(spec, params))
        else:
            annealed = anneal(env, par, start_points(rng, params["n_starts"], par.n_theta, 1e-3),
                              max_steps=params["anneal_steps"])
            starts = annealed.theta[annealed.reached]
            centre, width = np.zeros(par.n_theta), np.ones(par.n_theta)
        grid = frequency_grid(params["n_freq"])
        results = []
        with blas_threads.limited(1):  # every matrix here is small: one BLAS thread is faster
            for i, theta0 in enumerate(starts):
                if rollout:
                    loop: Any = _RolloutLoop(env, par, width, params, seed=1000 * seed + 2 * i)
                    # Rollout mode constrains the probe's bins: the grid rounded to them (`probe_bins`).
                    freqs = np.unique(np.clip(np.rint(grid * params["probe_period"] / (2 * math.pi)), 1,
                                              params["probe_period"] // 2 - 1)) * 2 * math.pi / params["probe_period"]
                    if not math.isfinite(loop.calibrate(theta0, freqs)):
                        results.append({"theta": theta0, "J": math.inf, "alpha": 0.0, "feasible": False,
                                        "iterations": 0})
                        continue
                else:
                    loop, freqs = _ExactLoop(env, par), grid
                results.append(solve_start(loop, theta0, centre, width, alpha_t, freqs, params["maxiter"]))
        feasible = [r for r in results if r["feasible"]]
        usage = env.usage()
        if not feasible:
            best_alpha = max(r["alpha"] for r in results)
            raise MethodError(f"rl-robust: no start reached m_d >= {target:.6g} with {par.name} (best measured m_d "
                              f"{m_d_of(best_alpha):.6g} over {len(results)} starts, oracle={params['oracle']})")
        best = min(feasible, key=lambda r: r["J"])
        return Synthesis(
            controller=par.controller(best["theta"], spec.dt),
            iterations=sum(r["iterations"] for r in results),
            evaluations=usage.evaluations,
            converged=best["success"],
            solver_status=f"SLSQP: {best['status']}",
            info={"theta": best["theta"].tolist(), "parametrisation": par.name, "oracle": params["oracle"],
                  "target_m_d": target, "measured_m_d": m_d_of(best["alpha"]), "measured_cost": best["J"],
                  "starts_tried": len(results), "feasible_starts": len(feasible), "rounds": best["rounds"],
                  "start_costs": [r["J"] if r["feasible"] else None for r in results], **usage.to_dict()},
        )


def _exact_starts(env: Any, par: Parametrisation, box: tuple[np.ndarray, np.ndarray], params: Mapping[str, Any],
                  rng: np.random.Generator, seed: int) -> np.ndarray:
    """The first ``n_starts`` of ``n_screen`` uniform draws in the box whose loop is stable (one batched call)."""
    low, high = box
    draws = rng.uniform(low, high, size=(params["n_screen"], par.n_theta))
    stable = draws[env.policy_cost(par, draws, gradient=False).stable]
    if stable.shape[0] == 0:
        raise MethodError(f"rl-robust: none of the {params['n_screen']} policies drawn in the box {low.tolist()}.."
                          f"{high.tolist()} stabilises the plant; raise n_screen or change the box")
    return stable[:params["n_starts"]]


def _rollout_starts(env: Any, par: Parametrisation, box: tuple[np.ndarray, np.ndarray], params: Mapping[str, Any],
                    rng: np.random.Generator, seed: int) -> np.ndarray:
    """The first ``n_starts`` uniform draws in the box that pass a short rollout screen (no divergence seen)."""
    low, high = box
    episodes, steps, burn_in, batch = _SCREEN
    kept: list[np.ndarray] = []
    drawn = 0
    while drawn < params["n_screen"] and len(kept) < params["n_starts"]:
        size = min(batch, params["n_screen"] - drawn)
        draws = rng.uniform(low, high, size=(size, par.n_theta))
        drawn += size
        out = env.rollout([par.controller(th, env.spec.dt) for th in draws], episodes=episodes, steps=steps,
                          seed=seed, burn_in=burn_in, blocks=4)
        ok = np.all(np.isfinite(out), axis=(1, 2)) & np.all(out[..., 3] <= _GROWTH * out[..., 1], axis=1)
        kept.extend(draws[ok])
    if not kept:
        raise MethodError(f"rl-robust: none of the {drawn} policies drawn in the box {low.tolist()}..{high.tolist()} "
                          f"passed the rollout screen; raise n_screen or change the box")
    return np.array(kept[:params["n_starts"]])


ENTRY = RlRobust
