"""Disk-margin targets relative to each plant's own LQG margin.

A fixed target (``m_d >= 1.2``) asks nothing of a plant whose LQG controller already has
``m_d = 5`` and too much of one near 1, so the frontier methods take their target as a multiple of
the optimal LQG controller's disk margin ``m_d_LQG`` (`bench.kernel.scoring.lqg_reference`), unless
an absolute target is given.
"""

from __future__ import annotations

import math
from typing import Any

from bench.kernel.errors import InvalidDataError
from bench.kernel.scoring import lqg_reference
from bench.toolkit.parameters import Param

#: The relative targets the frontier methods sweep by default (also the report's matched levels).
RELATIVE_TARGETS: tuple[float, ...] = (1.1, 1.25, 1.5, 2.0)

#: The target parameters every frontier method declares, resolved by `disk_margin_target`.
TARGET_PARAMETERS: dict[str, Param] = {
    "m_d_factor": Param(1.25, "disk-margin target as a multiple of the LQG margin m_d_LQG", low=1.0, low_open=True),
    "m_d": Param(0.0, "absolute target (0: relative); replaces the m_d_factor grid",
                 low=0.0, high=math.inf, supersedes=("m_d_factor",)),
}


def disk_margin_target(problem: Any, m_d: float, m_d_factor: float) -> float:
    """The absolute target ``m_d`` if it is given (> 1), else ``m_d_factor * m_d_LQG`` of ``problem``.

    Raises
    ------
    InvalidDataError
        Naming ``m_d`` when it is neither 0 (unset) nor > 1, or ``m_d_factor`` when it is not > 1.

    Examples
    --------
    >>> import problems
    >>> round(disk_margin_target(problems.get("doyle"), 0.0, 1.5), 4)
    1.501
    """
    if m_d:
        if not m_d > 1.0:
            raise InvalidDataError("m_d", f"an absolute disk-margin target must be > 1 (or 0: use m_d_factor), "
                                          f"got {m_d!r}")
        return float(m_d)
    if not (m_d_factor > 1.0 and math.isfinite(m_d_factor)):
        raise InvalidDataError("m_d_factor", f"must be a finite number > 1, got {m_d_factor!r}")
    return float(m_d_factor) * lqg_reference(problem).m_d
