"""The common method interface: what a synthesis method declares and what it may see.

A method is a small class (benchopt-style) with a ``name``, an ``access`` level, default
``parameters`` and a default ``grid`` to sweep. Model-based methods receive the `Problem`;
model-free methods receive only a `bench.toolkit.environment.Environment`, which answers with rewards,
exact reward gradients for a parametrised policy, or rollouts, and never with plant matrices.
Methods return a `Synthesis` (controller plus facts about the run); they never score themselves.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, Mapping, Sequence

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError, UnknownNameError
from bench.toolkit.parameters import Param, as_param

Access = Literal["model-based", "model-free"]


@dataclass(frozen=True)
class Synthesis:
    """What a method returns.

    Attributes
    ----------
    controller : Controller
        The synthesised controller (scored afterwards by the harness).
    iterations : int, optional
        Iterations of the method's main loop (gradient steps, SDP iterations, ...).
    evaluations : int, optional
        Oracle, reward or rollout evaluations used (model-free methods).
    converged : bool, optional
        Whether the method's own stopping test was met (None where the method has no such test,
        e.g. a closed-form solution or a fixed-budget search).
    solver_status : str
        What the method's solver or search itself reported, verbatim where it has words for it:
        cvxpy's named status (``"optimal"``, ``"optimal_inaccurate"``), SLSQP's exit message, the
        search's stopping rule (``"budget: 100 gradient steps"``), ``"closed-form"`` for Riccati
        solutions. Stored as the row's ``solver_status``; empty means "not reported".
    info : dict
        Further JSON-serialisable facts (e.g. ``stabilising_inits``, ``theta``, ``gamma``).
    """

    controller: Controller
    iterations: int | None = None
    evaluations: int | None = None
    converged: bool | None = None
    solver_status: str = ""
    info: dict[str, Any] = field(default_factory=dict)


SeriesStyle = Literal["pareto", "points", "bound"]


@dataclass(frozen=True)
class Series:
    """How a method's rows form series in the report (the report itself never names a method).

    Attributes
    ----------
    split_by : tuple of str
        Parameters each of whose values makes a series of its own, labelled
        ``"METHOD (k=v, ...)"``: ``("b",)`` is "one series per perturbation level". Parameters not
        listed are a sweep *within* a series (``q`` of loop-transfer recovery, the target of a
        frontier method, seeds).
    style : {"pareto", "points"}
        ``"pareto"``: the series is one trade-off curve (the report joins its Pareto points);
        ``"points"``: each row is a trial drawn as a point (the trials of a stochastic search);
        ``"bound"``: a trade-off curve that bounds what any controller achieves (a global synthesis),
        drawn as the figure's reference line.
    reference : bool
        The series is the problem's cost reference (LQG): listed first in tables.
    refines : str
        A discretisation parameter (e.g. the number of basis functions of a convex synthesis):
        rows that differ only in it are successive approximations of one result. The trade-off
        figure, the matched-margin table and the cross-problem profiles use the finest value
        (the largest) of each configuration; the report's convergence table shows them all.

    Examples
    --------
    >>> Series(split_by=("b",), style="points").label("rl-search", {"b": 0.4, "n_init": 10})
    'rl-search (b=0.4)'
    >>> Series().label("ltr", {"q": 10.0})
    'ltr'
    """

    split_by: tuple[str, ...] = ()
    style: SeriesStyle = "pareto"
    reference: bool = False
    refines: str = ""

    def label(self, method: str, params: Mapping[str, Any]) -> str:
        """The series' label for a row of ``method`` with ``params``."""
        split = [f"{k}={_fmt(params[k])}" for k in self.split_by if k in params]
        return f"{method} ({', '.join(split)})" if split else method

    def describe(self, method: str, params: Mapping[str, Any]) -> dict[str, Any]:
        """The JSON record stored with each row (column ``series``): label, style, split values, reference
        and, for a series with a discretisation parameter, ``refines`` (its name and this row's value)."""
        record = {"label": self.label(method, params), "style": self.style,
                  "split": {k: params[k] for k in self.split_by if k in params}, "reference": self.reference}
        if self.refines and self.refines in params:
            record["refines"] = {"name": self.refines, "value": params[self.refines]}
        return record


