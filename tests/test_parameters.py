"""Parameter declarations (`bench.toolkit.parameters`), plan-time validation, and the perturbation level ``b``."""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping

import numpy as np
import pytest

import methods
import problems
from bench.cli import main
from bench.harness import runner, suites
from bench.harness.runner import resolve
from bench.kernel.errors import InvalidDataError, UnknownNameError
from bench.toolkit.method import ModelBasedMethod, Synthesis
from bench.toolkit.parameters import Param, as_param
from bench.toolkit.perturbation import PerturbationLevel
from methods.rl_search import _Sampler


# --------------------------------------------------------------------------- Param
def test_float_range_open_and_closed_ends():
    p = Param(0.5, "a fraction", low=0.0, high=1.0, high_open=True)
    assert p.check("x", 0) == 0.0 and isinstance(p.check("x", 0), float)
    assert p.parse("x", "0.25") == 0.25
    with pytest.raises(InvalidDataError, match=r"^x: 1.0 is outside \[0, 1\) \(a fraction\)$"):
        p.check("x", 1.0)
    with pytest.raises(InvalidDataError, match=r"x: nan is outside \[0, 1\)"):
        p.check("x", math.nan)
    with pytest.raises(InvalidDataError, match=r"x: cannot read 'abc' as float in \[0, 1\)"):
        p.parse("x", "abc")
    with pytest.raises(InvalidDataError, match="x: expected a number"):
        p.check("x", "0.5")
    m_d = Param(1.2, "target", low=1.0, low_open=True, high=math.inf)
    assert m_d.check("m_d", math.inf) == math.inf and m_d.parse("m_d", "inf") == math.inf
    with pytest.raises(InvalidDataError, match=r"m_d: 1.0 is outside \(1, inf\]"):
        m_d.check("m_d", 1.0)
    step = Param(1e-6, "step size", low=0.0, low_open=True)  # unbounded above: finite only
    with pytest.raises(InvalidDataError, match=r"step: inf is outside \(0, inf\)"):
        step.check("step", math.inf)
    assert step.type_text() == "float > 0"


def test_int_kind_reads_scientific_text_and_checks_the_minimum():
    p = Param(10000, "draws", low=1)
    assert p.kind == "int" and p.parse("n", "1e4") == 10000 and isinstance(p.parse("n", "1e4"), int)
    assert p.check("n", 30000.0) == 30000 and isinstance(p.check("n", 30000.0), int)
    with pytest.raises(InvalidDataError, match=r"n: -5 is outside \[1, inf\) \(draws\)"):
        p.check("n", -5)
    with pytest.raises(InvalidDataError, match="n: cannot read '1.5' as int >= 1"):
        p.parse("n", "1.5")
    with pytest.raises(InvalidDataError, match="n: expected an integer, got True"):
        p.check("n", True)


def test_bool_choice_str_json_kinds():
    flag = Param(False, "a switch")
    assert flag.kind == "bool" and flag.parse("f", "yes") is True and flag.parse("f", "OFF") is False
    with pytest.raises(InvalidDataError, match="f: cannot read 'maybe' as bool"):
        flag.parse("f", "maybe")
    with pytest.raises(InvalidDataError, match="f: expected true or false, got 1"):
        flag.check("f", 1)
    rule = Param("fixed", "step rule", choices=("fixed", "backtracking"))
    assert rule.kind == "choice" and rule.parse("r", "backtracking") == "backtracking"
    with pytest.raises(InvalidDataError, match="r: 'nosuch' is not one of 'fixed', 'backtracking' \\(step rule\\)"):
        rule.parse("r", "nosuch")
    assert Param("x").check("s", "anything") == "anything"
    blob = Param(None, "free value")
    assert blob.kind == "json" and blob.parse("j", '{"a": [1, 2]}') == {"a": [1, 2]} and blob.parse("j", "t") == "t"


def test_levels_and_floats_kinds():
    b = PerturbationLevel.parameter(0.0)
    assert b.kind == "levels" and b.parse("b", "0.2") == 0.2 and b.parse("b", "0.1;0.3") == (0.1, 0.3)
    assert b.check("b", [0.1, 0]) == (0.1, 0.0) and b.check("b", np.array([0.2, 0.3])) == (0.2, 0.3)
    with pytest.raises(InvalidDataError, match=r"b: 1.5 in \(0.1, 1.5\) is outside \[0, 1\)"):
        b.check("b", (0.1, 1.5))
    with pytest.raises(InvalidDataError, match="b: expected a number or a tuple of numbers"):
        b.check("b", ())
    box = Param((), "a box corner")
    assert box.kind == "floats" and box.check("box", ()) == () and box.parse("box", "-1;0;2.5") == (-1.0, 0.0, 2.5)
    assert box.check("box", [0, 1]) == (0.0, 1.0)
    with pytest.raises(InvalidDataError, match="box: inf in"):
        box.check("box", (0.0, math.inf))
    with pytest.raises(InvalidDataError, match="box: cannot read '1;x'"):
        box.parse("box", "1;x")


