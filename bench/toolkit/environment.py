"""The model-free boundary: what an RL agent may see of a problem.

`Environment` is what a model-free method receives. Its public surface is the interface (``spec``:
input, output and state counts, sample time, an opaque id) and oracles that answer with costs
(negative rewards), exact reward gradients for a parametrised policy, rollouts, and the loop's
response to a probe added at the plant input (exact, or from simulated experiments:
`bench.toolkit.probe`). Every answer
goes through one `Meter`, which counts evaluations, rollouts and environment steps.

`make_environment` builds one around a `Problem`, its oracles closing over the plant. Under the
harness a model-free method never receives that object: it runs in a separate process with an
`Environment` whose oracles forward each call over a pipe to the harness
(`bench.harness.isolation`), which answers from its own `make_environment` and keeps the counts
that are stored with the row. What the boundary prevents and what it cannot: docs/environment.md;
`tests/test_boundary.py` tries every path.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError
from bench.kernel.scoring import exact_cost
from bench.toolkit.oracle import cached_oracle
from bench.toolkit.probe import (
    Peak,
    ProbeResult,
    SensitivityResult,
    exact_peak,
    exact_sensitivity,
    probe_sensitivity,
)
from bench.toolkit.rollout import LinearPlant, rollout_costs


@dataclass(frozen=True)
class EnvSpec:
    """The interface an agent knows: sizes, sample time, and an opaque id.

    Attributes
    ----------
    name : str
        An opaque id of this environment (``"env-"`` and random hex digits, new for every
        environment): not the problem's name, which would let a method look the plant up.
    n_inputs, n_outputs : int
        Plant inputs ``m`` and measurements ``p``.
    dt : float
        Sample time.
    n_states : int
        The dimension ``n`` of the plant's hidden state: what sizes a policy (a full-order policy has
        ``n`` states; `bench.toolkit.policies.default_order`). It reveals no matrix.
    """

    name: str
    n_inputs: int
    n_outputs: int
    dt: float
    n_states: int


@dataclass(frozen=True)
class Usage:
    """What an environment's oracles were asked for.

    Attributes
    ----------
    evaluations : int
        Controllers or policies evaluated (an exact cost, a batch row, a controller rolled out).
    rollouts : int
        Simulated episodes (controllers times episodes).
    steps : int
        Simulated environment steps (episodes times ``burn_in + steps``).
    calls : int
        Oracle calls.
    """

    evaluations: int = 0
    rollouts: int = 0
    steps: int = 0
    calls: int = 0

    def to_dict(self) -> dict[str, int]:
        """``{"evaluations": ..., "rollouts": ..., "steps": ..., "calls": ...}``."""
        return {"evaluations": self.evaluations, "rollouts": self.rollouts, "steps": self.steps,
                "calls": self.calls}


def _rollout_usage(args: tuple[Any, ...], result: Any) -> tuple[int, int, int]:
    ctrls, episodes, steps, _seed, burn_in = args[:5]
    n = len(ctrls) * int(episodes)
    return len(ctrls), n, n * (int(burn_in) + int(steps))


def _probe_usage(args: tuple[Any, ...], result: Any) -> tuple[int, int, int]:
    ctrls, _freqs, period, periods, burn_in = args[:5]
    experiments = len(ctrls) * int(result.response.shape[-1])  # one per controller and probed input channel
    return len(ctrls), experiments, experiments * (int(burn_in) + int(periods) * int(period))


#: Per oracle: ``(evaluations, rollouts, steps)`` of one answered call, from its arguments and result.
#: An exact input sensitivity counts each policy at each frequency (one sinusoidal experiment); a
#: probe counts one experiment (``rollouts``) per controller and input channel.
_USAGE: dict[str, Callable[[tuple[Any, ...], Any], tuple[int, int, int]]] = {
    "cost": lambda args, result: (1, 0, 0),
    "policy_cost": lambda args, result: (int(result.cost.shape[0]), 0, 0),
    "rollout": _rollout_usage,
    "input_sensitivity": lambda args, result: (int(result.response.shape[0] * result.response.shape[1]), 0, 0),
    "sensitivity_peak": lambda args, result: (int(result.value.shape[0]), 0, 0),
    "probe": _probe_usage,
}


class Meter:
    """Counts what an environment's oracles answered (`Usage`); a call that raised counts nothing."""

    __slots__ = ("evaluations", "rollouts", "steps", "calls")

    def __init__(self) -> None:
        self.evaluations = self.rollouts = self.steps = self.calls = 0

    def count(self, oracle: str, args: tuple[Any, ...], result: Any) -> None:
        """Add one answered call of ``oracle``."""
        evaluations, rollouts, steps = _USAGE[oracle](args, result)
        self.evaluations += evaluations
        self.rollouts += rollouts
        self.steps += steps
        self.calls += 1

    def usage(self) -> Usage:
        """The counts so far."""
        return Usage(self.evaluations, self.rollouts, self.steps, self.calls)


#: The oracles an environment may offer, in the order `Environment.offers` lists them.
ORACLES: tuple[str, ...] = tuple(_USAGE)


