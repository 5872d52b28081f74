"""The problem library: validated discrete-time LQG instances, built-in and plugin.

Public API
----------
``get(name)`` returns a validated `Problem`; ``names()`` lists them, plugins included
(entry-point group ``lqgbench.problems``); ``summary(name)`` tells a problem's sizes, title and
whether it is strictly proper without posing it. Built-ins live in ``problems/catalog/``, one
module each, defining ``ENTRY``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.kernel.registry import Broken, Registry
from problems.problem import ContinuousOrigin, Problem, ProblemSummary, zoh


def _validate(obj: Any) -> tuple[str, Problem]:
    problem = obj() if callable(obj) and not isinstance(obj, Problem) else obj
    if not isinstance(problem, Problem):
        raise TypeError(f"expected a problems.Problem, got {type(problem).__name__}")
    return problem.name, problem


def _validate_lazy(obj: Any) -> tuple[str, Problem]:
    name, problem = _validate(obj)
    if problem.settings:  # settings are read before a lazy entry is built (`settings`), so it has none
        raise TypeError(f"problem {name!r} is declared lazily (ENTRIES) and cannot carry settings")
    return name, problem


_REGISTRY: Registry[Problem] = Registry("problem", "problems.catalog", "lqgbench.problems", _validate,
                                        _validate_lazy)


def get(name: str) -> Problem:
    """Return the validated problem called ``name``.

    Raises
    ------
    bench.kernel.errors.UnknownNameError
        If no problem has that name (the message lists the known ones).
    """
    return _REGISTRY.get(name)


def settings(name: str) -> dict[str, dict[str, Any]]:
    """The method settings problem ``name`` carries (`Problem`'s ``settings``), without building a problem
    that is declared lazily: a family of lazily built problems (the COMPleib plants) carries none."""
    problem = _REGISTRY.built(name)
    return {} if problem is None else {scope: dict(values) for scope, values in problem.settings.items()}


def summary(name: str) -> ProblemSummary:
    """The `ProblemSummary` of problem ``name`` (sizes, title, whether ``D = 0``), without posing a lazily
    declared problem whose module can describe it (the COMPleib plants: read from the data file).

    Raises
    ------
    bench.kernel.errors.UnknownNameError
        If no problem has that name.
    """
    quick = _REGISTRY.summary(name)
    if quick is not None:
        return quick
    problem = get(name)
    return ProblemSummary(problem.n_states, problem.n_inputs, problem.n_outputs, problem.title,
                          not np.any(problem.D))


def describe(name: str) -> tuple[int, int, int, str]:
    """``(n_states, n_inputs, n_outputs, title)`` of problem ``name``, without posing it where `summary` can
    describe it.

    Raises
    ------
    bench.kernel.errors.UnknownNameError
        If no problem has that name.
    """
    s = summary(name)
    return s.n_states, s.n_inputs, s.n_outputs, s.title


def names() -> list[str]:
    """Names of all available problems (built-in and plugin), sorted."""
    return _REGISTRY.names()


def broken() -> list[Broken]:
    """Problem plugins that failed to load."""
    return _REGISTRY.broken()


def registry() -> Registry[Problem]:
    """The underlying registry (for ``bench list`` and tests)."""
    return _REGISTRY


__all__ = ["ContinuousOrigin", "Problem", "ProblemSummary", "broken", "describe", "get", "names", "registry", "settings",
           "summary", "zoh"]
