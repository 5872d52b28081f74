"""The two routes of `bench.hinf_synthesis`, per plant, in one run: wall time and certified closed-loop norm.

Plants: ``hinf-lmi``'s weighted plant (`bench.toolkit.generalized_plant.tradeoff_plant`, weight 1, delayed
form) of the built-in problems and of COMPleib plants, and COMPleib's own H-infinity plants sampled at the
posed problems' Ts (`problems.compleib.hinf_plant`, current form). For each: the Riccati route (bilinear map,
slycot ``sb10fd`` bisection) and the LMI route (three SDPs, Clarabel), each with its certificate, the ratio of
their times and of their certified norms. The LMI route is not attempted where its SDP would not fit
(`bench.toolkit.lmi.MAX_SDP_BYTES`) or above ``--lmi-order``; a route that fails prints its verdict.
Prints a markdown table.

Run: ``python benchmarks/hinf_routes.py [--problems doyle,AC4] [--hinf-plants AC4,HE1] [--lmi-order 20]``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import problems
from bench.kernel.errors import MethodError
from bench.kernel.lqg_solution import lqg_solution
from bench.toolkit.generalized_plant import GeneralizedPlant, tradeoff_plant
from bench.toolkit.hinf import hinf_synthesis
from problems.compleib import hinf_plant

DEFAULT_PROBLEMS = ("doyle", "flexible", "two-mass-spring", "boeing747-lateral", "distillation",
                    "spinning-satellite", "AC1", "AC4", "AC7", "DIS1", "HE1", "UMV", "BDT1", "CM1", "HE6")
DEFAULT_HINF_PLANTS = ("AC4", "HE1", "AC7", "NN2", "DIS1", "PSM", "JE2", "BDT2", "CM3")


def _route(P: GeneralizedPlant, form: str, solver: str) -> tuple[float, str]:
    """``(seconds, certified norm or the verdict and reason)`` of one route."""
    t0 = time.perf_counter()
    try:
        res = hinf_synthesis(P, form, solver=solver)
        text = f"{res.verified_norm:.6g}"
    except MethodError as exc:
        text = f"{exc.verdict}: {str(exc).splitlines()[0][:60]}"
    return time.perf_counter() - t0, text


def _row(label: str, P: GeneralizedPlant, form: str, lmi_order: int) -> str:
    n = P.A.shape[0]
    t_ric, g_ric = _route(P, form, "riccati")
    if n <= lmi_order:
        t_lmi, g_lmi = _route(P, form, "lmi")
    else:
        t_lmi, g_lmi = float("nan"), f"not run (order > {lmi_order})"
    try:
        norm_ratio = f"{float(g_lmi) / float(g_ric):.5f}"
        time_ratio = f"{t_lmi / t_ric:.1f}x"
    except ValueError:
        norm_ratio, time_ratio = "—", "—"
    return f"| {label} | {n} | {t_ric:.2f} | {g_ric} | {t_lmi:.2f} | {g_lmi} | {time_ratio} | {norm_ratio} |"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", default=",".join(DEFAULT_PROBLEMS))
    parser.add_argument("--hinf-plants", default=",".join(DEFAULT_HINF_PLANTS))
    parser.add_argument("--lmi-order", type=int, default=20, help="largest plant order the LMI route is run at")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    print("| plant | n | Riccati (s) | Riccati norm | LMI (s) | LMI norm | LMI / Riccati time | LMI / Riccati norm |")
    print("|---|---|---|---|---|---|---|---|")
    for name in filter(None, args.problems.split(",")):
        p = problems.get(name)
        P = tradeoff_plant(p, 1.0, lqg_solution(p).cost)
        print(_row(f"{name}, hinf-lmi weight 1, delayed", P, "delayed", args.lmi_order), flush=True)
    for name in filter(None, args.hinf_plants.split(",")):
        print(_row(f"{name}, COMPleib H-infinity plant, current", hinf_plant(name), "current", args.lmi_order),
              flush=True)


if __name__ == "__main__":
    main()
