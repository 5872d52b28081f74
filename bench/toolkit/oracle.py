"""Exact reward and reward-gradient oracle for an affine policy parametrisation (seed appendix).

For a policy ``K(theta)`` (a `bench.toolkit.policies.Parametrisation`, delayed form ``DK = 0``) the loop
on ``xi = [x; z]`` is ``xi+ = Acl xi + noise`` with stationary covariance ``X`` and the cost
``J = tr(M X)`` (seed Eq. (SSCost)). Here the plant input is perturbed as in seed Section III-C:
``u_plant = (G + diag(delta_t)) u`` with a constant gain ``G = diag(g)`` and optional white
multiplicative noise ``delta_t`` of per-channel variance ``s`` redrawn every time step. Then
``X`` solves the generalised Lyapunov equation

    X = Acl X Acl' + sum_i s_i E_i X E_i' + Wcl,    E_i = [B e_i; BK D e_i] [0, e_i' CK],

(for ``s = 0`` the ordinary one; for ``s > 0`` the loop must be *mean-square* stable), and the
cost weights the controller's output ``u`` (not the perturbed input), as in
`bench.toolkit.environment.Environment.cost`. ``J`` and ``dJ/dtheta`` are computed by casadi: the
Lyapunov equation is written on the ``n(n+1)/2`` free entries of the symmetric ``X`` and solved
symbolically, the gradient is reverse-mode automatic differentiation through that solve, and
the function is evaluated for a whole batch of ``(theta, g, s)`` columns at once (casadi
``Function.map``, optionally JIT-compiled C). ``benchmarks/oracle_throughput.py`` measures it.

Stability is tested in the same solve (Stein's theorem): the loop is (mean-square) stable iff
the solution of ``Z = Acl Z Acl' + sum_i s_i E_i Z E_i' + I`` is positive definite. Unstable
rows return ``J = inf`` and a zero gradient, never NaN.

`adjoint_gradient` is the independent numpy reference (one extra Lyapunov solve).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.kernel.errors import InvalidDataError
from bench.kernel.lti import dlyap
from bench.toolkit.policies import Parametrisation

# Rows are pushed through casadi in chunks of this many columns (one mapped call per chunk).
_CHUNK = 2048
# Largest closed-loop order compiled by default (see PolicyOracle's ``jit``).
_JIT_MAX_ORDER = 8


def _jit_directory() -> str:
    """Scratch directory for casadi's generated C and shared objects (not the working directory).

    casadi gives each file a unique name and deletes it when the compiled function is released.
    """
    import os
    import tempfile

    path = os.path.join(tempfile.gettempdir(), "lqgbench-jit")
    os.makedirs(path, exist_ok=True)
    return path + os.sep


def _use_jit(jit: bool | str, order: int) -> bool:
    if jit == "auto":
        return order <= _JIT_MAX_ORDER
    if not isinstance(jit, bool):
        raise InvalidDataError("jit", f"must be True, False or 'auto', got {jit!r}")
    return jit


@dataclass(frozen=True)
class OracleResult:
    """What one batched oracle call returns (row ``i`` belongs to ``theta[i]``).

    Attributes
    ----------
    cost : numpy.ndarray
        ``J`` per row, shape (N,); ``inf`` where the loop is not (mean-square) stable.
    gradient : numpy.ndarray or None
        ``dJ/dtheta``, shape (N, n_theta); zero where unstable. ``None`` if not requested.
    stable : numpy.ndarray
        Boolean (N,).
    """

    cost: np.ndarray
    gradient: np.ndarray | None
    stable: np.ndarray


def _vech_maps(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Elimination ``Lm`` (vech = Lm vec) and duplication ``Dm`` (vec = Dm vech), column-major vec."""
    pairs = [(i, j) for j in range(n) for i in range(j, n)]
    Lm = np.zeros((len(pairs), n * n))
    Dm = np.zeros((n * n, len(pairs)))
    for r, (i, j) in enumerate(pairs):
        Lm[r, i + j * n] = 1.0
        Dm[i + j * n, r] = 1.0
        Dm[j + i * n, r] = 1.0
    return Lm, Dm