class Method:
    """Base class of every synthesis method. Subclass `ModelBasedMethod` or `ModelFreeMethod`.

    Attributes
    ----------
    name : str
        Registry name, also the CLI filter (``--methods NAME``).
    access : {"model-based", "model-free"}
        What `synthesize` receives: the `Problem`, or only an `Environment`.
    summary : str
        One line for ``bench list``.
    parameters : mapping of str to Param
        Every parameter, declared once as a `bench.toolkit.parameters.Param` (default, meaning,
        kind, valid range or choices). A plain value is accepted as a `Param` with that default,
        its kind taken from the default's type and no range.
    grid : mapping
        Values swept by default (the quick suite); parameters not listed stay at their default.
    stochastic : bool
        False for methods whose result does not depend on the seed (the runner then runs only
        the first requested seed).
    series : Series
        How the method's rows form series in the report (default: all rows of the method are
        one trade-off curve).
    perturbation_parameter : str or None
        The parameter holding the input-perturbation level ``b`` the method trains against (declared
        with `bench.toolkit.perturbation.PerturbationLevel.parameter`), or None. Rows with a nonzero
        level are also scored over the whole perturbation set (`bench.kernel.support`).
    """

    name: ClassVar[str] = ""
    access: ClassVar[Access] = "model-based"
    summary: ClassVar[str] = ""
    parameters: ClassVar[Mapping[str, Param | Any]] = {}
    grid: ClassVar[Mapping[str, Sequence[Any]]] = {}
    stochastic: ClassVar[bool] = True
    series: ClassVar[Series] = Series()
    perturbation_parameter: ClassVar[str | None] = None

    def synthesize(self, task: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        """Return a controller for ``task`` (a `Problem` or an `Environment`, see ``access``)."""
        raise NotImplementedError

    def supports(self, spec: "EnvSpec", params: Mapping[str, Any] | None = None) -> str | None:  # noqa: F821
        """A reason string if the method cannot run on a problem with this interface, else None.

        ``spec`` is a `bench.toolkit.environment.EnvSpec` (sizes and sample time only) for every method,
        so that model-free methods learn nothing more from it than from their environment. ``params``
        are the cell's resolved parameters (`resolve`), for a reason that depends on them; an override
        may take ``spec`` alone (`support_reason` asks it either way).
        """
        return None

    def defaults_for(self, settings: Mapping[str, Any]) -> dict[str, Any]:
        """Defaults that depend on a problem's own settings (e.g. a budget for a problem without a
        search box). ``settings`` are the values the problem sets for this method's parameters
        (`problems.Problem`'s ``settings``); the method never learns which problem it is."""
        return {}

    # ----------------------------------------------------------- parameters
    def params(self) -> dict[str, Param]:
        """Every parameter's declaration, plain defaults turned into `Param` objects."""
        return {key: as_param(value) for key, value in self.parameters.items()}

    def defaults(self) -> dict[str, Any]:
        """``{name: default}`` of every parameter (the declared defaults, unchanged)."""
        return {key: p.default for key, p in self.params().items()}

    def resolve(self, settings: Mapping[str, Any] | None = None,
                overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Declared defaults, then `defaults_for` ``settings``, then ``settings`` (a problem's own, as
        `bench.harness.runner.problem_settings` gives them), then ``overrides``; unknown names are rejected."""
        if isinstance(settings, str):
            raise TypeError(f"{self.name}.resolve takes a problem's settings, not its name {settings!r}; "
                            f"bench.harness.runner.resolve(method, problem) resolves for a problem")
        settings = dict(settings or {})
        params = self.defaults()
        params.update(self.defaults_for(settings))
        for source in (settings, overrides or {}):
            for key, value in source.items():
                if key not in self.parameters:
                    raise UnknownNameError(f"parameter of method {self.name!r}", key, list(self.parameters))
                params[key] = value
        return params

    def coerce(self, key: str, text: str) -> Any:
        """Read a CLI value for parameter ``key`` (`Param.parse`: checked against its declaration).

        Raises
        ------
        UnknownNameError
            For a parameter the method does not have.
        InvalidDataError
            Naming ``--param KEY`` for unreadable text or a value outside the valid range.
        """
        if key not in self.parameters:
            raise UnknownNameError(f"parameter of method {self.name!r}", key, list(self.parameters))
        return as_param(self.parameters[key]).parse(f"--param {key}", text)

    def validate(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """``params`` checked with each parameter's declaration and normalised (`Param.check`).

        Raises
        ------
        UnknownNameError
            For a name the method does not declare.
        InvalidDataError
            Naming the parameter, the bad value and its valid range or choices.
        """
        declared = self.params()
        out: dict[str, Any] = {}
        for key, value in params.items():
            if key not in declared:
                raise UnknownNameError(f"parameter of method {self.name!r}", key, list(declared))
            out[key] = declared[key].check(key, value)
        return out


class ModelBasedMethod(Method):
    """A method that receives the plant: ``synthesize(problem, params, seed)``."""

    access: ClassVar[Access] = "model-based"


class ModelFreeMethod(Method):
    """A method that receives only an environment: ``synthesize(env, params, seed)``."""

    access: ClassVar[Access] = "model-free"


def support_reason(method: Method, spec: "EnvSpec", params: Mapping[str, Any]) -> str | None:  # noqa: F821
    """``method.supports(spec, params)``, or ``method.supports(spec)`` for an override that takes ``spec`` alone."""
    try:
        takes_params = len(inspect.signature(method.supports).parameters) >= 2
    except (TypeError, ValueError):  # a callable without an introspectable signature
        takes_params = True
    return method.supports(spec, params) if takes_params else method.supports(spec)


def order_limit(n_states: int, limit: int, why: str) -> str | None:
    """A `Method.supports` reason for a plant of ``n_states`` states above ``limit`` (None at or below).

    Examples
    --------
    >>> order_limit(40, 20, "the default budget is sized for closed loops of about 24 states")
    'plant order 40 > 20: the default budget is sized for closed loops of about 24 states'
    """
    return f"plant order {n_states} > {limit}: {why}" if n_states > limit else None


def int_param(params: Mapping[str, Any], key: str, minimum: int = 1) -> int:
    """``params[key]`` as an integer ``>= minimum`` (`InvalidDataError` naming ``key`` otherwise)."""
    value = params[key]
    try:
        ok = not isinstance(value, bool) and float(value).is_integer() and int(value) >= minimum
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InvalidDataError(key, f"must be an integer >= {minimum}, got {value!r}")
    return int(value)


def method_id(name: str, params: Mapping[str, Any], defaults: Mapping[str, Any] | None = None) -> str:
    """benchopt-style id ``name[k=v,...]`` listing the parameters that differ from ``defaults``."""
    shown = {k: v for k, v in sorted(params.items()) if defaults is None or _plain(defaults.get(k)) != _plain(v)}
    if not shown:
        return name
    return f"{name}[{','.join(f'{k}={_fmt(v)}' for k, v in shown.items())}]"


def _plain(value: Any) -> Any:
    """``value`` with lists as tuples, so that a stored (JSON) sequence equals its declared default."""
    return tuple(_plain(v) for v in value) if isinstance(value, (list, tuple)) else value


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return ";".join(_fmt(v) for v in value)
    return str(value)
