"""The example plugin (examples/plugin) installed into a temp dir: listed, run, reported (its model-based
and its model-free method); a broken plugin is listed as broken and does not break ``list``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from test_runner import REPO, install_dist

from bench.harness.store import Store

PLUGIN = REPO / "examples" / "plugin"


def _install_example(target: Path) -> Path:
    meta = tomllib.loads((PLUGIN / "pyproject.toml").read_text())["project"]
    return install_dist(target, meta["name"], meta["version"], meta["entry-points"],
                        packages={"lqgbench_example_plugin": PLUGIN / "src" / "lqgbench_example_plugin"})


def _bench_many(site: Path, *argvs: list[str], cwd: Path) -> list[tuple[int, str, str]]:
    """Several CLI calls in ONE fresh interpreter (saves the import time of one process per call)."""
    script = f"""
import contextlib, io, json, sys
from bench.cli import main
results = []
for argv in {[list(a) for a in argvs]!r}:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    results.append((rc, out.getvalue(), err.getvalue()))
sys.stdout.write(json.dumps(results))
"""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    proc = subprocess.run([sys.executable, "-c", script], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stderr
    return [tuple(r) for r in json.loads(proc.stdout)]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    return _install_example(tmp_path_factory.mktemp("site"))


def test_example_plugin_lists_runs_and_reports(site, tmp_path):
    db, out = str(tmp_path / "db.sqlite"), tmp_path / "results.md"
    listing, run, rep = _bench_many(
        site, ["list"],
        ["run", "--db", db, "--problems", "first-order,doyle", "--methods", "lqr-observer,lqg", "--jobs", "1"],
        ["report", "--db", db, "--out", str(out)], cwd=tmp_path)
    assert listing[0] == 0, listing[2]
    assert "lqr-observer" in listing[1] and "speed in [0.25, 0.5, 0.75]" in listing[1]
    assert "first-order" in listing[1] and "1/1/1" in listing[1]
    assert "plugin lqgbench_example_plugin:LqrObserver (lqgbench-example-plugin)" in listing[1]

    assert run[0] == 0, run[2]
    assert "== first-order" in run[1] and "lqr-observer[speed=0.75]" in run[1]
    with Store(db) as store:
        rows = store.rows()
    assert len(rows) == 2 * (3 + 1)  # two problems x (three observer speeds + lqg)
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    for r in rows:
        # no stabilising controller beats the optimal LQG cost; LQG itself attains it
        assert r["cost_ratio"] >= 1 - 1e-9
        if r["method"] == "lqg":
            assert abs(r["cost_ratio"] - 1) < 1e-9
    assert {r["params"]["speed"] for r in rows if r["method"] == "lqr-observer"} == {0.25, 0.5, 0.75}

    assert rep[0] == 0, rep[2]
    text = out.read_text()
    assert "### first-order — First-order unstable plant (example plugin)" in text
    assert "| lqr-observer[speed=0.25] † |" in text and "| lqr-observer[speed=0.5] † |" in text  # default labelled
    assert "†: a plugin method" in text


def test_example_model_free_method_runs_from_the_environment_only(site, tmp_path):
    """`random-search` sees only the Environment (the harness hands a model-free method nothing else):
    with the exact cost oracle it recovers the optimal LQG cost of the first-order plant, whose optimal
    controller has the searched order 1; with the rollout oracle it still returns a scored controller."""
    db = str(tmp_path / "db.sqlite")
    listing, run, rollout = _bench_many(
        site, ["list"],
        ["run", "--db", db, "--problems", "first-order", "--methods", "random-search", "--seeds", "0-1",
         "--jobs", "1", "--quiet"],
        ["run", "--db", db, "--problems", "first-order", "--methods", "random-search", "--seeds", "0",
         "--param", "oracle=rollout", "--param", "draws=50", "--param", "steps=20", "--jobs", "1", "--quiet"],
        cwd=tmp_path)
    assert listing[0] == 0 and "random-search" in listing[1] and "model-free" in listing[1]
    assert "oracle='cost'  cost|rollout" in listing[1]
    assert run[0] == 0, run[2]
    assert rollout[0] == 0, rollout[2]
    with Store(db) as store:
        rows = store.rows(method="random-search")
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    assert {r["access"] for r in rows} == {"model-free"}
    exact = [r for r in rows if r["params"]["oracle"] == "cost"]
    assert len(exact) == 2
    for r in rows:
        assert r["cost_ratio"] >= 1 - 1e-9  # no stabilising controller beats the optimal LQG cost
        assert r["evaluations"] > 0 and r["solver_status"].startswith("budget: ")
        # it ran isolated: the harness counted what it asked for, and agrees with the method's own count
        assert r["oracle_evaluations"] == r["evaluations"] and r["origin"] == "plugin"
    # measured: 1 + 4.5e-11 (seed 0); a 1% margin leaves room for other platforms' rounding of the search
    assert all(r["cost_ratio"] < 1.01 for r in exact)
    (sampled,) = [r for r in rows if r["params"]["oracle"] == "rollout"]
    assert sampled["solver_status"] == "budget: 50 draws, 20 random-search steps (rollout oracle)"


def test_example_model_free_method_gives_the_same_rows_isolated_and_in_process(site, tmp_path):
    """The plugin's `random-search` (both oracles) run in its isolated process and in the harness's own
    give the same controller, cost and counts for the same seed."""
    script = """
