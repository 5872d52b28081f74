"""rl-search: reaches near-LQG on Doyle, never returns an unstable loop, stays model-free."""

import ast
import pathlib

import numpy as np
import pytest

import bench
import methods
import problems
from bench.harness.runner import resolve
from bench.kernel.errors import InvalidDataError, MethodError
from bench.kernel.support import support_scores
from bench.toolkit.environment import make_environment
from bench.toolkit.oracle import OracleResult
from bench.toolkit.policies import make
from methods.rl_search import _lobatto

METHOD = methods.get("rl-search")


def _run(name, seed=0, **over):
    p = problems.get(name)
    env = make_environment(p)
    syn = METHOD.synthesize(env, resolve(METHOD, name, over), seed)
    return p, env, syn, bench.score(p, syn.controller)


def test_quick_budget_doyle_b0_close_to_lqg():
    # The quick default (n_init=10000, n_steps=100) must reach within 15% of J_LQG in the
    # median seed (measured ratios are in docs/rl-search.md).
    ratios = [_run("doyle", seed=s)[3].cost_ratio for s in (0, 2, 3)]
    assert np.median(ratios) < 1.15
    assert all(r >= 1.0 - 1e-9 for r in ratios)  # nothing beats the optimal LQG cost


def test_synthesis_reports_facts_and_counts_evaluations():
    p, env, syn, sc = _run("doyle", seed=1, n_init=500, n_steps=20)
    assert sc.stable and sc.m_d < 1.05
    assert syn.info["stabilising_inits"] > 0 and len(syn.info["theta"]) == 4
    assert syn.evaluations == env.evaluations > 500
    np.testing.assert_allclose(syn.controller.AK[:, 1], syn.info["theta"][:2])


def test_same_seed_same_result():
    a = _run("doyle", seed=4, n_init=400, n_steps=10, b=0.2)[2]
    b = _run("doyle", seed=4, n_init=400, n_steps=10, b=0.2)[2]
    assert a.info["theta"] == b.info["theta"]


def test_input_perturbation_trades_cost_for_disk_margin_on_doyle():
    # Seed Section III-C: training with larger b gives larger m_d and larger cost. Reduced budget;
    # at b = 0.3 about 0.4% of the box's policies are robustly stable, so 3000 draws give ~10 chains.
    scores = [_run("doyle", seed=0, n_init=3000, n_steps=50, b=b)[3] for b in (0.0, 0.1, 0.3)]
    m_d = [s.m_d for s in scores]
    cost = [s.cost for s in scores]
    assert m_d[0] < 1.05 and m_d[0] < m_d[1] < m_d[2]
    assert cost[0] < cost[1] < cost[2]
    # Trained against gains up to 1 + b, the loop tolerates (most of) them: the upper gain margin
    # reaches well past 1 + b/2.
    assert scores[2].gain_margin_high > 1.15


@pytest.mark.parametrize("pert", ["episode", "quadrature", "disk", "step"])
def test_every_perturbation_mode_returns_a_nominally_stable_controller(pert):
    _, _, syn, sc = _run("flexible", seed=0, n_init=200, n_steps=10, b=0.3, n_pert=3, perturbation=pert)
    assert sc.stable


def test_no_stabilising_sample_is_a_method_error():
    with pytest.raises(MethodError, match="stabilises"):
        _run("doyle", n_init=50, box_low=(0.5, 0.5, 0, 0), box_high=(1, 1, 1, 1))


@pytest.mark.parametrize("over, field", [({"b": (0.1, 0.2)}, "b"), ({"b": 1.5}, "b"),
                                          ({"box_low": (0, 0)}, "box_low"), ({"step_rule": "x"}, "step_rule"),
                                          ({"perturbation": "x"}, "perturbation"), ({"n_init": 0}, "n_init"),
                                          ({"scale": "x"}, "scale")])
def test_bad_parameters_name_the_field(over, field):
    with pytest.raises(InvalidDataError, match=field):
        _run("doyle", **{"n_init": 10, "n_steps": 1, **over})


def test_cli_coercion_of_b():
    assert METHOD.coerce("b", "0.2") == 0.2
    assert METHOD.coerce("b", "0.1;0.2") == (0.1, 0.2)
    assert METHOD.coerce("n_init", "300") == 300


