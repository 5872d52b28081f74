"""lqgbench: the kernel's public names (importing ``bench`` loads the numerical kernel only).

Public API
----------
``Controller(AK, BK, CK, DK=None, dt=...)``, ``GeneralizedPlant(A, B1, B2, C1, C2, D11, D12, D21,
D22=None, dt=...)``, ``score(problem, controller)``, ``disk_margin(L, skew=0.0)``, ``exact_cost``,
``support_scores(problem, controller, b)``, ``MonteCarlo`` and the exceptions; see README.md.

``hinf_synthesis`` (and its result type ``HinfSynthesis``) belong to the building blocks
(`bench.toolkit.hinf`, cvxpy + Clarabel): they are resolved on first access by the module
``__getattr__`` below (PEP 562), so ``import bench`` still loads neither the toolkit nor cvxpy.
The layers (`bench.kernel`, `bench.toolkit`, `bench.harness`, `bench.report`) are described in
docs/architecture.md.
"""

import importlib
from typing import Any

from bench.kernel.controller import Controller
from bench.kernel.errors import (
    InvalidControllerError,
    InvalidDataError,
    InvalidProblemError,
    LqgBenchError,
    MethodError,
    UnknownNameError,
)
from bench.kernel.generalized_plant import GeneralizedPlant
from bench.kernel.margins import disk_margin
from bench.kernel.scoring import Scores, exact_cost, score
from bench.kernel.simulate import MonteCarlo
from bench.kernel.support import SupportScores, support_scores

#: Names of a higher layer that ``bench`` offers, and the module each is read from on first access.
#: The only place where layer 0 names a module above it (tests/test_architecture.py checks that).
LAZY: dict[str, str] = {
    "HinfSynthesis": "bench.toolkit.hinf",
    "hinf_synthesis": "bench.toolkit.hinf",
}

__all__ = [
    "Controller",
    "GeneralizedPlant",
    "HinfSynthesis",
    "InvalidControllerError",
    "InvalidDataError",
    "InvalidProblemError",
    "LqgBenchError",
    "MethodError",
    "MonteCarlo",
    "Scores",
    "SupportScores",
    "UnknownNameError",
    "disk_margin",
    "exact_cost",
    "hinf_synthesis",
    "score",
    "support_scores",
]


def __getattr__(name: str) -> Any:
    """``bench.hinf_synthesis`` and ``bench.HinfSynthesis``: imported from `LAZY`'s module when first used."""
    if name not in LAZY:
        raise AttributeError(f"module 'bench' has no attribute {name!r}")
    value = getattr(importlib.import_module(LAZY[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(LAZY))
