"""The model-free boundary under the harness: a model-free method runs in a process that never receives
the `Problem`, sees an opaque environment id, and finds no plant through its environment, closures,
caller frames or the garbage collector; the counts stored with its row are the harness's; a method that
crashes, hangs or sends what may not cross becomes a failed row. And the settings a problem carries:
every policy search runs on a plugin problem with its own box, and ``--param PROBLEM:NAME`` sets a value
on one problem only."""

from __future__ import annotations

import os
import time
from typing import Any, ClassVar

import numpy as np
import pytest
from boundary_probe import THETA_LQG, Counted, Crash, Probe, Smuggler

import bench
import methods
import problems
from bench.harness import isolation, runner, suites
from bench.harness.executors import make_executor
from bench.harness.store import Store
from bench.kernel.errors import InvalidDataError, InvalidProblemError, UnknownNameError
from bench.kernel.registry import Registry
from bench.report.tables import show
from bench.toolkit.method import ModelFreeMethod, Synthesis
from bench.toolkit.policies import make


def _register(monkeypatch: pytest.MonkeyPatch, registry: Any, name: str, entry: Any, source: str) -> None:
    registry.names()  # load, then add the entry as if an entry point had provided it
    monkeypatch.setitem(registry._entries, name, entry)
    monkeypatch.setitem(registry._sources, name, source)


@pytest.fixture
def probes(monkeypatch):
    for method in (Probe(), Counted(), Crash(), Smuggler()):
        _register(monkeypatch, methods.registry(), method.name, method, "plugin tests/boundary_probe.py")


def _cell(problem: str, method: str, params: dict[str, Any] | None = None, seed: int = 0) -> runner.Cell:
    return runner.Cell(problem, method, runner.resolve(methods.get(method), problem, params or {}), seed)


def test_a_model_free_method_finds_no_plant_and_is_scored_as_what_it_returned(probes):
    doyle = problems.get("doyle")
    secrets = {"secret_a": tuple(doyle.A.ravel()), "secret_b": tuple(doyle.B.ravel()),
               "secret_c": tuple(doyle.C.ravel())}
    row = runner.run_cell(_cell("doyle", "t-probe", secrets))
    assert row["status"] == "ok", row["error"]
    info = row["info"]
    assert info["found"] == {"environment": [], "oracles": [], "frames": [], "gc": [], "by_name": []}
    assert info["complete"]  # every walk saw everything it could reach
    assert info["pid"] != os.getpid()                      # it ran in another process
    assert info["problems_imported_before"] is False       # which had not even imported the problem package
    assert info["spec_name"].startswith("env-") and info["spec_name"] not in problems.names()
    # Scored by the harness as what it returned: Doyle's LQG controller of the seed (theta_LQG).
    expected = bench.score(doyle, make("companion", 2).controller(THETA_LQG, doyle.Ts))
    assert row["cost"] == pytest.approx(expected.cost, rel=1e-12) and row["m_d"] == pytest.approx(expected.m_d)
    # The method's own count is stored as it said; the harness's counts say it asked nothing.
    assert row["evaluations"] == 123456789 and row["oracle_evaluations"] == 0 and row["oracle_calls"] == 0
    assert row["origin"] == "plugin"


def test_the_probe_would_have_found_the_plant_in_this_process(probes):
    """The probe is not blind: run in the harness's own process, it reaches the problem (through the
    environment's closures and through gc)."""
    doyle = problems.get("doyle")
    secrets = {"secret_a": tuple(doyle.A.ravel()), "secret_b": tuple(doyle.B.ravel()),
               "secret_c": tuple(doyle.C.ravel())}
    row = runner.run_cell(_cell("doyle", "t-probe", secrets), isolate=False)
    found = row["info"]["found"]
    assert found["environment"] and found["oracles"] and found["gc"]
    assert "Problem instance 'doyle'" in found["environment"]