def test_declarations_are_checked():
    with pytest.raises(InvalidDataError, match="default: 2.0 is outside"):
        Param(2.0, "x", low=0.0, high=1.0)
    with pytest.raises(InvalidDataError, match="Param.kind"):
        Param(1.0, kind="complex")
    with pytest.raises(InvalidDataError, match="Param.choices"):
        Param("a", kind="choice")


def test_describe_is_one_line_with_default_range_and_meaning():
    text = Param(10000, "initial policies", low=1).describe("n_init")
    assert text == "n_init=10000  int >= 1  initial policies"
    assert "fixed|backtracking" in Param("fixed", "rule", choices=("fixed", "backtracking")).describe("r")


def test_plain_defaults_become_params_without_a_range():
    assert [as_param(v).kind for v in (1.0, 3, True, "s", (), None)] == \
        ["float", "int", "bool", "str", "floats", "json"]
    assert as_param(1.0).check("q", math.inf) == math.inf  # no range at all
    p = Param(1.0, "x")
    assert as_param(p) is p


# --------------------------------------------------------------------------- built-in declarations
def _all_methods():
    return [methods.get(n) for n in methods.names()]


def test_every_builtin_parameter_is_declared_with_a_meaning_and_a_valid_default():
    for m in _all_methods():
        if not type(m).__module__.startswith("methods."):
            continue
        for key, value in m.parameters.items():
            assert isinstance(value, Param), (m.name, key)
            assert value.meaning.strip(), (m.name, key)
            assert value.check(key, value.default) == value.default, (m.name, key)
        for key, values in m.grid.items():
            for v in values:
                m.params()[key].check(key, v)


def test_every_per_problem_default_passes_its_declaration():
    for m in _all_methods():
        for problem in problems.names():
            resolved = resolve(m, problem)
            assert m.validate(resolved).keys() == resolved.keys(), (m.name, problem)


def test_defaults_keep_their_exact_types():
    rl = methods.get("rl-search")
    d = rl.defaults()
    assert d["box_low"] == () and type(d["n_init"]) is int and d["n_init"] == 10000 and d["step"] == 1e-6
    assert resolve(rl, "doyle")["box_low"] == (-0.2, -0.2, -40.0, 0.0)


def test_validate_normalises_and_rejects_unknown_names():
    rl = methods.get("rl-search")
    out = rl.validate({"n_init": 3.0, "b": [0.1], "box_low": [0, 1]})
    assert out == {"n_init": 3, "b": (0.1,), "box_low": (0.0, 1.0)} and type(out["n_init"]) is int
    with pytest.raises(UnknownNameError):
        rl.validate({"nope": 1})


# --------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("param, names", [
    ("b=1.5", ("--param b", "[0, 1)", "1.5")),
    ("n_init=-5", ("--param n_init", "[1, inf)", "-5")),
    ("step_rule=nosuch", ("--param step_rule", "'fixed', 'backtracking'", "nosuch")),
])
def test_cli_rejects_bad_values_before_running(capsys, tmp_path, param, names):
    db = tmp_path / "x.sqlite"
    rc = main(["run", "--problems", "doyle", "--methods", "rl-search", "--param", param, "--db", str(db)])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "rl-search" in lines[0], err
    for text in names:
        assert text in lines[0], (text, err)
    assert not db.exists()


def test_bench_list_shows_meanings_ranges_and_defaults(capsys, tmp_path):
    assert main(["list", "--db", str(tmp_path / "none.sqlite")]) == 0
    out = capsys.readouterr().out
    assert "      b=0.0  float or a;b;.. in [0, 1)  input perturbation" in out
    assert "n_init=10000  int >= 1  initial policies drawn uniformly in the box" in out
    assert "step_rule='backtracking'  seed|fixed|backtracking" in out
    params = [ln for ln in out.splitlines() if ln.startswith("      ") and "=" in ln.split()[0]]
    assert len(params) > 30 and all(len(ln) <= 100 for ln in params), max(params, key=len)


# --------------------------------------------------------------------------- perturbation level
def test_perturbation_level_parses_validates_and_broadcasts():
    assert PerturbationLevel.parse("0.2") == 0.2 and PerturbationLevel.parse("0.1;0.3") == (0.1, 0.3)
    assert PerturbationLevel.of(0.2, 3).levels.tolist() == [0.2, 0.2, 0.2]
    assert PerturbationLevel.of((0.1, 0.3), 2).tolist() == [0.1, 0.3]
    with pytest.raises(InvalidDataError, match="b: needs one level per input channel"):
        PerturbationLevel.of((0.1, 0.3), 3)
    with pytest.raises(InvalidDataError, match=r"b: 1.5 is outside \[0, 1\)"):
        PerturbationLevel.of(1.5, 1)
    with pytest.raises(InvalidDataError, match=r"b: -0.1 in"):
        PerturbationLevel.of([0.1, -0.1], 2)
    with pytest.raises(InvalidDataError, match="--param b: cannot read"):
        PerturbationLevel.parse("0.1;x", "--param b")


