"""LTR: loop-transfer recovery at the plant input (Doyle & Stein 1979, 1981), delayed or current form.

The LQR gain ``F`` is kept; the Kalman filter is designed for the fictitious process noise
``Bw W Bw' + q_eff^2 B B'`` with ``q_eff^2 = q^2 ||Bw W Bw'|| / ||B B'||`` (spectral norms), so
``q`` is problem-independent: ``q = 1`` adds fictitious input noise of the same size as the real
process noise, ``q = 0`` is LQG. As ``q -> inf``:

* ``form="current"`` (current estimator, ``u_t = -F xhat_{t|t}``, controller with ``DK != 0``)
  recovers the LQR loop ``F (zI - A)^-1 B`` exactly when ``C B`` has full column rank and the
  plant is minimum phase (Maciejowski, 'Asymptotic recovery for discrete-time systems', IEEE TAC
  30(6), 1985): the limit filter gain ``H_f`` satisfies ``(I - H_f C) B = 0``, so the estimator no
  longer reacts to its own control signal.
* ``form="delayed"`` (the benchmark's predictor form, ``u_t = -F xhat_{t|t-1}``) keeps the term
  ``xhat_{t|t-1} = A xhat_{t-1|t-1} + B u_{t-1}``; in the same limit the return difference
  becomes ``I + L_rec = (I + z^-1 F B)^-1 (I + F (zI - A)^-1 B)``, i.e. the recovered input
  sensitivity is ``S_LQR (I + z^-1 F B)``: recovery is only as good as ``F B`` is small (derived
  in docs/baselines.md and checked numerically in tests/test_ltr.py).

With correlated noises (``S = E[w v'] != 0``) the filter keeps the real cross covariance ``Bw S``:
the innovation ``nu = y - C xhat_{t|t-1}`` also predicts the process noise, ``E[Bw w | nu] = H_w nu``
with ``H_w = Bw S (C Pe C' + V)^-1``, which both forms add to the state prediction (so ``q = 0`` is
LQG in either form's class). The predictor gain is ``H = A H_f + H_w``.
Gains as in docs/conventions.md: ``F`` LQR, ``H`` Kalman predictor, ``H_f`` filter (current estimator).

Gains come from python-control's ``dare`` (`bench.kernel.riccati`, via `bench.kernel.lqg_solution.lqg_solution` for ``F``).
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
    """``(F, H_f, H_w, Pe)``: the LQR gain, the filter (current-estimator) gain
    ``H_f = Pe C'(C Pe C' + V)^-1``, the noise-prediction gain ``H_w = Bw S (C Pe C' + V)^-1`` and the
    one-step-prediction covariance for the fictitious noise of the module docstring (predictor gain
    ``H = A H_f + H_w``)."""
    if not (np.isfinite(q) and q >= 0):
        raise InvalidDataError("q", f"must be a finite number >= 0, got {q!r}")
    A, B, Bw, C = problem.A, problem.B, problem.Bw, problem.C
    F = lqg_solution(problem).F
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
    H_f = Pe @ C.T @ innov_inv
    H_w = Bw @ problem.S @ innov_inv
    return np.asarray(F), H_f, H_w, Pe


class Ltr(ModelBasedMethod):
    """LQG with a Kalman filter for fictitious input noise (input-side loop-transfer recovery)."""

    name: ClassVar[str] = "ltr"
    series: ClassVar[Series] = Series(split_by=("form",))
    summary: ClassVar[str] = "loop-transfer recovery at the plant input (fictitious noise q^2 B B'), delayed or current form"
    parameters: ClassVar[Mapping[str, Param]] = {
        "q": Param(10.0, "fictitious input noise relative to the process noise (0: LQG)",
                   low=0.0),
        "form": Param("delayed", "predictor u = -F xh(t|t-1), or current: u = -F xh(t|t)",
                      choices=FORMS),
    }
    grid: ClassVar[Mapping[str, Any]] = {"q": (0.0, 1.0, 10.0, 100.0, 1000.0)}
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        params = self.validate(params)  # kinds and ranges of the declarations above
        form = params["form"]
        F, H_f, H_w, _ = ltr_gains(problem, float(params["q"]))
        A, B, C = problem.A, problem.B, problem.C
        if form == "delayed":
            H = A @ H_f + H_w
            ctrl = Controller(AK=A - B @ F - H @ C, BK=H, CK=-F, dt=problem.Ts)
        else:
            # xhat_{t|t} = z + H_f (y - C z), u = -F xhat_{t|t}, z+ = A xhat_{t|t} + B u + H_w (y - C z)
            # (z = xhat_{t|t-1})
            I_HC = np.eye(A.shape[0]) - H_f @ C
            ABF = A - B @ F
            ctrl = Controller(AK=ABF @ I_HC - H_w @ C, BK=ABF @ H_f + H_w, CK=-F @ I_HC, DK=-F @ H_f,
                              dt=problem.Ts)
        # Designed for the shifted measurement y - D u (bench.kernel.lqg_solution); read y itself.
        ctrl = ctrl.reading_measurement_with_feedthrough(problem.D)
        return Synthesis(controller=ctrl, iterations=1, converged=None, solver_status="closed-form",
                         info={"form": form})


ENTRY = Ltr