def test_stored_counts_are_the_harness_s_and_match_the_calls_made(probes, tmp_path):
    row = runner.run_cell(_cell("doyle", "t-counted"))
    assert row["status"] == "ok", row["error"]
    # 3 costs + 5 batch rows + 2 controllers rolled out; 2 x 3 episodes; 6 x (4 + 10) steps; 5 answered calls
    assert (row["oracle_evaluations"], row["oracle_rollouts"], row["oracle_steps"], row["oracle_calls"]) == \
        (10, 6, 84, 5)
    assert row["evaluations"] == 1                                  # what the method claimed, kept apart
    assert row["info"]["own_count"] == 10 and row["info"]["raised"] == "InvalidDataError"
    doyle = problems.get("doyle")
    controller = make("companion", 2).controller(THETA_LQG, doyle.Ts)
    assert row["info"]["costs"] == [bench.exact_cost(doyle, controller)] * 3  # answers cross exactly
    with Store(tmp_path / "s.sqlite") as store:
        store.write(row)
        (back,) = store.rows()
    assert (back["oracle_evaluations"], back["oracle_rollouts"], back["oracle_steps"]) == (10, 6, 84)


def test_isolated_policy_searches_give_the_same_rows_as_in_process():
    tiny = {"rl-search": {"n_init": 3000, "n_steps": 10, "b": 0.2},
            "rl-rollout": {"n_init": 2, "n_steps": 2, "final_steps": 4000, "final_episodes": 4, "max_draws": 100},
            "rl-robust": {"m_d": 1.4, "n_starts": 1, "maxiter": 30}}
    for name, params in tiny.items():
        cell = _cell("doyle", name, params, seed=3)
        isolated, local = runner.run_cell(cell), runner.run_cell(cell, isolate=False)
        assert isolated["status"] == local["status"] == "ok", (isolated["error"], local["error"])
        assert isolated["controller"] == local["controller"] and isolated["cost"] == local["cost"]
        for key in ("oracle_evaluations", "oracle_rollouts", "oracle_steps", "oracle_calls"):
            assert isolated[key] == local[key]
        # each method's own count agrees with the harness's (rl-rollout counts environment steps)
        own = "oracle_steps" if name == "rl-rollout" else "oracle_evaluations"
        assert isolated["evaluations"] == isolated[own]


def test_a_crash_a_refused_object_and_an_unpicklable_method_are_failed_rows(probes, monkeypatch):
    crash = runner.run_cell(_cell("doyle", "t-crash"))
    assert crash["status"] == "failed" and "exit status 7" in crash["error"]
    smuggled = runner.run_cell(_cell("doyle", "t-smuggler"))
    assert smuggled["status"] == "failed" and "may not cross the model-free boundary" in smuggled["error"]

    class Local(ModelFreeMethod):  # defined in a function: it cannot be pickled to the isolated process
        name: ClassVar[str] = "t-local"

        def synthesize(self, env, params, seed):
            return Synthesis(make("companion", 2).controller(THETA_LQG, env.spec.dt))

    _register(monkeypatch, methods.registry(), "t-local", Local(), "plugin tests")
    local = runner.run_cell(_cell("doyle", "t-local"))
    assert local["status"] == "failed" and "define its class at module level" in local["error"]
    after = runner.run_cell(_cell("doyle", "t-counted"))  # the crashed agent was replaced
    assert after["status"] == "ok", after["error"]


class Sleeper(ModelFreeMethod):
    """Writes its process id to ``pid_file``, then sleeps past any timeout."""

    name: ClassVar[str] = "t-sleeper"
    stochastic: ClassVar[bool] = False
    parameters: ClassVar[dict[str, Any]] = {"pid_file": ""}

    def synthesize(self, env, params, seed):
        with open(params["pid_file"], "w") as handle:
            handle.write(str(os.getpid()))
        time.sleep(60)
        raise AssertionError("not reached")


def test_a_timeout_stops_the_isolated_process(monkeypatch, tmp_path):
    _register(monkeypatch, methods.registry(), "t-sleeper", Sleeper(), "plugin tests")
    pid_file = tmp_path / "pid"
    t0 = time.perf_counter()
    (row,) = list(make_executor("serial", jobs=1, timeout=2).run(
        [_cell("doyle", "t-sleeper", {"pid_file": str(pid_file)})], runner.run_cell))
    assert row["status"] == "timeout" and time.perf_counter() - t0 < 20
    pid = int(pid_file.read_text())
    assert pid != os.getpid()
    with pytest.raises(ProcessLookupError):  # the agent that ran it was killed (and reaped), not kept
        os.kill(pid, 0)
    assert all(agent.process.pid != pid for agent in isolation._IDLE)


