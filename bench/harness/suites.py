"""Named sets of experiments: which problems, methods, parameter values and seeds to run.

A `Suite` is a list of `SuiteEntry`; `bench.harness.runner.plan` expands each entry into cells. An entry
names its problems and methods (``None`` = every registered one), parameter values to sweep
(``params``: name -> values; applied to the entry's methods that have that parameter), values for one
method only (``method_params``: method -> name -> values, e.g. the quick suite's budgets), whether the
methods' own ``grid`` is swept as well (``use_grid``), and the seeds. ``--param`` values replace both.

Built-in suites
---------------
``quick``
    Every problem but the COMPleib plants (plugins included) x every method, each method's default
    grid, seeds 0-1, at quick budgets (`QUICK_BUDGETS`: fewer starts, steps, targets and basis sizes
    for the searches and the frontier methods; depth belongs to the other suites). What ``run``
    runs without ``--suite``, ``--problems`` or ``--methods``.
``defaults``
    The same problems, methods and seeds at every method's default budgets: what ``run`` selects
    from when ``--problems`` or ``--methods`` is given without ``--suite`` (`default_for`).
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

from dataclasses import dataclass, field, replace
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
    method_params : mapping
        Method name -> parameter name -> tuple of values, for that method only; they replace the
        method's grid and ``params`` for those parameters (``--param`` replaces them in turn).
    """

    problems: tuple[str, ...] | None = None
    methods: tuple[str, ...] | None = None
    params: Mapping[str, tuple[Any, ...]] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0, 1, 2)
    use_grid: bool = True
    exclude: tuple[str, ...] = ()
    method_params: Mapping[str, Mapping[str, tuple[Any, ...]]] = field(default_factory=dict)


@dataclass(frozen=True)
class Suite:
    """A named list of entries.

    Attributes
    ----------
    name, description : str
        As ``bench list`` prints them.
    entries : tuple of SuiteEntry
        What it runs.
    cost : str
        What a run of it costs, as measured (cells, and wall or summed cell time on a named machine).
    """

    name: str
    description: str
    entries: tuple[SuiteEntry, ...]
    cost: str = "not measured"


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

# Measured: `python -m bench run` from a fresh environment (README, "Install and run").
_QUICK_COST = "1 min 46 s wall with --jobs 2, the first run of a fresh environment"

# The quick suite's budgets: every method on every problem, at a fraction of the default work (the
# default budgets are the other suites' and a plain `--problems/--methods` run's).
QUICK_BUDGETS: dict[str, dict[str, tuple[Any, ...]]] = {
    "structured-frontier": {"n_starts": (2,), "m_d_factor": (1.25,)},
    "rl-robust": {"n_starts": (2,), "m_d_factor": (1.25,)},
    "rl-rollout": {"n_init": (8,), "n_steps": (15,)},
    "rl-search": {"n_steps": (50,), "anneal_steps": (300,), "b": (0.0, 0.4)},
    "youla-frontier": {"n_basis": (4, 16), "m_d_factor": (1.1, 1.5)},
}

_EVERYTHING_BUT_COMPLEIB = SuiteEntry(seeds=(0, 1), exclude=compleib.NAMES)

SUITES: dict[str, Suite] = {
    "quick": Suite("quick", "every problem but the COMPleib plants x every method at its default grid and quick "
                            "budgets, seeds 0-1",
                   (replace(_EVERYTHING_BUT_COMPLEIB, method_params=QUICK_BUDGETS),), cost=_QUICK_COST),
    "defaults": Suite("defaults", "every problem but the COMPleib plants x every method at its default grid and "
                                  "budgets, seeds 0-1 (what --problems/--methods select from without --suite)",
                      (_EVERYTHING_BUT_COMPLEIB,), cost="19 min of summed cell time, 9 min 32 s wall with --jobs 2"),
    "paper": Suite("paper", "the seed paper's experiments: rl-search at b in {0,...,0.4} (sampled, and over the "
                            "whole support) and lqg, doyle (20+5 seeds) and flexible (25+5 seeds)", _PAPER_DOYLE + _PAPER_FLEXIBLE,
                   cost="67 min of summed cell time (Doyle 6, flexible 61)"),
    "paper-doyle": Suite("paper-doyle", "the paper suite, Doyle's example only", _PAPER_DOYLE,
                         cost="6 min of summed cell time"),
    "paper-flexible": Suite("paper-flexible", "the paper suite, the flexible system only", _PAPER_FLEXIBLE,
                            cost="61 min of summed cell time"),
    "paper-seed": Suite("paper-seed", "the paper suite's sampled searches under the seed's rule as printed "
                                      "(step_rule=seed, the authors' step sizes), doyle and flexible",
                        _PAPER_SEED_DOYLE + _PAPER_SEED_FLEXIBLE,
                        cost="Doyle's half 3 min of summed cell time; the flexible half not measured"),
    "paper-seed-doyle": Suite("paper-seed-doyle", "the paper-seed suite, Doyle's example only", _PAPER_SEED_DOYLE,
                              cost="3 min of summed cell time"),
    "paper-seed-flexible": Suite("paper-seed-flexible", "the paper-seed suite, the flexible system only",
                                 _PAPER_SEED_FLEXIBLE, cost="not measured"),
    "compleib-small": Suite("compleib-small", f"the COMPleib plants of order <= {compleib.SMALL_ORDER} x every method "
                                              "at its default grid, seed 0", _COMPLEIB_SMALL,
                            cost="88 min with --jobs 2 --timeout 120 (22 of them without structured-frontier "
                                 "and rl-robust)"),
    "compleib": Suite("compleib", "every posed COMPleib plant x every method at its default grid, seed 0 "
                                  "(orders up to 480: run it on a cluster, docs/cluster.md)", _COMPLEIB,
                      cost="compleib-small, then 30 min on a 2-worker Dask LocalCluster for the plants above "
                           "order 20 (docs/cluster.md)"),
}


def get(name: str) -> Suite:
    """The suite called ``name`` (`UnknownNameError` lists the known ones)."""
    if name not in SUITES:
        raise UnknownNameError("suite", name, list(SUITES))
    return SUITES[name]


def default_for(selected: bool) -> str:
    """The suite ``run`` uses without ``--suite``: ``defaults`` where ``--problems`` or ``--methods`` select
    the cells (so a documented command computes the budgets it names), else ``quick``."""
    return "defaults" if selected else "quick"


def names() -> list[str]:
    """Names of the built-in suites."""
    return list(SUITES)
