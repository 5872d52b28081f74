"""Runner: seeds/params parsing, grid expansion, cell ids, and failure handling in both executors.

Misbehaving methods (raising, unstable, hanging, returning junk) live in a throw-away plugin
package written to a temp dir with a ``.dist-info`` carrying entry points, so that worker
processes (spawned, so monkeypatching would not reach them) discover them the same way a
user's plugin is discovered. `make_test_plugin` and `install_dist` are reused by the other
harness test files.
"""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import pytest

import methods
import problems
from bench.harness import runner, suites
from bench.harness.executors import LocalExecutor, SerialExecutor, make_executor
from bench.harness.store import Store
from bench.harness.suites import Suite, SuiteEntry
from bench.kernel.errors import InvalidDataError, UnknownNameError

REPO = Path(__file__).resolve().parent.parent

TEST_METHODS = '''
"""Deliberately misbehaving methods for lqgbench's harness tests."""
import time
from typing import Any, ClassVar, Mapping

import numpy as np

from bench import Controller
from bench.kernel.lqg_solution import lqg_solution
from bench.toolkit.method import ModelBasedMethod, ModelFreeMethod, Synthesis


class Boom(ModelBasedMethod):
    name: ClassVar[str] = "t-boom"
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem, params, seed):
        raise ValueError("boom from t-boom")


class Unstable(ModelBasedMethod):
    """u = 0: Doyle's plant is open-loop unstable."""
    name: ClassVar[str] = "t-unstable"
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem, params, seed):
        m, p = problem.n_inputs, problem.n_outputs
        return Synthesis(Controller(AK=np.zeros((0, 0)), BK=np.zeros((0, p)), CK=np.zeros((m, 0)),
                                    DK=np.zeros((m, p)), dt=problem.Ts), iterations=0)


class Hang(ModelBasedMethod):
    name: ClassVar[str] = "t-hang"
    parameters: ClassVar[Mapping[str, Any]] = {"sleep": 600.0}
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem, params, seed):
        time.sleep(params["sleep"])
        return Synthesis(lqg_solution(problem).controller)


class NotAController(ModelBasedMethod):
    name: ClassVar[str] = "t-junk"
    stochastic: ClassVar[bool] = False

    def synthesize(self, problem, params, seed):
        return "hello"


class Slow(ModelBasedMethod):
    """LQG after a delay; stochastic, so each seed is a cell."""
    name: ClassVar[str] = "t-slow"
    parameters: ClassVar[Mapping[str, Any]] = {"delay": 0.3}

    def synthesize(self, problem, params, seed):
        time.sleep(params["delay"])
        return Synthesis(lqg_solution(problem).controller, iterations=seed, converged=True,
                         info={"seed": seed, "array": np.arange(3)})


class Grid(ModelBasedMethod):
    name: ClassVar[str] = "t-grid"
    parameters: ClassVar[Mapping[str, Any]] = {"a": 1.0, "k": 2, "flag": False, "label": "x"}
    grid: ClassVar[Mapping[str, Any]] = {"a": [1.0, 2.0], "k": [1, 2]}

    def synthesize(self, problem, params, seed):
        return Synthesis(lqg_solution(problem).controller)


class Warns(ModelBasedMethod):
    """LQG, after warning as scipy's pole placement does (three times) and once more otherwise."""
    name: ClassVar[str] = "t-warn"
    stochastic: ClassVar[bool] = False
    def synthesize(self, problem, params, seed):
        import warnings
        for _ in range(3):
            warnings.warn("Convergence was not reached after maxiter iterations.", UserWarning)
        warnings.warn("something odd", RuntimeWarning)
        return Synthesis(lqg_solution(problem).controller, solver_status="done")


class WarnsModelFree(ModelFreeMethod):
    """Warns in its isolated process, then returns u = 0 (unstable on Doyle's plant)."""
    name: ClassVar[str] = "t-warn-free"
    stochastic: ClassVar[bool] = False
    def synthesize(self, env, params, seed):
        import warnings
        warnings.warn("from the agent", UserWarning)
        m, p = env.spec.n_inputs, env.spec.n_outputs
        return Synthesis(Controller(AK=np.zeros((0, 0)), BK=np.zeros((0, p)), CK=np.zeros((m, 0)),
                                    DK=np.zeros((m, p)), dt=env.spec.dt), solver_status="zero")


class NeedsTwoInputs(ModelFreeMethod):
    name: ClassVar[str] = "t-mimo-only"
    stochastic: ClassVar[bool] = False

    def supports(self, spec):
        return None if spec.n_inputs >= 2 else f"needs >= 2 inputs, {spec.name} has {spec.n_inputs}"

    def synthesize(self, env, params, seed):
        raise AssertionError("must not run")
'''

