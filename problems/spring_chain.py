"""A lightly damped plant of any order: a chain of masses and springs on an elastic foundation.

Not in the catalog: it exists to test and benchmark the scorer at large closed-loop orders
(``tests/test_scoring_scale.py``, ``benchmarks/scoring_throughput.py``). ``k`` unit masses in a row,
joined by unit springs, the first also to a wall, and each tied to the ground by a unit spring,
with modal damping ``zeta`` in every mode (damping matrix ``2 zeta K^{1/2}``, ``K`` the stiffness
matrix), so the undamped frequencies fill ``[1, sqrt(5)]`` rad/s. The control force acts on the
free end mass; the sensors measure the positions of that mass and of the middle one; a force
disturbance acts on every mass. Sampled by a zero-order hold; order ``2 k``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from problems.problem import ContinuousOrigin, Problem


def spring_chain(masses: int, *, zeta: float = 0.02, Ts: float = 0.1) -> Problem:
    """The chain with ``masses`` masses (plant order ``2 masses``) as a validated `Problem`.

    Parameters
    ----------
    masses : int
        Number of masses, at least 2.
    zeta : float
        Damping ratio of every mode.
    Ts : float
        Sample time in seconds (the fastest mode, sqrt(5) rad/s, is sampled 28 times per period at 0.1).

    Returns
    -------
    Problem
        ``Q`` penalises every position (identity on the positions), ``R = 1``, ``W = I`` (one
        unit-variance force per mass), ``V = 0.01 I``.

    Examples
    --------
    >>> p = spring_chain(5)
    >>> p.n_states, p.n_inputs, p.n_outputs
    (10, 1, 2)
    """
    if masses < 2:
        raise ValueError(f"masses: a chain needs at least 2, got {masses}")
    k = masses
    # Stiffness: a unit spring to the ground per mass plus unit springs between neighbours.
    K = 3.0 * np.eye(k) - np.eye(k, k, 1) - np.eye(k, k, -1)
    K[-1, -1] = 2.0
    vals, vecs = np.linalg.eigh(K)
    damping = 2.0 * zeta * (vecs * np.sqrt(vals)) @ vecs.T
    A = np.block([[np.zeros((k, k)), np.eye(k)], [-K, -damping]])
    B = np.zeros((2 * k, 1))
    B[-1, 0] = 1.0
    Bw = np.vstack([np.zeros((k, k)), np.eye(k)])
    C = np.zeros((2, 2 * k))
    C[0, k - 1] = 1.0
    C[1, (k - 1) // 2] = 1.0
    origin = ContinuousOrigin(A=A, B=B, Bw=Bw, C=C, note=f"spring chain, {k} masses, modal damping {zeta}")
    return Problem.from_continuous(
        f"spring-chain-{2 * k}", origin, Ts,
        Q=scipy.linalg.block_diag(np.eye(k), np.zeros((k, k))), R=[[1.0]], W=np.eye(k), V=0.01 * np.eye(2),
        title=f"Chain of {k} masses on an elastic foundation, modal damping {zeta} (order {2 * k})",
        notes="Scalable test plant for the scorer; not a catalogued benchmark problem.",
    )
