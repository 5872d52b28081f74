"""The external Gymnasium agent example and the simulation-based (estimated) margins."""

from __future__ import annotations

import importlib.util
import math
from dataclasses import replace
from pathlib import Path

import pytest

import problems
from bench import score
from bench.kernel.errors import InvalidDataError
from bench.kernel.lqg_solution import lqg_solution
from bench.toolkit.estimated_margins import LinearBatchPolicy, estimate_margins

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "external_agent.py"


def _load():
    spec = importlib.util.spec_from_file_location("external_agent", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_example_runs_with_a_tiny_budget(capsys):
    out = _load().main(["--iterations", "3", "--directions", "2", "--mc-episodes", "4"])
    text = capsys.readouterr().out
    assert "EXACT (bench.score)" in text
    assert out["exact"]["stable"]
    assert "ESTIMATED by simulation" in text and out["estimated"]["estimated"] is True
    assert out["estimated"]["cost"] > 0


def test_estimates_agree_with_exact_margins_for_a_linear_policy():
    """Doyle with an LTR-redesigned LQG (exact GM [0.683, 2.137], PM 24.9 deg at 2.57 rad/s)."""
    p = problems.get("doyle")
    K = lqg_solution(replace(p, name="doyle-ltr", Q=p.C.T @ p.C, Bw=p.B, W=[[1e4]])).controller
    exact = score(p, K)
    est = estimate_margins(p, LinearBatchPolicy(K), episodes=16, steps=2000, burn_in=500, tol=0.02, max_delay=20)
    # bisection tolerance 2% plus the finite-horizon divergence test: 3% agreement
    assert est.gain_margin_low == pytest.approx(exact.gain_margin_low, rel=0.03)
    assert est.gain_margin_high == pytest.approx(exact.gain_margin_high, rel=0.03)
    # a pure delay of d samples costs d*Ts*w of phase at crossover: the delay margin is floor(PM/(w Ts))
    assert est.delay_margin_steps == math.floor(math.radians(exact.phase_margin_deg) / (exact.phase_margin_freq * p.Ts))
    assert abs(est.cost - exact.cost) <= 2 * est.cost_halfwidth  # ~99.5% level for a 95% half-width


def test_diverging_policy_is_rejected():
    p = problems.get("doyle")
    zero = LinearBatchPolicy(replace(lqg_solution(p).controller))
    zero.K = type(zero.K)(AK=[[0.0]], BK=[[0.0]], CK=[[0.0]], dt=p.Ts)  # open loop: unstable plant
    with pytest.raises(InvalidDataError) as err:
        estimate_margins(p, zero, episodes=4, steps=400, burn_in=100)
    assert err.value.field == "policy"