class PolicyOracle:
    """Batched exact ``J(theta)`` and ``dJ/dtheta`` for one problem and one parametrisation.

    Built by `bench.toolkit.environment.make_environment` inside a closure; methods reach it only through
    `bench.toolkit.environment.Environment.policy_cost`, which returns `OracleResult` (numbers, no matrices).

    Parameters
    ----------
    problem : problems.Problem
        The plant (kept private to this object).
    parametrisation : Parametrisation
        Policy form; its sizes must match the plant's inputs and outputs.
    jit : bool or "auto"
        Compile the casadi functions to C (casadi's own QR linear solver, which code-generates)
        with the system compiler; otherwise casadi's virtual machine calls LAPACK's pivoted LU.
        ``"auto"`` (default) compiles when the closed loop has at most `_JIT_MAX_ORDER` states,
        where compiled code measured 2-6x faster per policy than the virtual machine (n = 6
        two-mass-spring: 28 vs 176 us; n = 7 flexible: 27 vs 61 us; n = 8 Boeing 747: 92 vs
        285 us) after a one-off compilation of 1.5-3.5 s, which `cached_oracle` amortises
        across cells. Falls back to the virtual machine if compilation fails.
    """

    def __init__(self, problem: Any, parametrisation: Parametrisation, *, jit: bool | str = "auto") -> None:
        import casadi as ca

        par = parametrisation
        m, p = problem.n_inputs, problem.n_outputs
        if (par.n_inputs, par.n_outputs) != (m, p):
            raise InvalidDataError("parametrisation", f"{par.name} is for {par.n_inputs} inputs / {par.n_outputs} "
                                                      f"outputs; the problem has {m} / {p}")
        self.n_theta = par.n_theta
        self.n_inputs = m
        ts = ca.SX.sym("theta", par.n_theta)
        gain = ca.SX.sym("gain", m)
        var = ca.SX.sym("var", m)
        A, B, Bw, C, D = (ca.DM(np.asarray(x, dtype=float)) for x in (problem.A, problem.B, problem.Bw, problem.C,
                                                                          problem.D))
        Q, R, W, V = (ca.DM(np.asarray(x, dtype=float)) for x in (problem.Q, problem.R, problem.W, problem.V))
        AK, BK, CK = par.matrices(ts)
        n, k = problem.A.shape[0], par.order
        G = ca.diag(gain)
        Bg, Dg = ca.mtimes(B, G), ca.mtimes(D, G)
        Acl = ca.vertcat(ca.horzcat(A, ca.mtimes(Bg, CK)),
                         ca.horzcat(ca.mtimes(BK, C), AK + ca.mtimes(ca.mtimes(BK, Dg), CK)))
        Wcl = ca.diagcat(ca.mtimes([Bw, W, Bw.T]), ca.mtimes([BK, V, BK.T]))
        M = ca.diagcat(Q, ca.mtimes([CK.T, R, CK]))
        N = n + k
        op = ca.SX.eye(N * N) - ca.kron(Acl, Acl)
        for i in range(m):
            Ei = ca.mtimes(ca.vertcat(B[:, i], ca.mtimes(BK, D[:, i])), ca.horzcat(ca.DM.zeros(1, n), CK[i, :]))
            op = op - var[i] * ca.kron(Ei, Ei)
        Lm, Dm = (ca.DM(x) for x in _vech_maps(N))
        # The symmetric-unknown system (SX, cheap) ...
        parts = ca.Function("parts", [ts, gain, var],
                            [ca.mtimes([Lm, op, Dm]),
                             ca.horzcat(ca.mtimes(Lm, ca.vec(Wcl)), ca.mtimes(Lm, ca.vec(ca.DM.eye(N)))),
                             ca.mtimes(ca.vec(M).T, Dm)])
        # ... solved by a pivoted LU (MX linear-solver node; casadi differentiates through it).
        self.jit = _use_jit(jit, N)
        theta, g_mx, s_mx = ca.MX.sym("theta", par.n_theta), ca.MX.sym("gain", m), ca.MX.sym("var", m)
        lhs, rhs, mrow = parts(theta, g_mx, s_mx)
        sol = ca.solve(lhs, rhs, "qr" if self.jit else "lapacklu")
        J = ca.mtimes(mrow, sol[:, 0])
        Z = ca.mtimes(ca.DM(Dm), sol[:, 1])
        opts = {"jit": True, "compiler": "shell",
                "jit_options": {"flags": ["-O2"], "verbose": False, "directory": _jit_directory()}}
        args = ([theta, g_mx, s_mx], [J, ca.gradient(J, theta), Z]), ([theta, g_mx, s_mx], [J, Z])
        try:
            self._fg = ca.Function("policy_cost_grad", *args[0], opts if self.jit else {})
            self._f = ca.Function("policy_cost", *args[1], opts if self.jit else {})
        except RuntimeError:  # no working C compiler: casadi's virtual machine with LAPACK's LU
            self.jit = False
            sol = ca.solve(lhs, rhs, "lapacklu")
            J = ca.mtimes(mrow, sol[:, 0])
            Z = ca.mtimes(ca.DM(Dm), sol[:, 1])
            self._fg = ca.Function("policy_cost_grad", [theta, g_mx, s_mx], [J, ca.gradient(J, theta), Z])
            self._f = ca.Function("policy_cost", [theta, g_mx, s_mx], [J, Z])
        self._N = N
        self._maps: dict[tuple[bool, int], Any] = {}

    def _mapped(self, gradient: bool, size: int) -> Any:
        key = (gradient, size)
        if key not in self._maps:
            f = self._fg if gradient else self._f
            self._maps[key] = f.map(size, "thread", 2) if size > 1 else f
        return self._maps[key]

    def __call__(self, theta: np.ndarray, gain: np.ndarray | None = None, var: np.ndarray | None = None,
                 *, gradient: bool = True) -> OracleResult:
        """Evaluate a batch.

        Parameters
        ----------
        theta : array_like, shape (N, n_theta) or (n_theta,)
            Policies.
        gain : array_like, shape (N, m) or (m,), optional
            Constant input gain ``g`` per row (``1 + delta``); ones when omitted.
        var : array_like, shape (N, m) or (m,), optional
            Variance of the per-step input noise per row (``step`` perturbation); zero when omitted.
        gradient : bool
            Also return ``dJ/dtheta``.
        """
        theta = np.asarray(theta, dtype=float)
        if theta.ndim == 1:
            theta = theta[None]
        if theta.ndim != 2 or theta.shape[1] != self.n_theta:
            raise InvalidDataError("theta", f"expected shape (N, {self.n_theta}), got {theta.shape}")
        rows = theta.shape[0]
        m = self.n_inputs
        gain = np.broadcast_to(np.ones(m) if gain is None else np.asarray(gain, dtype=float), (rows, m))
        var = np.broadcast_to(np.zeros(m) if var is None else np.asarray(var, dtype=float), (rows, m))
        if np.any(var < 0):
            raise InvalidDataError("var", "input-noise variances must be >= 0")
        cost = np.empty(rows)
        grad = np.empty((rows, self.n_theta)) if gradient else None
        Z = np.empty((rows, self._N, self._N))
        for start in range(0, rows, _CHUNK):
            stop = min(rows, start + _CHUNK)
            size = stop - start
            # Pad to a power of two so that only a handful of mapped (compiled) sizes exist.
            width = min(_CHUNK, 1 << max(0, size - 1).bit_length())
            pad = np.arange(start, start + width).clip(max=stop - 1)
            f = self._mapped(gradient, width)
            out = f(theta[pad].T, gain[pad].T, var[pad].T)
            cost[start:stop] = np.asarray(out[0]).ravel()[:size]
            if gradient:
                grad[start:stop] = np.asarray(out[1]).T[:size]
            Z[start:stop] = np.asarray(out[-1]).T[:size].reshape(size, self._N, self._N, order="F")
        stable = _positive_definite(Z) & np.isfinite(cost) & (cost >= 0)
        if gradient:
            stable &= np.all(np.isfinite(grad), axis=1)
            grad[~stable] = 0.0
        cost[~stable] = math.inf
        return OracleResult(cost=cost, gradient=grad, stable=stable)


