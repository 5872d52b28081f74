"""Disk-margin targets relative to each plant's own LQG margin.

A fixed target (``m_d >= 1.2``) asks nothing of a plant whose LQG controller already has
``m_d = 5`` and too much of one near 1, so the frontier methods take their target as a multiple of
the optimal LQG controller's disk gain margin ``m_d_LQG`` (`bench.kernel.scoring.lqg_reference`), unless
an absolute target is given. For a model-free method the harness resolves a relative target to an
absolute one before the method runs (`absolute_target`): the method is told the target, never the
plant's LQG margin as such.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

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


def absolute_target(method: Any, problem: Any, params: Mapping[str, Any]) -> dict[str, Any]:
    """``params`` for a model-free method, with a relative target turned into the absolute ``m_d``.

    A model-free method cannot compute ``m_d_LQG``; a target relative to it is the user's
    specification, so the harness states it as the number it stands for before the method runs
    (the row keeps the parameters as given). Model-based methods, and methods that declare no
    `TARGET_PARAMETERS`, get ``params`` unchanged.
    """
    declared = getattr(method, "parameters", {})
    if (getattr(method, "access", None) != "model-free" or "m_d_factor" not in declared or "m_d" not in declared
            or params.get("m_d")):
        return dict(params)
    return {**params, "m_d": disk_margin_target(problem, 0.0, params["m_d_factor"])}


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
