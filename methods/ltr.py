"""LTR: loop-transfer recovery at the plant input (Doyle & Stein 1979, 1981), delayed or current form.

The LQR gain ``K`` is kept; the Kalman filter is designed for the fictitious process noise
``Bw W Bw' + q_eff^2 B B'`` with ``q_eff^2 = q^2 ||Bw W Bw'|| / ||B B'||`` (spectral norms), so
``q`` is problem-independent: ``q = 1`` adds fictitious input noise of the same size as the real
process noise, ``q = 0`` is LQG. As ``q -> inf``:

* ``form="current"`` (current estimator, ``u_t = -K xhat_{t|t}``, controller with ``DK != 0``)
  recovers the LQR loop ``K (zI - A)^-1 B`` exactly when ``C B`` has full column rank and the
  plant is minimum phase (Maciejowski, 'Asymptotic recovery for discrete-time systems', IEEE TAC
  30(6), 1985): the limit gain ``M`` satisfies ``(I - M C) B = 0``, so the estimator no longer
  reacts to its own control signal.
* ``form="delayed"`` (the benchmark's predictor form, ``u_t = -K xhat_{t|t-1}``) keeps the term
  ``xhat_{t|t-1} = A xhat_{t-1|t-1} + B u_{t-1}``; in the same limit the return difference
  becomes ``I + L_rec = (I + z^-1 K B)^-1 (I + K (zI - A)^-1 B)``, i.e. the recovered input
  sensitivity is ``S_LQR (I + z^-1 K B)``: recovery is only as good as ``K B`` is small (derived
  in docs/baselines.md and checked numerically in tests/test_ltr.py).

With correlated noises (``S = E[w v'] != 0``) the filter keeps the real cross covariance ``Bw S``:
the innovation ``nu = y - C xhat_{t|t-1}`` also predicts the process noise, ``E[Bw w | nu] = J nu``
with ``J = Bw S (C Pe C' + V)^-1``, which both forms add to the state prediction (so ``q = 0`` is
LQG in either form's class).

Gains come from python-control's ``dare`` (`bench.kernel.riccati`, via `bench.kernel.lqg_solution.lqg_solution` for ``K``).
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError, MethodError
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.riccati import stabilising_dare
from bench.toolkit.method import ModelBasedMethod, Series, Synthesis
from bench.toolkit.parameters import Param

FORMS = ("delayed", "current")


def ltr_gains(problem: Any, q: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(K, M, J, Pe)``: the LQR gain, the current-estimator gain ``M = Pe C'(C Pe C' + V)^-1``, the
    noise-prediction gain ``J = Bw S (C Pe C' + V)^-1`` and the one-step-prediction covariance for the
    fictitious noise of the module docstring (predictor gain ``A M + J``)."""
    if not (np.isfinite(q) and q >= 0):
        raise InvalidDataError("q", f"must be a finite number >= 0, got {q!r}")
    A, B, Bw, C = problem.A, problem.B, problem.Bw, problem.C
    K = lqg_solution(problem).K
    Wx = Bw @ problem.W @ Bw.T
    q2 = q * q * np.linalg.norm(Wx, 2) / np.linalg.norm(B @ B.T, 2)
    Wf = Wx + q2 * (B @ B.T)
    Wf = 0.5 * (Wf + Wf.T)
    try:
        Pe, _ = stabilising_dare(A.T, C.T, Wf, problem.V, Bw @ problem.S)
    except Exception as exc:  # python-control raises several types for DARE failures
        raise MethodError(f"LTR: Kalman filter Riccati equation failed for q={q} ({exc})") from exc
    Pe = np.asarray(Pe)
    innov_inv = np.linalg.inv(C @ Pe @ C.T + problem.V)
    M = Pe @ C.T @ innov_inv
    J = Bw @ problem.S @ innov_inv
    return np.asarray(K), M, J, Pe


class Ltr(ModelBasedMethod):
    """LQG with a Kalman filter for fictitious input noise (input-side loop-transfer recovery)."""

    name: ClassVar[str] = "ltr"
    series: ClassVar[Series] = Series(split_by=("form",))
    summary: ClassVar[str] = "loop-transfer recovery at the plant input (fictitious noise q^2 B B'), delayed or current form"
    parameters: ClassVar[Mapping[str, Param]] = {
        "q": Param(10.0, "fictitious input noise relative to the process noise (0: LQG)",
                   low=0.0),
        "form": Param("delayed", "predictor u = -K xhat(t|t-1), or current estimator",
                      choices=FORMS),
    }
    grid: ClassVar[Mapping[str, Any]] = {"q": (0.0, 1.0, 10.0, 100.0, 1000.0)}
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        form = params["form"]
        K, M, J, _ = ltr_gains(problem, float(params["q"]))
        A, B, C = problem.A, problem.B, problem.C
        if form == "delayed":
            L = A @ M + J
            ctrl = Controller(AK=A - B @ K - L @ C, BK=L, CK=-K, dt=problem.Ts)
        else:
            # xhat_{t|t} = z + M (y - C z), u = -K xhat_{t|t}, z+ = A xhat_{t|t} + B u + J (y - C z)
            # (z = xhat_{t|t-1})
            I_MC = np.eye(A.shape[0]) - M @ C
            ABK = A - B @ K
            ctrl = Controller(AK=ABK @ I_MC - J @ C, BK=ABK @ M + J, CK=-K @ I_MC, DK=-K @ M, dt=problem.Ts)
        # Designed for the shifted measurement y - D u (bench.kernel.lqg_solution); read y itself.
        ctrl = ctrl.reading_measurement_with_feedthrough(problem.D)
        return Synthesis(controller=ctrl, iterations=1, converged=None, solver_status="closed-form",
                         info={"form": form})


ENTRY = Ltr