class _GoneHarness:
    """A channel whose other end has closed: a cell's worker killed at its timeout."""

    def send(self, *message: Any) -> None:
        raise BrokenPipeError(32, "Broken pipe")

    def receive(self) -> Any:
        raise EOFError("the other end of the channel has gone")


class _AsksTheEnvironment(ModelFreeMethod):
    name: ClassVar[str] = "t-asks"

    def synthesize(self, env, params, seed):
        env.cost(make("companion", 2).controller(THETA_LQG, env.spec.dt))
        raise AssertionError("not reached: the oracle call fails")


def test_the_agent_ends_quietly_when_the_harness_has_gone(capfd):
    from bench.harness import agent
    from bench.toolkit.environment import EnvSpec

    spec = EnvSpec("env-0", 1, 1, 1.0, 2)
    assert agent._run(_GoneHarness(), _AsksTheEnvironment(), spec, ("cost",), {}, 0) is False
    assert agent._send(_GoneHarness(), "done") is False
    assert "Traceback" not in capfd.readouterr().err


# --------------------------------------------------------------------------- settings carried by problems
def _my_plant(**settings: Any) -> problems.Problem:
    """Doyle's data under another name with a box of its own (the seed's, halved in the gains)."""
    from dataclasses import replace

    box = {"parametrisation": "companion", "order": 2, "box_low": (-0.2, -0.2, -40.0, 0.0),
           "box_high": (0.0, 0.0, 0.0, 40.0)}
    return replace(problems.get("doyle"), name="my-plant", settings={"*": {**box, **settings}})


@pytest.fixture
def my_plant(monkeypatch):
    _register(monkeypatch, problems.registry(), "my-plant", _my_plant(), "plugin tests")


def test_a_problem_with_its_own_box_runs_every_policy_search_without_param(my_plant):
    cells = runner.plan(suites.get("quick").entries, problems=["my-plant"],
                        methods=["rl-search", "rl-rollout", "structured-frontier"], seeds=[0])
    assert {c.method for c in cells} == {"rl-search", "rl-rollout", "structured-frontier"}
    assert all(c.params["box_low"] == (-0.2, -0.2, -40.0, 0.0) for c in cells)
    tiny = {"rl-search": {"n_init": 200, "n_steps": 5}, "structured-frontier": {"n_starts": 1, "maxiter": 5},
            "rl-rollout": {"n_init": 2, "n_steps": 1, "final_steps": 4000, "final_episodes": 4, "max_draws": 100}}
    for name, params in tiny.items():
        row = runner.run_cell(_cell("my-plant", name, params))
        assert row["status"] == "ok", (name, row["error"])


def test_a_per_problem_param_leaves_the_other_problems_settings_alone(my_plant):
    notes: list[str] = []
    cells = runner.plan(suites.get("quick").entries, problems=["my-plant", "doyle", "flexible"],
                        methods=["rl-search", "structured-frontier"], seeds=[0],
                        params={"my-plant:box_low": ["-0.1;-0.1;-20;0"], "doyle:step": ["2e-6"]}, notes=notes)
    by_problem = {(c.problem, c.method): c.params for c in cells}
    assert by_problem[("my-plant", "rl-search")]["box_low"] == (-0.1, -0.1, -20.0, 0.0)
    assert by_problem[("my-plant", "structured-frontier")]["box_low"] == (-0.1, -0.1, -20.0, 0.0)
    assert by_problem[("doyle", "rl-search")]["box_low"] == problems.get("doyle").settings["*"]["box_low"]
    assert by_problem[("flexible", "rl-search")]["box_low"] == problems.get("flexible").settings["*"]["box_low"]
    assert by_problem[("doyle", "rl-search")]["step"] == 2e-6
    assert by_problem[("flexible", "rl-search")]["step"] == 1e-2 and by_problem[("my-plant", "rl-search")]["step"] == 1e-6
    assert notes == []  # nothing a problem set was replaced by a plain --param


def test_a_plain_param_over_a_problem_setting_says_so(my_plant):
    notes: list[str] = []
    runner.plan(suites.get("quick").entries, problems=["doyle", "boeing747-lateral"], methods=["rl-search"],
                seeds=[0], params={"step": ["1e-5"]}, notes=notes)
    assert len(notes) == 1 and "--param step replaces the step that problem 'doyle' sets for rl-search" in notes[0]


