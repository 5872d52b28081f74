"""Synthesis methods, built-in and plugin; one readable file per method.

Public API
----------
``get(name)`` returns a `bench.toolkit.method.Method` instance; ``names()`` lists them, plugins included
(entry-point group ``lqgbench.methods``). A built-in is a module here defining ``ENTRY``.
"""

from __future__ import annotations

from typing import Any

from bench.kernel.registry import Broken, Registry
from bench.toolkit.method import Method, Series


def _validate(obj: Any) -> tuple[str, Method]:
    method = obj() if isinstance(obj, type) else obj
    if not isinstance(method, Method):
        raise TypeError(f"expected a bench.toolkit.method.Method subclass or instance, got {type(method).__name__}")
    if not method.name:
        raise TypeError(f"{type(method).__name__} has no name")
    if method.access not in ("model-based", "model-free"):
        raise TypeError(f"{method.name}: access must be 'model-based' or 'model-free', got {method.access!r}")
    unknown = set(method.grid) - set(method.parameters)
    if unknown:
        raise TypeError(f"{method.name}: grid names unknown parameters {sorted(unknown)}")
    declared = method.params()  # a declaration that fails its own default raises here
    for key, values in method.grid.items():
        for value in values:
            declared[key].check(f"{method.name} grid value of {key}", value)
    if not isinstance(method.series, Series):
        raise TypeError(f"{method.name}: series must be a bench.toolkit.method.Series, got {method.series!r}")
    refines = method.series.refines
    if refines and (refines not in method.parameters or refines in method.series.split_by):
        raise TypeError(f"{method.name}: series.refines must name a parameter that is not in split_by, "
                        f"got {refines!r}")
    return method.name, method


_REGISTRY: Registry[Method] = Registry("method", "methods", "lqgbench.methods", _validate)


def get(name: str) -> Method:
    """Return the method called ``name`` (`bench.kernel.errors.UnknownNameError` lists the known ones)."""
    return _REGISTRY.get(name)


def names() -> list[str]:
    """Names of all available methods (built-in and plugin), sorted."""
    return _REGISTRY.names()


def broken() -> list[Broken]:
    """Method plugins that failed to load, with their errors."""
    return _REGISTRY.broken()


def registry() -> Registry[Method]:
    """The underlying registry (for ``bench list`` and tests)."""
    return _REGISTRY


__all__ = ["broken", "get", "names", "registry"]
