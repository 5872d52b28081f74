"""The external Gymnasium agent example and the simulation-based (estimated) margins."""

from __future__ import annotations

import importlib.util
import math
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import problems
from bench import Controller, score
from bench.harness.store import Store
from bench.kernel.errors import InvalidDataError
from bench.kernel.lqg_solution import lqg_solution
from bench.report.tables import show
from bench.toolkit.estimated_margins import LinearBatchPolicy, estimate_margins

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "external_agent.py"


def _load():
    spec = importlib.util.spec_from_file_location("external_agent", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_example_trains_scores_and_stores_its_agent(capsys, tmp_path):
    db = tmp_path / "db.sqlite"
    out = _load().main(["--iterations", "3", "--directions", "2", "--mc-episodes", "4", "--db", str(db)])
    text = capsys.readouterr().out
    assert "EXACT (bench.score)" in text and "ESTIMATED by simulation" in text
    assert out["exact"]["stable"] and out["exact"]["estimated"] is False
    assert out["estimated"]["estimated"] is True and out["estimated"]["cost"] > 0
    with Store(db) as store:
        rows = {r["method"]: r for r in store.rows()}
    assert set(rows) == {"ars-agent-linear", "ars-agent"}
    assert rows["ars-agent"]["info"]["spaces"] == "normalised"
    # `show` lists both, the estimated one marked as such
    listing = show(list(rows.values()), width=None)  # unwrapped: one line per method id
    lines = {ln.split()[0]: ln for ln in listing.splitlines() if ln.startswith("ars-agent")}
    assert set(lines) == {"ars-agent-linear[iterations=3,order=2]", "ars-agent[iterations=3,order=2,umax=0.1]"}
    assert "≈" in lines["ars-agent[iterations=3,order=2,umax=0.1]"]
    assert "≈" not in lines["ars-agent-linear[iterations=3,order=2]"]
    # the linear agent trained on the normalised spaces is the Controller with the scales put back:
    # same episode return as the agent's own loop on the raw environment (no clipping is active)
    agent = _load()
    p = problems.get("flexible")
    theta = np.array(out["theta"])
    env = gym.make("lqgbench/flexible-v1", max_episode_steps=200)
    ret = agent.RecurrentAgent(2, math.inf).episode_return(env, theta, seed=5)
    K = Controller.from_dict(rows["ars-agent-linear"]["controller"])
    raw = gym.make("lqgbench/flexible-v1", max_episode_steps=200, observations="raw", actions="raw")
    y, _ = raw.reset(seed=5)
    z, total = np.zeros(K.order), 0.0
    for _ in range(200):
        u = K.CK @ z
        z = K.AK @ z + K.BK @ y
        y, r, *_ = raw.step(u)
        total += r
    assert total == pytest.approx(ret, rel=1e-9)
    assert K.dt == p.Ts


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