TEST_ENTRY_POINTS = {
    "lqgbench.methods": {
        "t-boom": "lqgbench_harness_testplugin:Boom",
        "t-unstable": "lqgbench_harness_testplugin:Unstable",
        "t-hang": "lqgbench_harness_testplugin:Hang",
        "t-junk": "lqgbench_harness_testplugin:NotAController",
        "t-slow": "lqgbench_harness_testplugin:Slow",
        "t-grid": "lqgbench_harness_testplugin:Grid",
        "t-mimo-only": "lqgbench_harness_testplugin:NeedsTwoInputs",
        "t-warn": "lqgbench_harness_testplugin:Warns",
        "t-warn-free": "lqgbench_harness_testplugin:WarnsModelFree",
    },
}


def install_dist(target: Path, dist: str, version: str, entry_points: dict[str, dict[str, str]],
                 modules: dict[str, str] | None = None, packages: dict[str, Path] | None = None) -> Path:
    """Lay out an installed distribution in ``target`` (what ``pip install --target`` produces):
    the code plus ``NAME-VERSION.dist-info/{METADATA,entry_points.txt,top_level.txt,RECORD}``.

    pip cannot do it here without network access: ``--no-build-isolation`` with setuptools < 70
    needs the ``wheel`` package, which this environment lacks.
    """
    import shutil

    target.mkdir(parents=True, exist_ok=True)
    top = []
    for name, code in (modules or {}).items():
        pkg = target / name
        pkg.mkdir(exist_ok=True)
        (pkg / "__init__.py").write_text(textwrap.dedent(code))
        top.append(name)
    for name, src in (packages or {}).items():
        shutil.copytree(src, target / name, dirs_exist_ok=True, ignore=shutil.ignore_patterns("__pycache__"))
        top.append(name)
    info = target / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    lines = []
    for group, eps in entry_points.items():
        lines.append(f"[{group}]")
        lines += [f"{k} = {v}" for k, v in eps.items()]
        lines.append("")
    (info / "entry_points.txt").write_text("\n".join(lines))
    (info / "top_level.txt").write_text("\n".join(top) + "\n")
    (info / "RECORD").write_text("")
    return target


def make_test_plugin(target: Path) -> Path:
    """Install the misbehaving test methods into ``target`` (a directory to put on sys.path)."""
    return install_dist(target, "lqgbench-harness-testplugin", "0.0", TEST_ENTRY_POINTS,
                        modules={"lqgbench_harness_testplugin": TEST_METHODS})


def reset_registries() -> None:
    methods.registry().reset()
    problems.registry().reset()


@pytest.fixture
def harness_plugin(tmp_path: Path):
    """The test methods, discoverable in this process and in spawned workers; removed afterwards
    so that other test files iterating over every method never see them."""
    site = make_test_plugin(tmp_path / "site")
    sys.path.insert(0, str(site))
    reset_registries()
    try:
        yield site
    finally:
        sys.path.remove(str(site))
        sys.modules.pop("lqgbench_harness_testplugin", None)
        reset_registries()


# --------------------------------------------------------------------------- parsing
def test_parse_seeds_ranges_lists_and_errors():
    assert runner.parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert runner.parse_seeds("0,2,5") == [0, 2, 5]
    assert runner.parse_seeds("3, 0-1, 3") == [3, 0, 1]
    for bad in ("4-2", "-1", "a", "", "1-", "1.5"):
        with pytest.raises(InvalidDataError, match="--seeds"):
            runner.parse_seeds(bad)


def test_parse_param():
    assert runner.parse_param("b=0,0.1") == ("b", ["0", "0.1"])
    for bad in ("b", "=1", "b=", "b=1,,2"):
        with pytest.raises(InvalidDataError, match="--param"):
            runner.parse_param(bad)