class Environment:
    """A problem seen from the model-free side.

    Parameters
    ----------
    spec : EnvSpec
        Input/output/state counts, sample time, opaque id.
    oracles : mapping of str to callable
        The answering functions, by name (a subset of `ORACLES`), each called with positional
        arguments as the public methods below pass them.

    Attributes
    ----------
    spec : EnvSpec
    evaluations : int
        Evaluations answered so far (each controller or policy evaluated counts once).
    """

    __slots__ = ("spec", "_oracles", "_meter")

    def __init__(self, spec: EnvSpec, oracles: Mapping[str, Callable[..., Any]]) -> None:
        unknown = set(oracles) - set(ORACLES)
        if unknown:
            raise InvalidDataError("oracles", f"unknown oracle names {sorted(unknown)}; known: {list(ORACLES)}")
        self.spec = spec
        self._oracles = dict(oracles)
        self._meter = Meter()

    @property
    def evaluations(self) -> int:
        """Evaluations answered so far (`Usage.evaluations`)."""
        return self._meter.evaluations

    def usage(self) -> Usage:
        """Evaluations, rollouts, environment steps and calls answered so far."""
        return self._meter.usage()

    def offers(self) -> tuple[str, ...]:
        """The names of the oracles this environment answers."""
        return tuple(name for name in ORACLES if name in self._oracles)

    def cost(self, controller: Controller, input_gain: np.ndarray | None = None) -> float:
        """Exact expected average cost (``-reward``) of a linear controller; ``inf`` if unstable.

        Parameters
        ----------
        controller : Controller
            A policy ``z+ = AK z + BK y``, ``u = CK z + DK y``.
        input_gain : array_like, optional
            Per-channel multiplicative perturbation ``Delta`` of the plant input (seed Section
            III-C); identity when omitted.
        """
        gain = None if input_gain is None else np.asarray(input_gain, dtype=float).reshape(-1)
        return self.call("cost", controller, gain)

    def reward(self, controller: Controller, input_gain: np.ndarray | None = None) -> float:
        """``-cost``: the seed's expected average reward."""
        return -self.cost(controller, input_gain)

    def rollout(self, controllers: Controller | Sequence[Controller], *, episodes: int, steps: int,
                seed: int | None, burn_in: int = 0, input_gain: np.ndarray | None = None,
                b: float | Sequence[float] | None = None, blocks: int = 1) -> np.ndarray:
        """Simulated per-episode average cost (``-reward``) of linear controllers; see `bench.toolkit.rollout`.

        Every controller sees the same noise and per-episode input perturbation (common random
        numbers); each episode simulates ``burn_in + steps`` environment steps and averages the
        last ``steps`` stage costs. Returns shape ``(episodes,)`` for one controller, else
        ``(len(controllers), episodes)``; ``inf`` where a trajectory overflowed. ``b`` draws
        ``Delta = 1 + U[-b_i, b_i]`` per episode; ``input_gain`` fixes ``Delta``; ``blocks > 1``
        adds a last axis of consecutive block averages. Each controller counts once in ``evaluations``.
        """
        single = isinstance(controllers, Controller)
        ctrls = [controllers] if single else list(controllers)
        out = self.call("rollout", ctrls, episodes, steps, seed, burn_in, input_gain, b, blocks)
        return out[0] if single else out

    def policy_cost(self, parametrisation: "Parametrisation", theta: np.ndarray,  # noqa: F821
                    gain: np.ndarray | None = None, var: np.ndarray | None = None, *,
                    gradient: bool = True, discount: float | np.ndarray = 1.0) -> "OracleResult":  # noqa: F821
        """Exact cost and ``d cost / d theta`` for a batch of policies (`bench.toolkit.oracle.PolicyOracle`).

        ``theta`` is (N, n_theta); ``gain`` (input gain ``1 + delta``) and ``var`` (variance of a
        per-step input perturbation) are (N, n_inputs) or broadcastable. ``discount`` (``gamma`` in
        ``(0, 1]``, one or one per row) asks for the normalised discounted cost
        ``(1 - gamma) sum_t gamma^t E[c_t]`` of the loop started at rest instead of the average cost
        (``gamma = 1``); it is finite, and ``stable`` true, iff ``sqrt(gamma)`` times the closed loop
        is (mean-square) stable. Each row counts as one evaluation. Returns an
        `bench.toolkit.oracle.OracleResult` (cost, gradient, stable; numbers only).
        """
        return self.call("policy_cost", parametrisation, theta, gain, var, gradient, discount)

    def input_sensitivity(self, parametrisation: "Parametrisation", theta: np.ndarray,  # noqa: F821
                          frequencies: Sequence[float] | np.ndarray, *,
                          gradient: bool = True) -> SensitivityResult:
        """Exact input sensitivity ``S_i(e^{j w})`` of a batch of policies and ``d S_i / d theta``.

        ``S_i`` maps a probe added at the plant input to the input the plant receives; its
        steady-state response to a sinusoid of frequency ``w`` (radians per sample, ``w Ts`` in
        ``[0, pi]``) is what this returns, without noise (`bench.toolkit.probe.exact_sensitivity`).
        ``theta`` is (N, n_theta). Each policy at each frequency counts as one evaluation.
        Returns a `bench.toolkit.probe.SensitivityResult` (NaN responses where the loop is unstable).
        """
        return self.call("input_sensitivity", parametrisation, theta, frequencies, gradient)

    def sensitivity_peak(self, controllers: Controller | Sequence[Controller]) -> Peak:
        """Exact ``||S_i - I/2||_inf`` of controllers and where it peaks (radians per sample).

        The value iterative closed-loop experiments converge to (`bench.toolkit.probe.exact_peak`);
        its inverse is the symmetric disk size ``alpha`` at the plant input (all channels at once
        for one input; a lower bound for several). ``inf`` where the loop is unstable. Returns a
        `bench.toolkit.probe.Peak` of arrays, one entry per controller.
        """
        ctrls = [controllers] if isinstance(controllers, Controller) else list(controllers)
        return self.call("sensitivity_peak", ctrls)

    def probe(self, controllers: Controller | Sequence[Controller], frequencies: Sequence[float] | np.ndarray, *,
              period: int, periods: int, burn_in: int, amplitude: float, seed: int | None) -> ProbeResult:
        """Input sensitivities estimated by simulated multisine probe experiments (with the plant's noise).

        One experiment per controller and input channel: the probe (sinusoids of ``amplitude`` on
        the DFT bins of ``period`` samples nearest to ``frequencies``) is added to that channel,
        the loop runs ``burn_in + periods * period`` steps from rest, and the per-period DFT
        ratios give the estimate and its standard error (`bench.toolkit.probe.probe_sensitivity`).
        Every controller sees the same noise. Counts one evaluation per controller, one rollout per
        experiment and its steps. Returns a `bench.toolkit.probe.ProbeResult`.
        """
        ctrls = [controllers] if isinstance(controllers, Controller) else list(controllers)
        return self.call("probe", ctrls, frequencies, period, periods, burn_in, amplitude, seed)

    def call(self, oracle: str, *args: Any) -> Any:
        """Answer ``oracle`` with positional ``args`` (what the public methods do) and count it.

        Raises
        ------
        AttributeError
            For an oracle this environment does not offer.
        """
        if oracle not in self._oracles:
            raise AttributeError(f"this environment offers no {oracle!r} oracle; has {list(self.offers())}")
        result = self._oracles[oracle](*args)
        self._meter.count(oracle, args, result)
        return result

    def __repr__(self) -> str:
        s = self.spec
        return f"Environment({s.name!r}, inputs={s.n_inputs}, outputs={s.n_outputs}, states={s.n_states}, dt={s.dt})"


