"""structured-frontier's constraint Jacobian: milliseconds per call, adjoint form against the explicit one.

SLSQP asks `methods.structured_frontier._Loop.sensitivity_peaks` for the gradient of
``sigma_max(S_i(e^{jw}) - I/2)`` on every grid frequency at every iterate. The method computes
``Re(u' dM_i v)`` in adjoint form, ``Re(u' dU_i x + y dB_i v + y dA_i x)`` with ``x = X v`` and
``y = u' Y`` (three real matrix products over all parameters and frequencies). The baseline, measured
in the same run on the same points, is the explicit form: every ``dM_i = dU_i X + Y dB_i + Y dA_i X``
built (the last term as one matrix product of the outer products ``Y (x) X`` with the stacked ``dA_i``,
the others with `numpy.einsum`), then contracted with the singular vectors. The script prints the time per
call of each, their ratio, and the largest difference between the two gradients relative to the
largest gradient entry.

Cases: Doyle (companion-2, SISO), DIS1 (block-companion-8, 4 inputs, 64 parameters), HE3 (full-8,
4 inputs and 6 outputs, 144 parameters), each at a stabilising policy found by discount annealing
(`bench.toolkit.stabilise`), on the method's default 128-point grid.

Run: ``python benchmarks/frontier_gradient.py [--problems doyle,DIS1,HE3] [--repeats N]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import problems
from bench.toolkit.environment import make_environment
from bench.toolkit.policies import search_form
from bench.toolkit.stabilise import anneal, start_points
from methods.structured_frontier import _Loop, frequency_grid


def explicit_gradient(loop: _Loop, theta: np.ndarray, freqs: np.ndarray) -> np.ndarray:
    """The baseline: ``d sigma_max / d theta`` from the explicit ``dM_i`` (F, P, m, m)."""
    Acl, Bd, Ux = loop.parts(theta)
    N, m = Acl.shape[0], loop.m
    z = np.exp(1j * freqs)
    lhs = z[:, None, None] * np.eye(N)[None] - Acl[None]
    X = np.linalg.solve(lhs, np.broadcast_to(Bd.astype(complex), (z.size, N, m)))
    M = Ux @ X + 0.5 * np.eye(m)
    U, _, Vh = np.linalg.svd(M)
    Y = np.swapaxes(np.linalg.solve(np.swapaxes(lhs, 1, 2),
                                    np.broadcast_to(Ux.T.astype(complex), (z.size, N, m))), 1, 2)
    dA, dB, dU = loop.d_parts(theta)
    P, F = dA.shape[0], z.size
    # Y dA_i X for every (i, f) as one product of the (F m m, N^2) outer products Y (x) X with dA.
    YX = np.einsum("fan,fqb->fabnq", Y, X).reshape(F * m * m, N * N)
    dM = (YX @ dA.reshape(P, N * N).T).reshape(F, m, m, P).transpose(0, 3, 1, 2)
    dM += np.einsum("pan,fnb->fpab", dU, X) + np.einsum("fan,pnb->fpab", Y, dB)
    return np.real(np.einsum("fa,fpab,fb->fp", np.conj(U[:, :, 0]), dM, np.conj(Vh[:, 0, :])))


def per_call(fn, repeats: int) -> float:
    """Seconds per call of ``fn()`` (best of three batches of ``repeats`` calls)."""
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--problems", default="doyle,DIS1,HE3")
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    freqs = frequency_grid(128)
    print(f"{'problem':8} {'form':20} {'P':>4} {'m':>2} {'adjoint ms':>11} {'explicit ms':>12} {'ratio':>6} "
          f"{'rel diff':>9}")
    for name in args.problems.split(","):
        p = problems.get(name)
        par = search_form("auto", 0, p.n_inputs, p.n_outputs, p.n_states)
        annealed = anneal(make_environment(p), par, start_points(np.random.default_rng(0), 2, par.n_theta, 1e-3))
        theta = annealed.theta[np.flatnonzero(annealed.reached)[0]]
        loop = _Loop(p, par)
        g_adj = loop.sensitivity_peaks(theta, freqs)[1]
        g_exp = explicit_gradient(loop, theta, freqs)
        diff = float(np.max(np.abs(g_adj - g_exp)) / np.max(np.abs(g_exp)))
        t_adj = per_call(lambda: loop.sensitivity_peaks(theta, freqs), args.repeats)
        t_exp = per_call(lambda: explicit_gradient(loop, theta, freqs), args.repeats)
        print(f"{name:8} {par.name:20} {par.n_theta:4d} {p.n_inputs:2d} {1e3 * t_adj:11.2f} {1e3 * t_exp:12.2f} "
              f"{t_exp / t_adj:6.1f} {diff:9.1e}")


if __name__ == "__main__":
    main()