# --------------------------------------------------------------------------- planning
def test_grid_expansion_seeds_and_ids(harness_plugin):
    entries = (SuiteEntry(seeds=(0, 1, 2)),)
    cells = runner.plan(entries, problems=["doyle"], methods=["t-grid", "lqg"])
    grid = [c for c in cells if c.method == "t-grid"]
    assert len(grid) == 2 * 2 * 3  # a x k x seeds
    assert {(c.params["a"], c.params["k"]) for c in grid} == {(1.0, 1), (1.0, 2), (2.0, 1), (2.0, 2)}
    assert all(c.params["flag"] is False and c.params["label"] == "x" for c in grid)  # full resolved params
    lqg = [c for c in cells if c.method == "lqg"]
    assert [c.seed for c in lqg] == [0]  # deterministic: first seed only
    assert len({c.id for c in cells}) == len(cells)
    # ids are stable and depend on every part of the cell
    again = runner.plan(entries, problems=["doyle"], methods=["t-grid", "lqg"])
    assert [c.id for c in again] == [c.id for c in cells]
    c = grid[0]
    assert c.id == runner.cell_id("doyle", "t-grid", c.params, c.seed)
    assert c.id != runner.cell_id("doyle", "t-grid", {**c.params, "a": 3.0}, c.seed)
    assert runner.Cell("doyle", "t-grid", {"k": 2, "a": 1.0}, 0).id == runner.Cell("doyle", "t-grid",
                                                                                  {"a": 1.0, "k": 2}, 0).id
    ids = {c.method_id for c in grid}
    # a=1, k=2 are the defaults, but grid parameters label every row, defaults included
    assert ids == {"t-grid[a=1,k=1]", "t-grid[a=1,k=2]", "t-grid[a=2,k=1]", "t-grid[a=2,k=2]"}


def test_param_override_coercion_and_errors(harness_plugin):
    entries = (SuiteEntry(seeds=(0,)),)
    cells = runner.plan(entries, problems=["doyle"], methods=["t-grid", "lqg"], params={"a": ["3", "4"]})
    grid = [c for c in cells if c.method == "t-grid"]
    assert sorted({c.params["a"] for c in grid}) == [3.0, 4.0] and len(grid) == 4  # a replaced, k still swept
    assert all(isinstance(c.params["a"], float) for c in grid)
    flags = runner.plan(entries, problems=["doyle"], methods=["t-grid"], params={"flag": ["yes"], "k": ["5"]})
    assert {(c.params["flag"], c.params["k"]) for c in flags} == {(True, 5)}
    with pytest.raises(InvalidDataError, match="--param k"):
        runner.plan(entries, problems=["doyle"], methods=["t-grid"], params={"k": ["1.5"]})
    with pytest.raises(UnknownNameError, match="nope"):
        runner.plan(entries, problems=["doyle"], methods=["t-grid", "lqg"], params={"nope": ["1"]})
    with pytest.raises(UnknownNameError, match="unknown problem 'no-such'"):
        runner.plan(entries, problems=["no-such"])
    with pytest.raises(UnknownNameError, match="unknown method 'no-such'"):
        runner.plan(entries, methods=["no-such"])


@pytest.mark.parametrize("method", ["structured-frontier", "h2hinf-lmi"])
def test_an_absolute_target_replaces_the_relative_target_grid(method):
    entries = (SuiteEntry(seeds=(0,)),)
    default = runner.plan(entries, problems=["doyle"], methods=[method])
    assert sorted(c.params["m_d_factor"] for c in default) == [1.1, 1.25, 1.5, 2.0]
    absolute = runner.plan(entries, problems=["doyle"], methods=[method], params={"m_d": ["1.2", "1.4"]})
    assert sorted((c.params["m_d"], c.params["m_d_factor"]) for c in absolute) == [(1.2, 1.25), (1.4, 1.25)]
    both = runner.plan(entries, problems=["doyle"], methods=[method],
                       params={"m_d": ["1.2"], "m_d_factor": ["1.1", "2"]})
    assert len(both) == 2  # a grid given explicitly is kept


def test_suite_naming_missing_method_is_a_clear_error():
    suite = Suite("s", "", (SuiteEntry(problems=("doyle",), methods=("not-a-method",)),
                            SuiteEntry(problems=("doyle",), methods=("lqg",))))
    with pytest.raises(UnknownNameError, match="named by suite 's'"):
        runner.plan(suite.entries, suite="s")
    # filtering the missing method out leaves a valid plan
    assert [c.method for c in runner.plan(suite.entries, methods=["lqg"], suite="s")] == ["lqg"]