def test_draws_are_nominal_first_bounded_and_reproducible():
    level = PerturbationLevel.of((0.4, 0.1), 2)
    g = level.draw(np.random.default_rng(5), 500)
    assert g.shape == (500, 2) and np.all(g[0] == 1.0)
    assert np.all(np.abs(g - 1.0) <= [0.4, 0.1]) and np.any(g[1:] != 1.0)
    np.testing.assert_array_equal(g, level.draw(np.random.default_rng(5), 500))
    free = level.draw(np.random.default_rng(5), 500, nominal_first=False)
    np.testing.assert_array_equal(free[1:], g[1:])  # the same generator use either way
    assert np.any(free[0] != 1.0)
    disk = level.draw_disk(np.random.default_rng(5), 500)
    assert np.all(disk[0] == 1.0) and np.all(disk >= 1 / 1.4) and np.all(disk <= 1.4)


@pytest.mark.parametrize("kind", ["episode", "disk"])
def test_rl_search_draws_equal_the_literal_formula_bit_for_bit(kind):
    b, n = np.array([0.3, 0.05]), 7
    sampler = _Sampler(kind, PerturbationLevel.of(b, 2), n, np.random.default_rng(11))
    rng = np.random.default_rng(11)
    for _ in range(3):  # successive draws consume the generator the same way
        if kind == "episode":
            expected = 1.0 + rng.uniform(-b, b, size=(n, 2))
        else:
            md = 1.0 + b
            expected = rng.uniform(1.0 / md, md, size=(n, 2))
        expected[0] = 1.0
        gains, var, w = sampler.draw()
        assert gains.tobytes() == expected.tobytes()
        assert np.all(var == 0) and np.allclose(w, 1.0 / n)


# --------------------------------------------------------------------------- old-style plugins
class _PlainDefaults(ModelBasedMethod):
    name: ClassVar[str] = "t-plain"
    parameters: ClassVar[Mapping[str, Any]] = {"q": 10.0, "k": 3, "flag": False, "label": "x", "box": (),
                                               "extra": None}

    def synthesize(self, problem: Any, params: Mapping[str, Any], seed: int) -> Synthesis:
        raise NotImplementedError


def test_old_style_plain_defaults_still_work():
    m = _PlainDefaults()
    assert resolve(m, "doyle") == {"q": 10.0, "k": 3, "flag": False, "label": "x", "box": (), "extra": None}
    assert resolve(m, "doyle", {"q": 2.0})["q"] == 2.0
    assert m.coerce("q", "2") == 2.0 and isinstance(m.coerce("q", "2"), float)
    assert m.coerce("k", "1e2") == 100 and m.coerce("flag", "yes") is True and m.coerce("label", "y") == "y"
    assert m.coerce("box", "1;2") == (1.0, 2.0) and m.coerce("extra", "[1]") == [1]
    with pytest.raises(InvalidDataError, match="--param k"):
        m.coerce("k", "1.5")
    with pytest.raises(UnknownNameError):
        m.coerce("nope", "1")
    assert m.validate(resolve(m, "doyle")) == resolve(m, "doyle")
    assert [p.meaning for p in m.params().values()] == [""] * 6


def test_plan_names_the_method_for_a_bad_per_problem_value(monkeypatch):
    rl = methods.get("rl-search")
    monkeypatch.setattr(type(rl), "defaults_for", lambda self, problem: {"n_pert": 0})
    with pytest.raises(InvalidDataError, match=r"parameter n_pert of method 'rl-search' on problem 'doyle'"):
        runner.plan(suites.get("quick").entries, problems=["doyle"], methods=["rl-search"])


def test_a_method_whose_grid_leaves_its_declared_range_is_rejected_when_registered():
    class BadGrid(ModelBasedMethod):
        name = "t-bad-grid"
        parameters = {"speed": Param(0.5, "observer speed", low=0.0, low_open=True, high=1.0)}
        grid = {"speed": (0.5, 1.5)}

    with pytest.raises(InvalidDataError, match=r"t-bad-grid grid value of speed: 1.5 is outside \(0, 1\]"):
        methods._validate(BadGrid)


@pytest.mark.parametrize("name", methods.names())
def test_a_declared_perturbation_parameter_is_a_level(name):
    method = methods.get(name)
    key = method.perturbation_parameter
    if key is None:
        return
    declared = method.params()[key]  # KeyError: a perturbation parameter the method does not declare
    assert declared.kind == PerturbationLevel.parameter().kind
