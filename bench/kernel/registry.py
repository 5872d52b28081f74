"""Discovery of built-in and plugin entries (problems, methods) with broken plugins kept visible.

Built-ins are the modules of a package that define a module-level ``ENTRY`` attribute, or
``ENTRIES``, a mapping of names to zero-argument callables for a family of entries built on first
use (so listing names builds nothing: the COMPleib plants are sampled only when asked for), with
an optional ``SUMMARIES`` mapping the same names to cheap zero-argument callables that describe an
entry without building it (`Registry.summary`);
plugins are entry points of a group (``lqgbench.methods``, ``lqgbench.problems``) whose
object is either the entry itself or a zero-argument callable returning it. A plugin that
fails to import or build becomes a `Broken` record that ``list`` shows with its error.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
import traceback
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Callable, Generic, TypeVar

from bench.kernel.errors import LqgBenchError, UnknownNameError

T = TypeVar("T")


@dataclass(frozen=True)
class Broken:
    """A plugin or built-in that could not be loaded."""

    name: str
    source: str
    error: str


class BrokenEntryError(LqgBenchError, RuntimeError):
    """Raised when a broken entry is asked for by name."""


def _natural_key(name: str) -> list[Any]:
    """Sort key reading digit runs as numbers, case-insensitively (``AC2`` < ``AC10`` < ``doyle``)."""
    return [(0, int(part), "") if part.isdigit() else (1, 0, part.lower()) for part in re.split(r"(\d+)", name)]


@dataclass(frozen=True)
class _Lazy:
    """An entry known by name and built by ``factory()`` on first `Registry.get`; ``summary()``, if given,
    describes it without building it."""

    factory: Callable[[], Any]
    summary: Callable[[], Any] | None = None


class Registry(Generic[T]):
    """Name -> entry lookup over a package's modules and an entry-point group.

    Parameters
    ----------
    kind : str
        ``"problem"`` or ``"method"``; used in error messages.
    package : str
        Dotted package whose modules define ``ENTRY``.
    group : str
        Entry-point group for plugins.
    validate : callable
        Turns a loaded object into an entry (builds it if callable, checks its type)
        and returns ``(name, entry)``; raises on anything invalid.
    validate_lazy : callable, optional
        The same for an entry declared lazily (``ENTRIES``), when it must pass more checks
        (default: ``validate``).
    """

    def __init__(self, kind: str, package: str, group: str, validate: Callable[[Any], tuple[str, T]],
                 validate_lazy: Callable[[Any], tuple[str, T]] | None = None) -> None:
        self.kind = kind
        self.package = package
        self.group = group
        self._validate = validate
        self._validate_lazy = validate_lazy or validate
        self._entries: dict[str, Any] | None = None
        self._sources: dict[str, str] = {}
        self._broken: dict[str, Broken] = {}

    def _load(self) -> dict[str, Any]:
        if self._entries is not None:
            return self._entries
        entries: dict[str, Any] = {}
        pkg = importlib.import_module(self.package)
        for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
            if info.name.startswith("_"):
                continue
            source = f"{self.package}.{info.name}"
            self._add(entries, source, info.name, lambda s=source: importlib.import_module(s), builtin=True)
        for ep in sorted(entry_points(group=self.group), key=lambda e: e.name):
            self._add(entries, f"plugin {ep.value} ({ep.dist.name if ep.dist else '?'})", ep.name, ep.load,
                      builtin=False)
        self._entries = entries
        return entries

    def _add(self, entries: dict[str, Any], source: str, fallback: str, load: Callable[[], Any], *,
             builtin: bool) -> None:
        try:
            obj = load()
            if builtin:
                if hasattr(obj, "ENTRIES"):
                    summaries = getattr(obj, "SUMMARIES", {})
                    for name, factory in obj.ENTRIES.items():
                        self._insert(entries, str(name), _Lazy(factory, summaries.get(name)), source)
                    return
                if not hasattr(obj, "ENTRY"):
                    return  # a helper module, not an entry
                obj = obj.ENTRY
            name, entry = self._validate(obj)
        except Exception:  # noqa: BLE001 - a broken plugin must not break the registry
            err = traceback.format_exc(limit=3).strip().splitlines()[-1]
            self._broken[fallback] = Broken(fallback, source, err)
            return
        self._insert(entries, name, entry, source)

    def _insert(self, entries: dict[str, Any], name: str, entry: Any, source: str) -> None:
        if name in entries:
            self._broken[f"{name} ({source})"] = Broken(name, source, f"duplicate {self.kind} name {name!r}, "
                                                                      f"already defined by {self._sources[name]}")
            return
        entries[name] = entry
        self._sources[name] = source

    def names(self) -> list[str]:
        """Names of the working entries in natural order (``AC2`` before ``AC10``)."""
        return sorted(self._load(), key=_natural_key)

    def get(self, name: str) -> T:
        """The entry called ``name``; `UnknownNameError` or `BrokenEntryError` otherwise.

        A lazily declared entry is built and validated here, once; if that fails it becomes a
        `Broken` record and `BrokenEntryError` says why.
        """
        entries = self._load()
        if name in entries and isinstance(entries[name], _Lazy):
            try:
                built_name, entry = self._validate_lazy(entries[name].factory)
                if built_name != name:
                    raise ValueError(f"declared as {name!r} but builds {built_name!r}")
            except Exception as exc:  # noqa: BLE001 - a broken entry must not break the registry
                err = f"{type(exc).__name__}: {exc}"
                self._broken[name] = Broken(name, self._sources[name], err)
                del entries[name]
                raise BrokenEntryError(f"{self.kind} {name!r} is broken: {err}") from exc
            entries[name] = entry
        if name in entries:
            return entries[name]
        if name in self._broken:
            raise BrokenEntryError(f"{self.kind} {name!r} is broken: {self._broken[name].error}")
        raise UnknownNameError(self.kind, name, list(entries))

    def built(self, name: str) -> T | None:
        """The entry called ``name`` if it exists without building anything (eager entries, and lazy ones
        already built); None for a lazily declared entry not built yet. Unknown names raise as in `get`."""
        entries = self._load()
        if name in entries:
            return None if isinstance(entries[name], _Lazy) else entries[name]
        return self.get(name)

    def summary(self, name: str) -> Any | None:
        """What the ``SUMMARIES`` callable of a lazily declared entry not built yet says about it, or None
        (no summary declared, the entry is built already, or the summary failed). Unknown names raise as
        in `get`."""
        entries = self._load()
        if name not in entries:
            self.get(name)
        entry = entries[name]
        if not isinstance(entry, _Lazy) or entry.summary is None:
            return None
        try:
            return entry.summary()
        except Exception:  # noqa: BLE001 - the caller builds the entry instead, which reports the error
            return None

    def source(self, name: str) -> str:
        """Module or plugin that defined ``name``."""
        self._load()
        return self._sources[name]

    def broken(self) -> list[Broken]:
        """Entries that failed to load, with their errors."""
        self._load()
        return list(self._broken.values())

    def reset(self) -> None:
        """Forget the cache (after installing a plugin in the same process)."""
        self._entries = None
        self._sources.clear()
        self._broken.clear()