def test_per_problem_param_errors_name_the_problem_and_the_parameter(my_plant):
    entries = suites.get("quick").entries
    with pytest.raises(UnknownNameError, match="problem of --param nope:step"):
        runner.plan(entries, methods=["rl-search"], params={"nope:step": ["1"]})
    with pytest.raises(InvalidDataError, match="problem 'flexible' is not part of this run"):
        runner.plan(entries, problems=["doyle"], methods=["rl-search"], params={"flexible:step": ["1"]})
    with pytest.raises(UnknownNameError, match="parameter \\(of the methods run on 'doyle'\\)"):
        runner.plan(entries, problems=["doyle"], methods=["rl-search"], params={"doyle:nope": ["1"]})
    with pytest.raises(InvalidDataError, match="--param step of method 'rl-search' on problem 'doyle'"):
        runner.plan(entries, problems=["doyle"], methods=["rl-search"], params={"doyle:step": ["-1"]})


def test_a_setting_scoped_to_a_method_must_name_its_parameter(monkeypatch):
    from dataclasses import replace

    bad = replace(problems.get("doyle"), name="bad-settings", settings={"rl-search": {"stepp": 1e-6}})
    _register(monkeypatch, problems.registry(), "bad-settings", bad, "plugin tests")
    with pytest.raises(UnknownNameError, match="setting of problem 'bad-settings' for method 'rl-search'"):
        runner.plan(suites.get("quick").entries, problems=["bad-settings"], methods=["rl-search"])


@pytest.mark.parametrize("settings, field", [
    (["box"], "settings"),
    ({"": {"a": 1}}, "settings"),
    ({"*": [1]}, "settings['*']"),
    ({"*": {"box_low": {"x": 1}}}, "settings['*']['box_low']"),
    ({"*": {"step": float("nan")}}, "settings['*']['step']"),
])
def test_problem_settings_are_validated(settings, field):
    from dataclasses import replace

    with pytest.raises(InvalidProblemError) as info:
        replace(problems.get("doyle"), settings=settings)
    assert info.value.field == field


def test_settings_are_read_without_building_a_lazy_problem_and_lazy_ones_carry_none(monkeypatch):
    from dataclasses import replace

    fresh = Registry("problem", "problems.catalog", "lqgbench.problems", problems._validate, problems._validate_lazy)
    monkeypatch.setattr(problems, "_REGISTRY", fresh)
    assert problems.settings("AC1") == {} and fresh.built("AC1") is None  # COMPleib: not built for it
    assert problems.settings("doyle")["rl-search"] == {"step": 1e-6} and fresh.built("doyle") is not None
    doyle = problems.get("doyle")
    with pytest.raises(TypeError, match="declared lazily"):
        problems._validate_lazy(lambda: replace(doyle, settings={"*": {"order": 2}}))


def test_seed_settings_live_with_the_problems_and_lists_become_tuples():
    doyle = problems.get("doyle")
    assert doyle.settings == {"*": {"parametrisation": "companion", "order": 2,
                                    "box_low": (-0.2, -0.2, -40.0, 0.0), "box_high": (0.0, 0.0, 0.0, 40.0)},
                              "rl-search": {"step": 1e-6}}
    from dataclasses import replace

    assert replace(doyle, settings={"*": {"box_low": [1, np.float64(2.0)]}}).settings["*"]["box_low"] == (1, 2.0)


def test_a_method_resolves_settings_not_problem_names():
    rl = methods.get("rl-search")
    with pytest.raises(TypeError, match="runner.resolve"):
        rl.resolve("doyle")
    assert rl.resolve({"step": 3e-6})["step"] == 3e-6 and rl.resolve({})["n_init"] == 8  # no box: chains
    assert runner.resolve(rl, "doyle")["n_init"] == 10000 and runner.resolve(rl, "doyle")["step"] == 1e-6


def test_the_plugin_mark_appears_in_result_tables(probes):
    row = runner.run_cell(_cell("doyle", "t-counted"))
    text = show([row])
    assert "t-counted †" in text and "†: a plugin method" in text