_ORACLES: dict[tuple[Any, ...], PolicyOracle] = {}
_ORACLE_CACHE_SIZE = 16


def cached_oracle(problem: Any, parametrisation: Parametrisation) -> PolicyOracle:
    """A `PolicyOracle` shared by every environment of the same problem data and policy form.

    Building (and JIT-compiling) an oracle costs up to a few seconds; worker processes run many
    cells of one problem, so the compiled functions are kept per (problem data, form).
    """
    key = (problem.fingerprint(), parametrisation.key)
    if key not in _ORACLES:
        if len(_ORACLES) >= _ORACLE_CACHE_SIZE:
            _ORACLES.pop(next(iter(_ORACLES)))
        _ORACLES[key] = PolicyOracle(problem, parametrisation)
    return _ORACLES[key]


def _positive_definite(Z: np.ndarray) -> np.ndarray:
    """Row-wise test that symmetric ``Z`` (N, n, n) is positive definite (finite, min eigenvalue > 0)."""
    ok = np.all(np.isfinite(Z), axis=(1, 2))
    out = np.zeros(Z.shape[0], dtype=bool)
    if ok.any():
        Zs = Z[ok]
        eig = np.linalg.eigvalsh(0.5 * (Zs + np.swapaxes(Zs, 1, 2)))
        out[ok] = eig[:, 0] > 1e-12 * np.maximum(1.0, eig[:, -1])
    return out