def test_paper_suite_plan():
    paper = suites.get("paper")
    if "rl-search" not in methods.names():
        with pytest.raises(UnknownNameError, match="rl-search"):
            runner.plan(paper.entries, suite="paper")
        return
    cells = runner.plan(paper.entries, suite="paper")
    rl = [c for c in cells if c.method == "rl-search"]
    sampled = [c for c in rl if c.params["perturbation"] == "episode"]
    support = [c for c in rl if c.params["perturbation"] == "support"]
    assert len([c for c in sampled if c.problem == "doyle"]) == 5 * 20
    assert len([c for c in sampled if c.problem == "flexible"]) == 5 * 25
    # the knob's own optimum beside the sampled search: every level, seeds 0-4
    assert sorted((c.problem, c.params["b"], c.seed) for c in support) == sorted(
        (p, b, s) for p in ("doyle", "flexible") for b in (0.0, 0.1, 0.2, 0.3, 0.4) for s in range(5))
    assert len(sampled) + len(support) == len(rl)
    assert {c.params["b"] for c in rl} == {0.0, 0.1, 0.2, 0.3, 0.4}
    assert {c.params["n_init"] for c in rl if c.problem == "doyle"} == {30000}
    assert {c.params["n_steps"] for c in rl if c.problem == "flexible"} == {1000}
    assert len([c for c in cells if c.method == "lqg"]) == 2


def test_quick_suite_runs_every_method_on_every_problem_at_its_own_quick_budget():
    quick = suites.get("quick")
    cells = runner.plan(quick.entries, suite="quick")
    built_in = [n for n in problems.names() if n not in problems.compleib.NAMES]
    assert {(c.problem, c.method) for c in cells} == {(p, m) for p in built_in for m in methods.names()}
    for method, values in suites.QUICK_BUDGETS.items():
        for key, allowed in values.items():
            assert {c.params[key] for c in cells if c.method == method} == set(allowed), (method, key)
    # a budget belongs to its method: rl-robust's n_starts does not touch structured-frontier's grid
    frontier = [c for c in cells if c.method == "structured-frontier"]
    assert {c.params["n_starts"] for c in frontier} == {2} and {c.seed for c in frontier} == {0, 1}
    # rl-search's problem-dependent defaults stay: 8 annealed chains where a problem has no search box
    assert {c.params["n_init"] for c in cells if c.method == "rl-search" and c.problem == "two-mass-spring"} == {8}
    # --param replaces a suite's value, for every method that has the parameter
    again = runner.plan(quick.entries, methods=["rl-robust"], problems=["doyle"], params={"n_starts": ["3"]})
    assert {c.params["n_starts"] for c in again} == {3}


def test_method_params_naming_a_missing_method_or_parameter_is_a_clear_error():
    for values, match in (({"not-a-method": {"q": (1.0,)}}, "not-a-method"),
                          ({"ltr": {"n_starts": (1,)}}, "parameter of method 'ltr'")):
        suite = Suite("s", "", (SuiteEntry(problems=("doyle",), methods=("ltr",), method_params=values),))
        with pytest.raises(UnknownNameError, match=match):
            runner.plan(suite.entries, suite="s")


# --------------------------------------------------------------------------- running
def _cells(names: list[str]) -> list[runner.Cell]:
    return runner.plan((SuiteEntry(seeds=(0,)),), problems=["doyle"], methods=names,
                       params={"sleep": ["600"]} if "t-hang" in names else None)


def _check_failure_rows(rows: dict[str, dict]) -> None:
    assert rows["lqg"]["status"] == "ok" and rows["lqg"]["error"] is None
    assert math.isclose(rows["lqg"]["cost"], 1.37316e5, rel_tol=1e-5)  # verified reference (common brief)
    boom = rows["t-boom"]
    assert boom["status"] == "failed" and boom["error"].startswith("ValueError: boom from t-boom")
    assert "synthesize" in boom["error"]  # traceback lines kept
    unstable = rows["t-unstable"]
    assert unstable["status"] == "failed" and "spectral radius 1.1052" in unstable["error"]
    assert unstable["stable"] is False and unstable["cost"] == math.inf  # scores row kept
    assert unstable["controller"]["order"] == 0
    assert rows["t-junk"]["status"] == "failed" and "Synthesis" in rows["t-junk"]["error"]
    assert rows["t-hang"]["status"] == "timeout" and "timed out" in rows["t-hang"]["error"]
    assert rows["t-mimo-only"]["status"] == "skipped" and "needs >= 2 inputs" in rows["t-mimo-only"]["error"]


NAMES = ["t-boom", "t-unstable", "t-junk", "t-hang", "t-mimo-only", "lqg"]


def test_serial_executor_turns_failures_into_rows(harness_plugin, tmp_path):
    cells = _cells(NAMES)
    with Store(tmp_path / "db.sqlite") as store:
        result = runner.run(cells, store, SerialExecutor(timeout=1.0), command="test")
        rows = {r["method"]: r for r in store.rows()}
    assert result.ran == len(NAMES)
    assert result.counts == {"ok": 1, "failed": 3, "timeout": 1, "skipped": 1}
    _check_failure_rows(rows)
    assert all(r["command"] == "test" and r["hostname"] for r in rows.values())


