"""A seeded random stable SISO plant of any order, for scaling the policy oracle.

Not in the catalog: it exists to test and benchmark the oracle at closed-loop orders the built-in
problems do not reach (``tests/test_oracle.py``, ``benchmarks/oracle_throughput.py``). ``A`` is a
standard normal matrix scaled to spectral radius 0.9, ``B`` and ``C`` are standard normal,
``Bw = Q = W = I``, ``R = V = 1``, ``Ts = 1``.
"""

from __future__ import annotations

import numpy as np

from problems.problem import Problem


def random_plant(order: int, seed: int = 0) -> Problem:
    """The plant of order ``order`` drawn with ``numpy.random.default_rng(seed)``.

    Examples
    --------
    >>> random_plant(6).n_states
    6
    """
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((order, order))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    return Problem(name=f"random-{order}", A=A, B=rng.standard_normal((order, 1)), Bw=np.eye(order),
                   C=rng.standard_normal((1, order)), Q=np.eye(order), R=np.eye(1), W=np.eye(order), V=np.eye(1),
                   Ts=1.0)
