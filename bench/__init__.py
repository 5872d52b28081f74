"""lqgbench: the kernel's public names (importing ``bench`` loads the numerical kernel only).

Public API
----------
``Controller(AK, BK, CK, DK=None, dt=...)``, ``score(problem, controller)``,
``disk_margin(L, skew=0.0)``, ``exact_cost``, ``MonteCarlo`` and the exceptions; see README.md.
The layers (`bench.kernel`, `bench.toolkit`, `bench.harness`, `bench.report`) are described in
docs/architecture.md.
"""

from bench.kernel.controller import Controller
from bench.kernel.errors import (
    InvalidControllerError,
    InvalidDataError,
    InvalidProblemError,
    LqgBenchError,
    MethodError,
    UnknownNameError,
)
from bench.kernel.margins import disk_margin
from bench.kernel.scoring import Scores, exact_cost, score
from bench.kernel.simulate import MonteCarlo

__all__ = [
    "Controller",
    "InvalidControllerError",
    "InvalidDataError",
    "InvalidProblemError",
    "LqgBenchError",
    "MethodError",
    "MonteCarlo",
    "Scores",
    "UnknownNameError",
    "disk_margin",
    "exact_cost",
    "score",
]
