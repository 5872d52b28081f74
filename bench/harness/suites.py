"""Named sets of experiments: which problems, methods, parameter values and seeds to run.

A `Suite` is a list of `SuiteEntry`; `bench.harness.runner.plan` expands each entry into cells. An entry
names its problems and methods (``None`` = every registered one), parameter values to sweep
(``params``: name -> values; applied to the entry's methods that have that parameter), whether the
methods' own ``grid`` is swept as well (``use_grid``), and the seeds.

Built-in suites
---------------
``quick``
    Every problem but the COMPleib plants (plugins included) x every method, each method's default
    grid, seeds 0-1 (the default of ``run``).
``paper-seed``, ``paper-seed-doyle``, ``paper-seed-flexible``
    The paper suite's sampled searches under Algorithm 1 as printed (``step_rule=seed``; step sizes
    1e-10 on Doyle and 1 on the flexible system, from the authors' published code, since the seed
    prints none), beside ``lqg``.
``compleib-small``, ``compleib``
    The COMPleib plants (`problems.compleib`) of order <= 20, or all posed ones, x every method at its
    default grid, seed 0. A method that cannot run on a plant (`Method.supports`) stores a
    ``skipped`` row with its reason.
``paper``, ``paper-doyle``, ``paper-flexible``
    The seed paper's experiments (Venkataraman & Seiler, Section III): ``rl-search`` at input
    perturbation levels ``b`` in {0, 0.1, 0.2, 0.3, 0.4}; Doyle with ``n_init=30000``, ``n_steps=100``,
    seeds 0-19; the flexible system with ``n_init=10000``, ``n_steps=1000``, seeds 0-24; the same
    searches on the exact expected cost over the whole support (``perturbation=support``, seeds 0-4:
    the knob's own optimum beside the seed's sampled version); and ``lqg`` on both as the reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

from bench.kernel.errors import UnknownNameError
from problems import compleib


@dataclass(frozen=True)
class SuiteEntry:
    """One block of a suite (see the module docstring).

    Attributes
    ----------
    problems, methods : tuple of str or None
        Names; ``None`` means every registered problem / method.
    params : mapping
        Parameter name -> tuple of values swept (cross product), for the methods that have it.
    seeds : tuple of int
        Seeds (non-stochastic methods run only the first).
    use_grid : bool
        Also sweep each method's own ``grid`` (parameters not in ``params``).
    exclude : tuple of str
        Problems left out when ``problems`` is None (every registered problem but these).
    """

    problems: tuple[str, ...] | None = None
    methods: tuple[str, ...] | None = None
    params: Mapping[str, tuple[Any, ...]] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0, 1, 2)
    use_grid: bool = True
    exclude: tuple[str, ...] = ()


@dataclass(frozen=True)
class Suite:
    """A named list of entries."""

    name: str
    description: str
    entries: tuple[SuiteEntry, ...]


_B_LEVELS = (0.0, 0.1, 0.2, 0.3, 0.4)
_PAPER_DOYLE = (
    SuiteEntry(problems=("doyle",), methods=("rl-search",),
               params={"b": _B_LEVELS, "n_init": (30000,), "n_steps": (100,)},
               seeds=tuple(range(20)), use_grid=False),
    # The knob's own optimum: the exact expected cost over the whole support (docs/rl-search.md).
    SuiteEntry(problems=("doyle",), methods=("rl-search",),
               params={"b": _B_LEVELS, "perturbation": ("support",), "n_init": (30000,), "n_steps": (100,)},
               seeds=tuple(range(5)), use_grid=False),
    SuiteEntry(problems=("doyle",), methods=("lqg",), seeds=(0,), use_grid=False),
)
_PAPER_FLEXIBLE = (
    SuiteEntry(problems=("flexible",), methods=("rl-search",),
               params={"b": _B_LEVELS, "n_init": (10000,), "n_steps": (1000,)},
               seeds=tuple(range(25)), use_grid=False),
    SuiteEntry(problems=("flexible",), methods=("rl-search",),
               params={"b": _B_LEVELS, "perturbation": ("support",), "n_init": (10000,), "n_steps": (1000,)},
               seeds=tuple(range(5)), use_grid=False),
    SuiteEntry(problems=("flexible",), methods=("lqg",), seeds=(0,), use_grid=False),
)

# Algorithm 1 as printed (``step_rule=seed``: a fixed step on the plain gradient, no step undone, the
# final chains only), episode perturbations. The seed prints no step size: these are the ones in the
# authors' published MATLAB code (github.com/kumaa001/RLRobustness: ``Opt.StepSize`` in
# Doyle/Sec3C_DoylesExampleInputPert.m and Moore/Sec4_MooresExample.m).
_SEED_STEP = {"doyle": 1e-10, "flexible": 1.0}
_PAPER_SEED_DOYLE = (
    SuiteEntry(problems=("doyle",), methods=("rl-search",),
               params={"b": _B_LEVELS, "n_init": (30000,), "n_steps": (100,), "step_rule": ("seed",),
                       "step": (_SEED_STEP["doyle"],)},
               seeds=tuple(range(20)), use_grid=False),
    SuiteEntry(problems=("doyle",), methods=("lqg",), seeds=(0,), use_grid=False),
)
_PAPER_SEED_FLEXIBLE = (
    SuiteEntry(problems=("flexible",), methods=("rl-search",),
               params={"b": _B_LEVELS, "n_init": (10000,), "n_steps": (1000,), "step_rule": ("seed",),
                       "step": (_SEED_STEP["flexible"],)},
               seeds=tuple(range(25)), use_grid=False),
    SuiteEntry(problems=("flexible",), methods=("lqg",), seeds=(0,), use_grid=False),
)

_COMPLEIB_SMALL = (SuiteEntry(problems=compleib.small_names(), seeds=(0,)),)
_COMPLEIB = (SuiteEntry(problems=tuple(n for n in compleib.NAMES if n not in compleib.NOT_POSED), seeds=(0,)),)

SUITES: dict[str, Suite] = {
    "quick": Suite("quick", "every problem but the COMPleib plants x every method at its default grid, seeds 0-1 "
                            "(a few minutes)", (SuiteEntry(seeds=(0, 1), exclude=compleib.NAMES),)),
    "paper": Suite("paper", "the seed paper's experiments: rl-search at b in {0,...,0.4} (sampled, and over the "
                            "whole support) and lqg, doyle (20+5 seeds) and flexible (25+5 seeds)", _PAPER_DOYLE + _PAPER_FLEXIBLE),
    "paper-doyle": Suite("paper-doyle", "the paper suite, Doyle's example only", _PAPER_DOYLE),
    "paper-flexible": Suite("paper-flexible", "the paper suite, the flexible system only", _PAPER_FLEXIBLE),
    "paper-seed": Suite("paper-seed", "the paper suite's sampled searches under the seed's rule as printed "
                                      "(step_rule=seed, the authors' step sizes), doyle and flexible",
                        _PAPER_SEED_DOYLE + _PAPER_SEED_FLEXIBLE),
    "paper-seed-doyle": Suite("paper-seed-doyle", "the paper-seed suite, Doyle's example only", _PAPER_SEED_DOYLE),
    "paper-seed-flexible": Suite("paper-seed-flexible", "the paper-seed suite, the flexible system only",
                                 _PAPER_SEED_FLEXIBLE),
    "compleib-small": Suite("compleib-small", f"the COMPleib plants of order <= {compleib.SMALL_ORDER} x every method "
                                              "at its default grid, seed 0", _COMPLEIB_SMALL),
    "compleib": Suite("compleib", "every posed COMPleib plant x every method at its default grid, seed 0 "
                                  "(orders up to 480: run it on a cluster, docs/cluster.md)", _COMPLEIB),
}


def get(name: str) -> Suite:
    """The suite called ``name`` (`UnknownNameError` lists the known ones)."""
    if name not in SUITES:
        raise UnknownNameError("suite", name, list(SUITES))
    return SUITES[name]


def names() -> list[str]:
    """Names of the built-in suites."""
    return list(SUITES)
