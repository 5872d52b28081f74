"""The seed's input perturbation (Section III-C): ``Delta_i = 1 + delta_i``, ``delta_i ~ U[-b_i, b_i]``.

One level ``b_i`` per plant-input channel, held by `PerturbationLevel`: it reads the CLI text,
checks the levels, and draws the input gains for the policy searches, the rollout simulator and
the Gymnasium wrapper. The method parameter ``b`` is declared by `PerturbationLevel.parameter`.

Examples
--------
>>> import numpy as np
>>> level = PerturbationLevel.of(0.2, 2)
>>> level.levels.tolist()
[0.2, 0.2]
>>> gains = level.draw(np.random.default_rng(0), 3)
>>> gains[0].tolist(), bool(np.all(np.abs(gains - 1) <= 0.2))
([1.0, 1.0], True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.kernel.errors import InvalidDataError
from bench.toolkit.parameters import Param

#: What ``b`` means, as ``bench list`` shows it.
MEANING = "input perturbation: Delta_i = 1 + U[-b_i, b_i] per channel"


@dataclass(frozen=True, eq=False)
class PerturbationLevel:
    """Per-channel input perturbation levels ``b`` (each in ``[0, 1)``) and the draws they define.

    Attributes
    ----------
    levels : numpy.ndarray
        Shape ``(m,)``: one level per plant input (read-only).
    """

    levels: np.ndarray

    def __post_init__(self) -> None:
        arr = np.array(self.levels, dtype=float).reshape(-1)
        _LEVEL.check("b", tuple(arr.tolist()))
        arr.setflags(write=False)
        object.__setattr__(self, "levels", arr)

    # ------------------------------------------------------------------ construction
    @staticmethod
    def parameter(default: float | tuple[float, ...] = 0.0, meaning: str = MEANING) -> Param:
        """The declaration of a method parameter ``b``: a float or one float per channel, in ``[0, 1)``.

        Levels lie in ``[0, 1)`` so that ``Delta = 1 + delta`` stays positive.
        """
        return Param(default, meaning, kind="levels", low=0.0, high=1.0, high_open=True)

    @staticmethod
    def parse(text: str, field: str = "b") -> float | tuple[float, ...]:
        """The parameter value written as text: ``"0.2"`` -> 0.2, ``"0.1;0.3"`` -> (0.1, 0.3).

        Raises
        ------
        InvalidDataError
            Naming ``field`` for unreadable text or a level outside ``[0, 1)``.
        """
        return _LEVEL.parse(field, text)

    @classmethod
    def of(cls, b: Any, m: int, field: str = "b") -> "PerturbationLevel":
        """Levels for ``m`` input channels: a scalar applies to every channel, else one per channel.

        Raises
        ------
        InvalidDataError
            Naming ``field`` for a level outside ``[0, 1)`` or a count other than 1 or ``m``.
        """
        if isinstance(b, cls):
            arr = b.levels
        else:
            arr = np.asarray(_LEVEL.check(field, b), dtype=float).reshape(-1)
        if arr.size == 1:
            arr = np.full(m, float(arr[0]))
        if arr.size != m:
            raise InvalidDataError(field, f"needs one level per input channel ({m}) or one for all, got {arr.size}")
        return cls(arr)

    # ------------------------------------------------------------------ facts
    @property
    def n_channels(self) -> int:
        """Number of input channels ``m``."""
        return int(self.levels.size)

    @property
    def active(self) -> bool:
        """Whether any level is positive (otherwise every draw is the nominal plant)."""
        return bool(np.any(self.levels > 0))

    def step_variance(self) -> np.ndarray:
        """``var(delta_i) = b_i^2 / 3`` of ``delta_i ~ U[-b_i, b_i]``, shape ``(m,)``."""
        return self.levels ** 2 / 3.0

    def tolist(self) -> list[float]:
        """The levels as a list (for JSON records)."""
        return self.levels.tolist()

    # ------------------------------------------------------------------ draws
    def draw(self, rng: np.random.Generator, count: int, nominal_first: bool = True) -> np.ndarray:
        """``count`` draws of ``Delta_i = 1 + delta_i``, ``delta_i ~ U[-b_i, b_i]``, independent per channel.

        Shape ``(count, m)``, from one call ``rng.uniform(-b, b, size=(count, m))``. With
        ``nominal_first`` the first row is set to ones (the nominal plant is always one of the
        samples); the generator is advanced the same either way.
        """
        gains = 1.0 + rng.uniform(-self.levels, self.levels, size=(count, self.n_channels))
        if nominal_first:
            gains[0] = 1.0
        return gains

    def draw_disk(self, rng: np.random.Generator, count: int, nominal_first: bool = True) -> np.ndarray:
        """``count`` draws of ``Delta_i ~ U[1/m_i, m_i]``, ``m_i = 1 + b_i`` (the seed's disk model).

        Shape ``(count, m)``, from one call ``rng.uniform(1/m, m, size=(count, m))``; the first row
        set to ones with ``nominal_first``.
        """
        md = 1.0 + self.levels
        gains = rng.uniform(1.0 / md, md, size=(count, self.n_channels))
        if nominal_first:
            gains[0] = 1.0
        return gains

    def __repr__(self) -> str:
        return f"PerturbationLevel({self.tolist()})"


#: The rule for ``b`` that every check here applies.
_LEVEL = PerturbationLevel.parameter()


__all__ = ["MEANING", "PerturbationLevel"]