# --------------------------------------------------------------------- numpy reference

def closed_loop_data(problem: Any, par: Parametrisation, theta: np.ndarray,
                     gain: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Acl, Wcl, M)`` in numpy for one ``theta`` (input gain ``g`` on ``B`` and ``D``)."""
    AK, BK, CK = par.matrices(np.asarray(theta, dtype=float))
    g = np.ones(problem.n_inputs) if gain is None else np.asarray(gain, dtype=float)
    Bg, Dg = problem.B * g, problem.D * g
    Acl = np.block([[problem.A, Bg @ CK], [BK @ problem.C, AK + BK @ Dg @ CK]])
    Wcl = _blkdiag(problem.Bw @ problem.W @ problem.Bw.T, BK @ problem.V @ BK.T)
    M = _blkdiag(problem.Q, CK.T @ problem.R @ CK)
    return Acl, Wcl, M


def adjoint_gradient(problem: Any, par: Parametrisation, theta: np.ndarray, gain: np.ndarray | None = None,
                     *, lyap: Any = dlyap) -> tuple[float, np.ndarray]:
    """Reference ``(J, dJ/dtheta)`` by the adjoint method (two Lyapunov solves; ``var = 0``).

    With ``X = Acl X Acl' + Wcl`` and ``Y = Acl' Y Acl + M``, for each direction
    ``dJ = tr(Y dWcl) + tr(X dM) + 2 tr(Y dAcl X Acl')`` (differentiate ``J = tr(M X)`` and
    substitute the differentiated Lyapunov equation of the seed appendix). Because the
    parametrisation is affine, ``dAcl`` is the closed loop's linear part along ``e_i``;
    ``dWcl`` and ``dM`` follow from the product rule on ``BK V BK'`` and ``CK' R CK``.
    ``lyap(A, W)`` solves ``X = A X A' + W`` (default `bench.kernel.lti.dlyap`). Returns ``(inf, 0)``
    for an unstable loop.
    """
    theta = np.asarray(theta, dtype=float)
    Acl, Wcl, M = closed_loop_data(problem, par, theta, gain)
    if np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
        return math.inf, np.zeros(par.n_theta)
    X = lyap(Acl, Wcl)
    Y = lyap(Acl.T, M)
    J = float(np.trace(M @ X))
    AK, BK, CK = par.matrices(theta)
    zero = np.zeros(par.n_theta)
    grad = np.empty(par.n_theta)
    n = problem.A.shape[0]
    g = np.ones(problem.n_inputs) if gain is None else np.asarray(gain, dtype=float)
    for i in range(par.n_theta):
        e = zero.copy()
        e[i] = 1.0
        dAK, dBK, dCK = (a - b for a, b in zip(par.matrices(e), par.matrices(zero)))
        dAcl = np.block([[np.zeros((n, n)), (problem.B * g) @ dCK],
                         [dBK @ problem.C, dAK + dBK @ (problem.D * g) @ CK + BK @ (problem.D * g) @ dCK]])
        dW = _blkdiag(np.zeros((n, n)), dBK @ problem.V @ BK.T + BK @ problem.V @ dBK.T)
        dM = _blkdiag(np.zeros((n, n)), dCK.T @ problem.R @ CK + CK.T @ problem.R @ dCK)
        grad[i] = np.trace(Y @ dW) + np.trace(X @ dM) + 2.0 * np.trace(Y @ dAcl @ X @ Acl.T)
    return J, grad


def _blkdiag(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros((a.shape[0] + b.shape[0], a.shape[1] + b.shape[1]))
    out[:a.shape[0], :a.shape[1]] = a
    out[a.shape[0]:, a.shape[1]:] = b
    return out


__all__ = ["OracleResult", "PolicyOracle", "adjoint_gradient", "cached_oracle", "closed_loop_data"]