import json, sys
from bench.harness import runner, suites
cells = runner.plan(suites.get("quick").entries, problems=["first-order"], methods=["random-search"], seeds=[1],
                    params={"oracle": ["cost", "rollout"], "draws": ["40"], "steps": ["10"]})
out = []
for cell in cells:
    a, b = runner.run_cell(cell), runner.run_cell(cell, isolate=False)
    keys = ("status", "controller", "cost", "oracle_evaluations", "oracle_rollouts", "oracle_steps", "evaluations")
    out.append([cell.params["oracle"], a["status"], [a[k] == b[k] for k in keys], a["oracle_evaluations"],
                a["evaluations"]])
sys.stdout.write(json.dumps(out))
"""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    proc = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    assert sorted(r[0] for r in results) == ["cost", "rollout"]
    for oracle, status, same, counted, claimed in results:
        assert status == "ok" and all(same), (oracle, same)
        assert counted == claimed > 0


def test_broken_plugin_is_listed_not_fatal(site, tmp_path):
    broken = install_dist(tmp_path / "broken", "lqgbench-broken-plugin", "0.1",
                          {"lqgbench.methods": {"exploding": "lqgbench_broken_plugin:Method"},
                           "lqgbench.problems": {"bad-problem": "lqgbench_broken_plugin:problem"}},
                          modules={"lqgbench_broken_plugin": "raise ImportError('missing dependency xyz')\n"})
    env_site = Path(os.pathsep.join([str(broken), str(site)]))
    listing, run = _bench_many(env_site, ["list"], ["run", "--db", str(tmp_path / "d.sqlite"), "--methods",
                                                   "exploding"], cwd=tmp_path)
    assert listing[0] == 0, listing[2]
    assert "BROKEN method exploding" in listing[1] and "missing dependency xyz" in listing[1]
    assert "BROKEN problem bad-problem" in listing[1]
    assert "lqr-observer" in listing[1] and "doyle" in listing[1]  # the rest still works
    assert run[0] == 2 and "method 'exploding' is broken" in run[2]


@pytest.mark.slow
def test_real_pip_install_of_the_example(tmp_path):
    """What the fast test emulates, done by pip (needs PyPI for the isolated build backend)."""
    target = tmp_path / "pip-site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(target), str(PLUGIN)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    ((rc, out, err),) = _bench_many(target, ["list"], cwd=tmp_path)
    assert rc == 0 and "lqr-observer" in out and "first-order" in out, err
