"""Settings of a test session: one BLAS thread per test process, unless the caller chose a count.

The default run spreads the tests over one process per core (pytest-xdist, ``-n auto`` in
pyproject.toml); a second BLAS thread in each would only contend for the same cores (the suite's
matrices are small). The variables are set before the tests start their subprocesses, which inherit
them, and `threadpoolctl` applies the same limit to a BLAS library that is loaded already. A count
given in the environment (``OPENBLAS_NUM_THREADS=2 python -m pytest``) is left as it is: every
result the tests check is the same at any thread count.
"""

from __future__ import annotations

import os

from threadpoolctl import threadpool_limits

_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

if not any(name in os.environ for name in _THREAD_VARIABLES):
    os.environ.update({name: "1" for name in _THREAD_VARIABLES})
    threadpool_limits(1)