def test_method_is_model_free():
    src = pathlib.Path(methods.__file__).with_name("rl_search.py").read_text()
    imported = {n.names[0].name.split(".")[0] for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Import)}
    imported |= {n.module.split(".")[0] for n in ast.walk(ast.parse(src)) if isinstance(n, ast.ImportFrom)}
    assert "problems" not in imported
    assert METHOD.access == "model-free"


def test_environment_exposes_no_plant_matrices():
    p = problems.get("doyle")
    env = make_environment(p)

    res = env.policy_cost(make("companion", 2), np.array([p.reference["theta_lqg"]]))
    assert isinstance(res, OracleResult)
    values = [getattr(env, a) for a in dir(env) if not a.startswith("__") and not callable(getattr(env, a))]
    values += [res.cost, res.gradient, res.stable, env.spec.name, env.spec.n_inputs, env.spec.dt, env.spec.n_states]
    for v in values:
        arr = np.asarray(v, dtype=object).ravel()
        for M in (p.A, p.B, p.C):
            assert not any(isinstance(x, np.ndarray) and x.shape == M.shape and np.allclose(x, M) for x in arr)
            if np.asarray(v).dtype.kind == "f" and np.asarray(v).size == M.size:
                assert not np.allclose(np.asarray(v).ravel(), M.ravel())
    assert "policy_cost" in dir(env) and not hasattr(env, "problem")


def _starts_objective(p, env, over, seed):
    """The support-mode objective of every starting draw, rebuilt as the method draws them (its rng's
    first call: uniform in the problem's box) and screened for nominal stability."""
    params = resolve(METHOD, p.name, over)
    par = make(params["parametrisation"], params["order"], p.n_inputs, p.n_outputs)
    low, high = np.array(params["box_low"]), np.array(params["box_high"])
    theta = np.random.default_rng(seed).uniform(low, high, size=(params["n_init"], par.n_theta))
    x, w = _lobatto(params["n_pert"])
    gains = 1.0 + params["b"] * x
    J = np.array([sum(wk / 2 * env.cost(par.controller(t, p.Ts), np.array([g])) for g, wk in zip(gains, w))
                  for t in theta])
    return J


@pytest.mark.parametrize("n_steps,step_rule,step", [(0, "backtracking", 1e-6), (3, "fixed", 1e-1)])
def test_the_result_is_never_worse_than_the_best_starting_draw(n_steps, step_rule, step):
    # n_steps = 0 is pure random search; a fixed step of 1e-1 throws every Doyle chain far off.
    over = dict(b=0.2, perturbation="support", n_init=300, n_steps=n_steps, step_rule=step_rule, step=step)
    p, env, syn, sc = _run("doyle", seed=4, **over)
    best_start = np.min(_starts_objective(p, make_environment(p), over, seed=4))
    assert np.isfinite(best_start)
    assert syn.info["objective"] <= best_start * (1 + 1e-9)
    assert 0 <= syn.info["chains_finite_at_end"] <= syn.info["chains_started"]


def test_support_mode_is_stable_over_the_whole_support():
    p, env, syn, sc = _run("flexible", seed=0, b=0.4, perturbation="support", n_init=2000, n_steps=200)
    s = support_scores(p, syn.controller, 0.4)
    assert s.stable is True
    # The training objective (10-point Gauss-Lobatto) is the exact expectation to 1e-3 relative.
    assert syn.info["objective"] == pytest.approx(s.cost_expected, rel=1e-3)
    assert syn.info["dense_support_checked"] > 0 and syn.info["polish_calls"] > 0


def test_seed_rule_is_algorithm_1_as_printed():
    # step_rule=seed: a fixed step on the plain gradient (scale has no effect), no step undone after a
    # fresh draw destabilises a chain, and only the final chains are candidates.
    over = dict(b=0.2, n_init=1000, n_steps=20, step=1e-10)
    seed_box = _run("doyle", seed=3, step_rule="seed", scale="box", **over)[2]
    seed_plain = _run("doyle", seed=3, step_rule="seed", scale="none", **over)[2]
    assert seed_box.info["theta"] == seed_plain.info["theta"]
    assert seed_box.info["reverted_steps"] == 0 and not seed_box.info["best_is_start"]
    fixed = _run("doyle", seed=3, step_rule="fixed", scale="none", **over)[2]
    assert fixed.info["reverted_steps"] > 0  # the same search under "fixed" does undo steps