def env_spec(problem: "Problem") -> EnvSpec:  # noqa: F821
    """The `EnvSpec` of ``problem``: sizes, sample time and a new opaque id."""
    return EnvSpec(name=f"env-{secrets.token_hex(4)}", n_inputs=problem.n_inputs, n_outputs=problem.n_outputs,
                   dt=problem.Ts, n_states=problem.n_states)


def make_environment(problem: "Problem", spec: EnvSpec | None = None) -> Environment:  # noqa: F821
    """Wrap ``problem`` so that only rewards, gradients and rollouts come out (in this process).

    ``spec`` (default: `env_spec` of ``problem``) lets the harness give the environment the id it
    has already shown the method.
    """

    def cost(controller: Controller, gain: np.ndarray | None) -> float:
        return exact_cost(problem, controller, input_gain=gain)  # Delta scales B and the feedthrough D alike

    def policy_cost(par: Any, theta: Any, gain: Any, var: Any, gradient: bool, discount: Any) -> Any:
        return cached_oracle(problem, par)(theta, gain, var, gradient=gradient, discount=discount)

    plant = LinearPlant.from_problem(problem)

    def rollout(ctrls: Any, episodes: int, steps: int, seed: Any, burn_in: int, input_gain: Any, b: Any,
                blocks: int) -> np.ndarray:
        return rollout_costs(plant, ctrls, episodes=episodes, steps=steps, seed=seed, burn_in=burn_in,
                             input_gain=input_gain, b=b, blocks=blocks)

    def input_sensitivity(par: Any, theta: Any, frequencies: Any, gradient: bool) -> SensitivityResult:
        return exact_sensitivity(problem, par, theta, frequencies, gradient=gradient)

    def sensitivity_peak(ctrls: Any) -> Peak:
        return exact_peak(problem, ctrls)

    def probe(ctrls: Any, frequencies: Any, period: int, periods: int, burn_in: int, amplitude: float,
              seed: Any) -> ProbeResult:
        return probe_sensitivity(plant, ctrls, frequencies, period=period, periods=periods, burn_in=burn_in,
                                 amplitude=amplitude, seed=seed)

    return Environment(spec or env_spec(problem), {
        "cost": cost, "policy_cost": policy_cost, "rollout": rollout, "input_sensitivity": input_sensitivity,
        "sensitivity_peak": sensitivity_peak, "probe": probe})