def test_local_executor_kills_hung_cell_and_finishes_the_rest(harness_plugin, tmp_path):
    cells = _cells(NAMES)
    with Store(tmp_path / "db.sqlite") as store:
        result = runner.run(cells, store, LocalExecutor(jobs=2, timeout=2.0))
        rows = {r["method"]: r for r in store.rows()}
    assert result.ran == len(NAMES)
    _check_failure_rows(rows)


def test_resume_retry_failed_and_force(harness_plugin, tmp_path):
    cells = _cells(["t-boom", "lqg", "t-mimo-only"])
    ex = SerialExecutor()
    with Store(tmp_path / "db.sqlite") as store:
        assert runner.run(cells, store, ex).ran == 3
        first = {r["method"]: r["date"] for r in store.rows()}
        again = runner.run(cells, store, ex)
        assert (again.ran, again.already_stored) == (0, 3)
        retry = runner.run(cells, store, ex, retry_failed=True)
        assert retry.ran == 1 and retry.counts == {"failed": 1}  # skipped is not retried
        assert runner.run(cells, store, ex, force=True).ran == 3
        assert store.count() == 3 and set(first) == {r["method"] for r in store.rows()}


def test_rows_carry_the_reference_and_the_plant_order():
    cols = runner.reference_columns(problems.get("flexible"))
    assert cols["problem_order"] == problems.get("flexible").n_states == 4 and type(cols["problem_order"]) is int
    row = runner.run_cell(runner.Cell("doyle", "lqg", {}, 0))
    assert row["status"] == "ok" and row["problem_order"] == 2
    assert row["lqg_m_d"] == pytest.approx(row["m_d"], rel=1e-12)


def test_make_executor_and_option_errors():
    assert isinstance(make_executor("serial"), SerialExecutor)
    with pytest.raises(UnknownNameError, match="executor"):
        make_executor("nope")
    with pytest.raises(InvalidDataError, match="--jobs"):
        LocalExecutor(jobs=0)
    with pytest.raises(InvalidDataError, match="--timeout"):
        LocalExecutor(timeout=-1)


# --------------------------------------------------------------------------- warnings
def test_warnings_are_stored_with_the_row_and_not_printed(harness_plugin, tmp_path, capfd):
    """Warnings raised in a cell (here and in a model-free method's own process) become the row's
    ``warnings``; a convergence warning is named in ``solver_status``; nothing reaches stderr."""
    cells = _cells(["t-warn", "t-warn-free"])
    with Store(tmp_path / "db.sqlite") as store:
        runner.run(cells, store, SerialExecutor())
        rows = {r["method"]: r for r in store.rows()}
    warned = rows["t-warn"]
    assert warned["status"] == "ok"
    assert warned["warnings"] == [
        {"category": "UserWarning", "message": "Convergence was not reached after maxiter iterations.", "count": 3},
        {"category": "RuntimeWarning", "message": "something odd", "count": 1}]
    assert warned["solver_status"] == ("done; library warning: UserWarning: Convergence was not reached after "
                                       "maxiter iterations.")
    free = rows["t-warn-free"]
    assert free["status"] == "failed" and "unstable" in free["error"]  # u = 0 on Doyle's unstable plant
    assert free["warnings"] == [{"category": "UserWarning", "message": "from the agent", "count": 1}]
    assert free["solver_status"] == "zero"
    err = capfd.readouterr().err
    assert "Convergence was not reached" not in err and "from the agent" not in err


def test_a_cell_without_warnings_stores_an_empty_list():
    row = runner.run_cell(runner.Cell("doyle", "lqg", {}, 0))
    assert row["warnings"] == [] and row["solver_status"] == "closed-form"


# --------------------------------------------------------------------------- claims
def test_a_second_run_skips_the_cells_another_live_run_claimed(harness_plugin, tmp_path):
    cells = _cells(["t-boom", "lqg", "t-mimo-only"])
    boom = next(c for c in cells if c.method == "t-boom")
    with Store(tmp_path / "db.sqlite") as store:
        other = store.claim([boom.id], "someone-else")  # a live owner: this process, heartbeat now
        assert other.cell_ids == [boom.id]
        result = runner.run(cells, store, SerialExecutor())
        assert result.ran == 2 and sum(result.held.values()) == 1
        assert {r["method"] for r in store.rows()} == {"lqg", "t-mimo-only"}
        assert store.claims() == {boom.id: "someone-else"}  # a run releases only its own claims
        store.release("someone-else")
        assert runner.run(cells, store, SerialExecutor()).ran == 1 and store.claims() == {}
