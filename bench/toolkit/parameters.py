"""Method parameters declared once: default, meaning, value kind and valid range.

A method lists each parameter as a `Param`; the harness checks every value a run would use
(suite values, ``--param`` overrides, per-problem defaults) with `Param.check` before any cell
runs, ``python -m bench run --param NAME=TEXT`` reads text with `Param.parse`, and ``bench list``
prints `Param.describe`. A plain value in a method's ``parameters`` (``{"q": 10.0}``) is a `Param`
with that default, its kind inferred from the default's type and no range (`as_param`).

Value kinds
-----------
``float``    a real number (``int`` accepted, returned as ``float``); in ``[low, high]`` with open or
             closed ends; ``inf`` only where the range includes it.
``int``      an integer (``10000``, ``1e4``, ``10000.0``); in the range.
``bool``     ``True``/``False``; CLI text ``1/0``, ``true/false``, ``yes/no``, ``on/off``.
``choice``   one of ``choices`` (strings).
``str``      any string.
``levels``   per-channel level(s): a float for every channel, or a tuple with one float per channel
             (CLI ``0.2`` or ``0.1;0.3``); every entry in the range.
``floats``   a tuple of floats of any length, such as a box bound (CLI ``-1;0;2.5``); every entry in
             the range (finite unless the range includes an infinity).
``json``     any JSON value (CLI text read as JSON, or kept as text).

Examples
--------
>>> p = Param(0.0, "input perturbation level", kind="levels", low=0.0, high=1.0, high_open=True)
>>> p.check("b", 0.2), p.parse("b", "0.1;0.3")
(0.2, (0.1, 0.3))
>>> p.check("b", 1.5)
Traceback (most recent call last):
...
bench.kernel.errors.InvalidDataError: b: 1.5 is outside [0, 1) (input perturbation level)
>>> Param(100, "gradient steps", low=1).parse("n_steps", "1e3")
1000
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.kernel.errors import InvalidDataError

KINDS = ("float", "int", "bool", "choice", "str", "levels", "floats", "json")

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


@dataclass(frozen=True)
class Param:
    """One method parameter: its default, meaning, value kind and valid range or choices.

    Parameters
    ----------
    default : object
        The value used when nothing overrides it; returned unchanged by ``Method.resolve`` (its
        exact Python type and value enter the stored parameters and the cell id).
    meaning : str
        One line saying what the parameter does, with its unit where it has one.
    kind : str, optional
        One of `KINDS`; inferred from ``default`` when empty (``bool``, ``int``, ``float``, ``str``
        or ``choice`` when ``choices`` are given, ``floats`` for a tuple or list, else ``json``).
    low, high : float, optional
        Bounds of the valid range (of every entry for ``levels`` and ``floats``); None: unbounded.
        An unbounded side excludes the infinity there; give ``high=math.inf`` to admit ``inf``.
    low_open, high_open : bool
        Exclude the bound itself (``low=0, low_open=True`` is "> 0").
    choices : tuple
        The admissible values (strings) of a ``choice`` parameter.
    supersedes : tuple of str
        Parameters this one replaces when it is given: a suite entry or ``--param`` that sets it drops
        their default grid (``m_d`` sets the target that ``m_d_factor`` would otherwise scale).

    Raises
    ------
    InvalidDataError
        For an unknown kind, a choice parameter without choices, ``low > high``, or a default that
        fails its own `check`.
    """

    default: Any
    meaning: str = ""
    kind: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[Any, ...] = ()
    supersedes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        kind = self.kind or _infer_kind(self.default, self.choices)
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "choices", tuple(self.choices))
        object.__setattr__(self, "supersedes", tuple(self.supersedes))
        if kind not in KINDS:
            raise InvalidDataError("Param.kind", f"{kind!r} is not one of {', '.join(KINDS)}")
        if kind == "choice" and not self.choices:
            raise InvalidDataError("Param.choices", "a choice parameter needs at least one choice")
        if not all(isinstance(c, str) for c in self.choices):
            raise InvalidDataError("Param.choices", f"choices are strings, got {self.choices!r}")
        if self.low is not None and self.high is not None and self.low > self.high:
            raise InvalidDataError("Param.low", f"{self.low!r} is above high = {self.high!r}")
        self.check("default", self.default)

    # ------------------------------------------------------------------ text
    def range_text(self) -> str:
        """The valid range as an interval (``"[0, 1)"``, ``"(0, inf)"``); empty for kinds without one."""
        if self.kind not in ("float", "int", "levels", "floats"):
            return ""
        if (self.low is None or self.low == -math.inf and not self.low_open) and \
                (self.high is None or self.high == math.inf and not self.high_open):
            return ""  # unbounded
        left = "(-inf" if self.low is None else f"{'(' if self.low_open else '['}{_num(self.low)}"
        right = "inf)" if self.high is None else f"{_num(self.high)}{')' if self.high_open else ']'}"
        return f"{left}, {right}"

    def type_text(self) -> str:
        """Kind and range in a few words: ``"int >= 1"``, ``"float in [0, 1)"``, ``"fixed|backtracking"``."""
        if self.kind == "choice":
            return "|".join(str(c) for c in self.choices)
        name = {"levels": "float or a;b;..", "floats": "floats a;b;..", "json": "JSON"}.get(self.kind, self.kind)
        rng = self.range_text()
        if rng and self.high is None and self.low is not None:  # one-sided: "int >= 1", "float > 0"
            return f"{name} {'>' if self.low_open else '>='} {_num(self.low)}"
        if rng and self.low is None and self.high is not None:
            return f"{name} {'<' if self.high_open else '<='} {_num(self.high)}"
        return f"{name} in {rng}" if rng else name

    def describe(self, name: str) -> str:
        """One line for ``bench list``: ``NAME=DEFAULT  TYPE in RANGE  MEANING``."""
        return "  ".join(s for s in (f"{name}={self.default!r}", self.type_text(), self.meaning) if s)

    # ------------------------------------------------------------------ values
    def check(self, name: str, value: Any) -> Any:
        """``value`` normalised to the parameter's kind (int, float, tuple, ...).

        Raises
        ------
        InvalidDataError
            Naming ``name``, the bad value and the valid range or choices.
        """
        kind = self.kind
        if kind == "json":
            return value
        if kind == "bool":
            if isinstance(value, (bool, np.bool_)):
                return bool(value)
            raise self._error(name, f"expected true or false, got {value!r}")
        if kind in ("choice", "str"):
            if kind == "choice":
                if isinstance(value, str) and value in self.choices:
                    return value
                listing = ", ".join(repr(c) for c in self.choices)
                raise self._error(name, f"{value!r} is not one of {listing}")
            if isinstance(value, str):
                return value
            raise self._error(name, f"expected a string, got {value!r}")
        if kind == "int":
            number = _as_int(value)
            if number is None:
                raise self._error(name, f"expected an integer, got {value!r}")
            self._in_range(name, number, value)
            return number
        if kind == "float":
            number = _as_float(value)
            if number is None:
                raise self._error(name, f"expected a number, got {value!r}")
            self._in_range(name, number, value)
            return number
        # levels, floats: one or several numbers, each in the range
        scalar = _as_float(value)
        if kind == "levels" and scalar is not None:
            self._in_range(name, scalar, value)
            return scalar
        entries = _as_floats(value)
        if entries is None or (kind == "levels" and not entries):
            what = "a number or a tuple of numbers" if kind == "levels" else "a tuple of numbers"
            raise self._error(name, f"expected {what}, got {value!r}")
        for entry in entries:
            self._in_range(name, entry, value)
        return entries

    def parse(self, name: str, text: str) -> Any:
        """The value written as CLI text (``"0.1;0.3"``, ``"yes"``, ``"1e4"``), checked by `check`.

        Raises
        ------
        InvalidDataError
            Naming ``name`` when the text cannot be read as this kind, or the value is out of range.
        """
        text = str(text).strip()
        kind = self.kind
        try:
            if kind == "bool":
                low = text.lower()
                if low not in _TRUE + _FALSE:
                    raise ValueError(text)
                value: Any = low in _TRUE
            elif kind == "int":
                try:
                    value = int(text)
                except ValueError:
                    number = float(text)
                    if not number.is_integer():
                        raise ValueError(text) from None
                    value = int(number)
            elif kind == "float":
                value = float(text)
            elif kind in ("levels", "floats"):
                parts = tuple(float(x) for x in text.split(";"))
                value = parts[0] if kind == "levels" and len(parts) == 1 else parts
            elif kind == "json":
                try:
                    value = json.loads(text)
                except json.JSONDecodeError:
                    value = text
            else:
                value = text
        except ValueError:
            raise self._error(name, f"cannot read {text!r} as {self.type_text()}") from None
        return self.check(name, value)

    # ------------------------------------------------------------------ helpers
    def _in_range(self, name: str, number: float, value: Any) -> None:
        lo = -math.inf if self.low is None else self.low
        hi = math.inf if self.high is None else self.high
        ok = not math.isnan(number)
        ok = ok and (number > lo if (self.low_open or self.low is None) else number >= lo)
        ok = ok and (number < hi if (self.high_open or self.high is None) else number <= hi)
        if not ok:
            finite = "(-inf, inf)" if self.low is None or self.high is None else "[-inf, inf]"
            if isinstance(value, (tuple, list, np.ndarray)):
                raise self._error(name, f"{_num(number)} in {value!r} is outside {self.range_text() or finite}")
            raise self._error(name, f"{value!r} is outside {self.range_text() or finite}")

    def _error(self, name: str, reason: str) -> InvalidDataError:
        return InvalidDataError(name, f"{reason} ({self.meaning})" if self.meaning else reason)


def as_param(value: Any) -> Param:
    """``value`` itself if it is a `Param`, else a `Param` with that default (kind from its type, no range).

    Examples
    --------
    >>> as_param(10.0).kind, as_param(3).kind, as_param(()).kind, as_param("x").kind
    ('float', 'int', 'floats', 'str')
    """
    if isinstance(value, Param):
        return value
    kind = _infer_kind(value, ())
    if kind == "floats" and not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value):
        kind = "json"
    if kind in ("float", "floats"):  # no range: any number, infinities included
        return Param(value, kind=kind, low=-math.inf, high=math.inf)
    return Param(value, kind=kind)


def _infer_kind(default: Any, choices: tuple[Any, ...]) -> str:
    if isinstance(default, (bool, np.bool_)):
        return "bool"
    if isinstance(default, numbers.Integral):
        return "int"
    if isinstance(default, numbers.Real):
        return "float"
    if isinstance(default, str):
        return "choice" if choices else "str"
    if isinstance(default, (tuple, list)):
        return "floats"
    return "json"


def _as_int(value: Any) -> int | None:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        return None
    if isinstance(value, numbers.Integral):
        return int(value)
    number = float(value)
    return int(number) if number.is_integer() else None


def _as_float(value: Any) -> float | None:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        return None
    return float(value)


def _as_floats(value: Any) -> tuple[float, ...] | None:
    if isinstance(value, np.ndarray):
        value = value.reshape(-1).tolist()
    if not isinstance(value, (tuple, list)):
        return None
    out = [_as_float(v) for v in value]
    return None if any(v is None for v in out) else tuple(out)  # type: ignore[misc]


def _num(x: float) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


__all__ = ["KINDS", "Param", "as_param"]
