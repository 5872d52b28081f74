"""How many threads the BLAS/LAPACK library may use around a computation.

OpenBLAS parallelises one call over the cores, which pays only for large matrices: on the
reference 2-core machine a score of a closed loop of order 100 takes 0.15 s with two BLAS threads
and 0.04 s with one (``benchmarks/scoring_throughput.py``), and concurrent callers from several
Python threads are serialised by OpenBLAS's own pool. `limited` caps the library's threads for a
block of code and restores them afterwards (threadpoolctl).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from threadpoolctl import ThreadpoolController

# Closed loops below this order are scored with one BLAS thread (measured break-even: about 500).
SINGLE_THREAD_BELOW_ORDER = 500

_CONTROLLER: list[ThreadpoolController] = []


def _controller() -> ThreadpoolController:
    """The process's controller (built once: it scans the loaded libraries)."""
    if not _CONTROLLER:
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0]


@contextlib.contextmanager
def limited(threads: int | None) -> Iterator[None]:
    """Cap BLAS threads at ``threads`` inside the block (``None``: leave them as they are)."""
    if threads is None:
        yield
        return
    with _controller().limit(limits=threads, user_api="blas"):
        yield


__all__ = ["SINGLE_THREAD_BELOW_ORDER", "limited"]
