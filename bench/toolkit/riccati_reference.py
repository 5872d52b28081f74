"""Independent reference for both routes of H-infinity synthesis: slycot's discrete-time Riccati ``sb10dd``.

The Riccati route of `bench.hinf_synthesis` (`bench.toolkit.hinf_riccati`) maps the plant to continuous
time and uses ``sb10fd``; this module calls the discrete-time routine directly, on the plant as given.
Used by the tests (``tests/test_hinf.py``, ``tests/test_hinf_synthesis.py``, ``tests/test_hinf_riccati.py``).
"""

from __future__ import annotations

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.lti import hinf_norm
from bench.toolkit.generalized_plant import GeneralizedPlant


def sb10dd_achieves(P: GeneralizedPlant, gamma: float) -> bool:
    """True when ``sb10dd`` returns, for level ``gamma``, a controller that stabilises ``P`` and
    attains ``||T||_inf <= gamma (1 + 1e-6)``.

    ``D22`` is passed to sb10dd with the rest of ``D`` (`GeneralizedPlant.as_slycot`); sb10dd's
    controller reads ``y`` itself, and the loop is closed with ``D22`` by `GeneralizedPlant.close`.

    sb10dd's own success is not enough: below the optimum it sometimes returns, without error, a
    controller that does not stabilise the loop or whose closed-loop norm is far above gamma
    (spinning-satellite, weight 10: norm 3088 at gamma 150), so each candidate is checked with
    `bench.kernel.lti.hinf_norm`.
    """
    import slycot

    A, B, C, D, nc, nm = P.as_slycot()
    try:
        out = slycot.sb10dd(A.shape[0], B.shape[1], C.shape[0], nc, nm, gamma, A, B, C, D)
    except Exception:  # noqa: BLE001 - slycot raises several types for "no controller at this level"
        return False
    K = Controller(AK=out[1], BK=out[2], CK=out[3], DK=out[4], dt=P.dt)
    cl = P.close(K)
    if not np.max(np.abs(np.linalg.eigvals(cl[0]))) < 1.0:
        return False
    return hinf_norm(*cl, P.dt).value <= gamma * (1.0 + 1e-6)


def sb10dd_gamma(P: GeneralizedPlant, hi: float, rtol: float = 1e-6) -> float:
    """Smallest level at which `sb10dd_achieves` holds, by bisection on ``[1e-6, hi]`` (``hi`` doubled
    until it holds), to ``rtol`` relative. ``P`` may have ``D22 != 0``. This is the optimum of the
    standard problem (controller feedthrough free), the one ``hinf_synthesis(P, "current")`` solves."""
    lo = 1e-6
    while not sb10dd_achieves(P, hi):
        hi *= 2.0
    while hi / lo - 1.0 > rtol:
        mid = np.sqrt(lo * hi)
        hi, lo = (mid, lo) if sb10dd_achieves(P, mid) else (hi, mid)
    return hi
