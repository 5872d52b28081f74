"""Scoring and storing controllers and policies made outside lqgbench (`bench score`, `bench.harness.submit`).

Exact rows are checked against `bench.score` of the same matrices (and an exported row against its own
stored numbers); estimated rows against the exact scorer for a linear policy and against the documented
bounds for a saturating one.
"""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.io

import problems
from bench import Controller, score
from bench.cli import main
from bench.harness.store import Store
from bench.harness.submit import read_controllers, score_files, submit
from bench.kernel.errors import InvalidDataError
from bench.kernel.lqg_solution import lqg_solution
from bench.report.document import write_report
from bench.report.export import export_text
from bench.report.tables import (
    ESTIMATE_NOTE,
    REPORT_COLUMNS,
    problem_table,
    show,
    table_headers,
)
from bench.toolkit.estimated_margins import LinearBatchPolicy, estimate_margins
from bench.toolkit.scales import lqg_scales

#: Every number the exact scorer stores (compared exactly: same matrices, same deterministic scorer).
SCORE_COLUMNS = ("stable", "spectral_radius", "cost", "cost_ratio", "alpha", "m_d", "disk_gain_low", "disk_gain_high",
                 "disk_phase_margin_deg", "alpha_loop", "gain_margin_low", "gain_margin_high", "phase_margin_deg",
                 "gain_margin_low_freq", "gain_margin_high_freq", "phase_margin_freq", "disk_margin_freq",
                 "lqg_cost", "lqg_m_d")
#: Small simulation budgets (the settings are checked, not the speed).
QUICK = ["--episodes", "8", "--steps", "400", "--burn-in", "100", "--max-delay", "10"]

POLICIES = '''
import numpy as np


class Saturated:
    """u = -umax tanh(k y / umax) on a batch: bounded input on the open-loop-stable flexible plant."""

    def __init__(self, k=0.02, umax=0.05):
        self.k, self.umax = k, umax

    def initial_state(self, episodes):
        return None

    def act(self, y, state):
        return -self.umax * np.tanh(self.k * y / self.umax), state


saturated = Saturated()


def zero(obs):
    return np.zeros(1)


def broken(obs):
    raise RuntimeError("agent exploded")
'''


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def agents(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("agents") / "agents.py"
    path.write_text(textwrap.dedent(POLICIES))
    return path


@pytest.fixture()
def exported(tmp_path, capsys) -> tuple[Path, Path, list[dict]]:
    """A store with lqg and ltr rows on doyle, exported as JSON lines."""
    db = tmp_path / "db.sqlite"
    assert _run(capsys, "run", "--db", str(db), "--problems", "doyle", "--methods", "lqg,ltr", "--jobs", "1",
                "--quiet")[0] == 0
    out = tmp_path / "rows.jsonl"
    assert _run(capsys, "export", "--db", str(db), "--out", str(out))[0] == 0
    return db, out, [json.loads(line) for line in out.read_text().splitlines()]


def test_an_exported_row_scores_back_to_identical_numbers(exported, tmp_path, capsys):
    db, jsonl, exported_rows = exported
    with Store(db) as store:
        stored = {r["cell_id"]: r for r in store.rows()}
    ltr = next(r for r in exported_rows if r["method"] == "ltr")
    single = tmp_path / "ltr.json"
    single.write_text(json.dumps(ltr["controller"]))  # exactly the export's controller record
    rc, out, err = _run(capsys, "score", "--db", str(db), "--problem", "doyle", "--name", "my-ltr", str(single))
    assert rc == 0, err
    assert "my-ltr" in out and "stored 1 rows for 'my-ltr' on 'doyle' (1 ok)" in err
    with Store(db) as store:
        (mine,) = store.rows(method="my-ltr")
    original = stored[ltr["cell_id"]]
    for key in SCORE_COLUMNS:
        assert _same(mine[key], original[key]), key
    assert mine["controller"] == original["controller"]
    assert mine["access"] == "external" and mine["estimated"] is False and mine["status"] == "ok"
    assert mine["solver_status"] == f"external: scored from {single}"
    assert mine["series"] == {"label": "my-ltr", "style": "pareto", "split": {}, "reference": False}
    assert mine["command"].startswith("python -m bench score --problem doyle --name my-ltr")

    # the whole JSONL export scores back too: the k-th line as seed k, each equal to its source row
    rc, _, err = _run(capsys, "score", "--db", str(db), "--problem", "doyle", "--name", "copies",
                      "--param", "source=export", str(jsonl))
    assert rc == 0, err
    with Store(db) as store:
        copies = store.rows(method="copies")
    assert sorted(r["seed"] for r in copies) == list(range(len(exported_rows)))
    by_seed = {r["seed"]: r for r in copies}
    for k, row in enumerate(exported_rows):
        for key in SCORE_COLUMNS:
            assert _same(by_seed[k][key], stored[row["cell_id"]][key]), (k, key)
        assert by_seed[k]["params"] == {"source": "export"} and by_seed[k]["method_id"] == "copies[source=export]"
        assert by_seed[k]["info"]["source"] == f"{jsonl}:{k + 1}"
    # the report draws the scored controller like a method's rows: its table line, the trade-off figure,
    # the matched-margin table
    rc, _, err = _run(capsys, "report", "--db", str(db), "--out", str(tmp_path / "rep" / "results.md"))
    assert rc == 0, err
    text = (tmp_path / "rep" / "results.md").read_text()
    assert "| my-ltr ‡ |" in text and "| copies[source=export] ‡ |" in text and "‡: a controller scored" in text
    matched = text.split("## Cost versus disk margin", 1)[1]
    assert "| my-ltr |" in matched and (tmp_path / "rep" / "figures" / "tradeoff_doyle.png").is_file()
    # scoring the same files again replaces their rows (same cell ids), it does not add rows
    with Store(db) as store:
        before = store.count()
    assert _run(capsys, "score", "--db", str(db), "--problem", "doyle", "--name", "copies", "--param",
                "source=export", str(jsonl))[0] == 0
    with Store(db) as store:
        assert store.count() == before


def test_mat_and_npz_controllers_give_the_same_row(tmp_path, capsys):
    p = problems.get("doyle")
    K = lqg_solution(p).controller
    mats = {"AK": K.AK, "BK": K.BK, "CK": K.CK, "DK": K.DK, "dt": K.dt}
    np.savez(tmp_path / "k.npz", **mats)
    scipy.io.savemat(tmp_path / "k.mat", mats)
    ss = control.ss(K.AK, K.BK, K.CK, K.DK, K.dt)  # a python-control state-space, saved under its own names
    scipy.io.savemat(tmp_path / "ss.mat", {"A": ss.A, "B": ss.B, "C": ss.C, "D": ss.D, "Ts": ss.dt})
    db = tmp_path / "db.sqlite"
    rows = []
    for name in ("k.npz", "k.mat", "ss.mat"):
        rc, _, err = _run(capsys, "score", "--db", str(db), "--problem", "doyle", "--name", "mine",
                          str(tmp_path / name))
        assert rc == 0, err
        with Store(db) as store:
            rows.append(store.rows(method="mine"))
    assert [len(r) for r in rows] == [1, 1, 1]  # one cell: each file replaced the previous row
    first = rows[0][0]
    exact = score(p, K)
    assert first["cost"] == exact.cost and first["m_d"] == exact.m_d
    for (row,) in rows[1:]:
        assert row["cell_id"] == first["cell_id"]
        for key in SCORE_COLUMNS:
            assert _same(row[key], first[key]), key
        assert row["controller"] == first["controller"]


@pytest.mark.parametrize("case, field", [
    ("wide_bk", "BK"), ("bad_dt", "dt"), ("nan", "AK"), ("no_dt", "dt"), ("ck_rows", "CK"), ("bad_json", None),
    ("null_controller", "controller"), ("suffix", None), ("missing", None)])
def test_a_malformed_file_gives_one_line_error_and_writes_nothing(tmp_path, capsys, case, field):
    p = problems.get("doyle")
    K = lqg_solution(p).controller.to_dict()
    good = tmp_path / "good.json"
    good.write_text(json.dumps(K))
    bad = tmp_path / "bad.json"
    if case == "wide_bk":
        bad.write_text(json.dumps(dict(K, BK=[[1.0, 2.0], [3.0, 4.0]], DK=[[0.0, 0.0]])))
    elif case == "bad_dt":
        bad.write_text(json.dumps(dict(K, dt=0.05)))
    elif case == "nan":
        bad.write_text(json.dumps(dict(K, AK=[[math.nan, 0.0], [0.0, 0.5]])))  # JSON's NaN token
    elif case == "no_dt":
        bad.write_text(json.dumps({k: v for k, v in K.items() if k != "dt"}))
    elif case == "ck_rows":
        bad.write_text(json.dumps(dict(K, CK=K["CK"] * 2)))
    elif case == "bad_json":
        bad.write_text('{"AK": [[1.0]')
    elif case == "null_controller":
        bad = tmp_path / "rows.jsonl"
        bad.write_text(json.dumps({"controller": K}) + "\n" + json.dumps({"status": "timeout", "controller": None}) + "\n")
    elif case == "suffix":
        bad = tmp_path / "k.txt"
        bad.write_text("1 2 3")
    elif case == "missing":
        bad = tmp_path / "nowhere.json"
    db = tmp_path / "db.sqlite"
    # a good file first: nothing at all is written when a later one is bad (no database is even created)
    rc, out, err = _run(capsys, "score", "--db", str(db), "--problem", "doyle", "--name", "mine", str(good), str(bad))
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"error: {bad}"), err
    if field is not None:
        assert f": {field}: " in err, err
    assert not db.exists()


def test_score_usage_errors_exit_2(tmp_path, capsys, agents):
    db = tmp_path / "db.sqlite"
    for argv in (["score", "--problem", "doyle", "--name", "x"],
                 ["score", "--problem", "doyle", "--name", "x", "--policy", f"{agents}:zero", "k.json"],
                 ["score", "--problem", "nowhere", "--name", "x", "k.json"],
                 ["score", "--problem", "doyle", "--name", "lqg", "k.json"],
                 ["score", "--problem", "doyle", "--name", "x", "--param", "b", "k.json"]):
        rc, _out, err = _run(capsys, *argv, "--db", str(db))
        assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1, (argv, err)
    assert not db.exists()


def test_error_messages_say_what_fits_the_problem(tmp_path):
    p = problems.get("doyle")
    K = lqg_solution(p).controller.to_dict()
    cases = {
        "BK": (dict(K, BK=[[1.0, 2.0], [3.0, 4.0]]), "has 2 columns but problem 'doyle' has 1 measured output"),
        "CK": (dict(K, CK=[[1.0, 2.0], [3.0, 4.0]]), "has 2 rows but problem 'doyle' has 1 plant input"),
        "dt": (dict(K, dt=0.05), "is 0.05 but problem 'doyle' samples at Ts = 0.1"),
        "order": (dict(K, order=3), "says 3 but AK is 2 x 2"),
    }
    for field, (data, message) in cases.items():
        path = tmp_path / f"{field}.json"
        path.write_text(json.dumps(data))
        with pytest.raises(InvalidDataError) as err:
            read_controllers(path, p)
        assert err.value.field == f"{path}: {field}" and message in err.value.reason, str(err.value)


def test_a_nonlinear_policy_is_listed_with_its_interval_and_estimated_margins(agents, tmp_path, capsys):
    db = tmp_path / "db.sqlite"
    rc, _out, err = _run(capsys, "score", "--db", str(db), "--problem", "flexible", "--name", "sat-agent",
                        "--policy", f"{agents}:saturated", *QUICK)
    assert rc == 0, err
    with Store(db) as store:
        (row,) = store.rows()
    assert row["estimated"] is True and row["status"] == "ok" and row["stable"] is True
    assert row["access"] == "external" and row["controller"] is None
    # bounded input on an open-loop-stable plant: no gain, attenuation or delay up to the caps destabilises it
    assert row["bounds"] == {"gain_margin_high": ">=", "gain_margin_low": "<=", "delay_margin_steps": ">=",
                             "delay_margin_s": ">="}
    assert row["gain_margin_high"] == 10.0 and row["gain_margin_low"] == 0.01 and row["delay_margin_steps"] == 10
    assert row["cost_ci_low"] < row["cost"] < row["cost_ci_high"]
    assert row["cost_ci_high"] - row["cost"] == pytest.approx(row["cost_mc_halfwidth"], rel=1e-12)
    assert row["cost_ratio"] == pytest.approx(row["cost"] / row["lqg_cost"], rel=1e-12)
    assert math.isnan(row["m_d"]) and math.isnan(row["alpha"])  # no disk margin is estimated
    assert row["info"]["simulation"]["episodes"] == 8 and row["info"]["spaces"] == "raw"

    rc, listing, _ = _run(capsys, "show", "--db", str(db), "--columns", "cost,gain_margins,delay", "--format", "md")
    assert rc == 0
    line = next(ln for ln in listing.splitlines() if ln.startswith("| sat-agent"))
    lo, hi = row["cost_ci_low"], row["cost_ci_high"]
    assert f"≈{row['cost']:.6g} [{lo:.4g}, {hi:.4g}]" in line
    assert "[≤ 0.01, ≥ 10]" in line and line.rstrip().endswith("≥ 10 |")
    assert ESTIMATE_NOTE in listing
    rc, text, _ = _run(capsys, "show", "--db", str(db))  # the terminal's table: 4 digits, wrapped notes
    assert rc == 0 and f"≈{row['cost_ratio']:.4g} [" in text and max(map(len, text.splitlines())) <= 100
    # the export carries the same marks (estimated, bounds) for every number that is a bound
    record = json.loads(export_text([row], "jsonl"))
    assert record["estimated"] is True and record["bounds"]["gain_margin_high"] == ">="
    # and the report's table marks them the same way
    report = write_report([row], tmp_path / "report" / "results.md")
    text = report.read_text()
    assert "| sat-agent ‡ |" in text and "[≤ 0.01, ≥ 10]" in text and ESTIMATE_NOTE in text


def test_an_unstable_policy_is_stored_as_unstable_with_no_margins(agents, tmp_path, capsys):
    db = tmp_path / "db.sqlite"
    rc, _out, err = _run(capsys, "score", "--db", str(db), "--problem", "doyle", "--name", "zero-agent",
                        "--policy", f"{agents}:zero", *QUICK)
    assert rc == 0, err
    assert "(1 failed)" in err
    with Store(db) as store:
        (row,) = store.rows()
    assert row["stable"] is False and row["status"] == "failed" and row["cost"] == math.inf
    assert "diverges" in row["error"]
    for key in ("m_d", "alpha", "gain_margin_low", "gain_margin_high", "phase_margin_deg", "cost_ci_low"):
        assert math.isnan(row[key]), key
    assert row["delay_margin_steps"] is None and row["bounds"] == {}
    line = next(ln for ln in show([row], REPORT_COLUMNS, width=None).splitlines() if ln.startswith("zero-agent"))
    cells = line.split()
    assert cells[:4] == ["zero-agent", "‡", "1", "1"] and "0/1" in cells
    cells = cells[1:]  # n = 1, failed = 1, stable 0 of 1
    assert set(cells[3:11]) == {"—"}  # no cost, ratio or margin of any kind


def test_an_unstable_controller_is_stored_with_no_margins(tmp_path):
    p = problems.get("doyle")
    zero = Controller(AK=np.zeros((0, 0)), BK=np.zeros((0, 1)), CK=np.zeros((1, 0)), DK=[[0.0]], dt=p.Ts)
    row = submit("doyle", zero, name="open-loop", db=tmp_path / "db.sqlite")
    assert row["stable"] is False and row["status"] == "failed" and row["cost"] == math.inf
    assert math.isnan(row["m_d"]) and math.isnan(row["gain_margin_high"]) and row["alpha_loop"] == []
    assert row["error"].startswith("closed loop unstable: spectral radius")


class StatefulLqg:
    """The LQG controller as a plain obs -> action callable holding its own state (reset per episode)."""

    def __init__(self, K: Controller) -> None:
        self.K = K
        self.z = np.zeros(K.order)

    def reset(self) -> None:
        self.z = np.zeros(self.K.order)

    def __call__(self, y: np.ndarray) -> np.ndarray:
        u = self.K.CK @ self.z + self.K.DK @ y
        self.z = self.K.AK @ self.z + self.K.BK @ y
        return u


def test_a_stateful_callable_matches_the_batch_policy_and_the_exact_cost(tmp_path):
    """One deep copy per episode: the per-step callable simulates the same loop as the batch form."""
    p = problems.get("flexible")
    K = lqg_solution(p).controller
    sim = {"episodes": 8, "steps": 800, "burn_in": 400, "max_delay": 3, "tol": 0.05}
    row = submit(p, policy=StatefulLqg(K), name="lqg-as-policy", db=tmp_path / "db.sqlite", simulation=sim)
    batch = estimate_margins(p, LinearBatchPolicy(K), seed=0, **sim)
    assert row["cost"] == pytest.approx(batch.cost, rel=1e-9)  # same noise, same loop; rounding order differs
    exact = score(p, K)
    # deterministic seed; 2 half-widths of a 95% interval is about a 99.5% level
    assert abs(row["cost"] - exact.cost) <= 2 * row["cost_mc_halfwidth"]
    assert row["gain_margin_high"] == pytest.approx(exact.gain_margin_high, rel=0.05)  # tol 5% + finite horizon


def test_a_policy_on_the_normalised_spaces_is_scored_as_in_the_gymnasium_environment(tmp_path):
    """A normalised-space policy a = K(sigma_y obs) / action_scale is the raw policy K: the same estimate."""
    p = problems.get("flexible")
    K = lqg_solution(p).controller
    s = lqg_scales(p)
    action_scale = 10 * s.sigma_u

    class Normalised(StatefulLqg):
        def __call__(self, obs: np.ndarray) -> np.ndarray:
            return super().__call__(obs * s.sigma_y) / action_scale

    sim = {"episodes": 4, "steps": 400, "burn_in": 200, "max_delay": 2, "tol": 0.1}
    raw = submit(p, policy=StatefulLqg(K), name="raw", db=tmp_path / "db.sqlite", simulation=sim)
    norm = submit(p, policy=Normalised(K), name="norm", db=tmp_path / "db.sqlite", simulation=sim, spaces="normalised")
    assert norm["cost"] == pytest.approx(raw["cost"], rel=1e-9)
    assert norm["info"]["spaces"] == "normalised"


def test_python_api_and_its_errors(agents, tmp_path):
    p = problems.get("doyle")
    K = lqg_solution(p).controller
    db = tmp_path / "db.sqlite"
    row = submit("doyle", K.to_statespace(), name="from-ss", db=db, params={"b": 0.2}, seed=3, split_by=("b",))
    assert row["method_id"] == "from-ss[b=0.2]" and row["seed"] == 3
    # Lyapunov cost against the two-Riccati closed form: they agree to ~1e-11 on Doyle's large numbers
    assert row["cost_ratio"] == pytest.approx(1, rel=1e-9)
    assert row["series"] == {"label": "from-ss (b=0.2)", "style": "points", "split": {"b": 0.2}, "reference": False}
    with pytest.raises(InvalidDataError, match="no controller file"):
        score_files(p, [], name="x", db=db)
    with pytest.raises(InvalidDataError, match="registered method"):
        submit(p, K, name="lqg", db=db)
    with pytest.raises(InvalidDataError, match="exactly one"):
        submit(p, name="both", db=db)
    with pytest.raises(InvalidDataError) as err:
        submit(p, policy=f"{agents}:no_such_thing", name="x", db=db)
    assert err.value.field == "--policy" and "no attribute" in err.value.reason
    with pytest.raises(InvalidDataError) as err:
        submit(p, policy="no_such_module_xyz:policy", name="x", db=db)
    assert "cannot import" in err.value.reason and "\n" not in str(err.value)
    with pytest.raises(InvalidDataError) as err:
        submit("flexible", policy=f"{agents}:broken", name="x", db=db, simulation={"episodes": 2, "steps": 4})
    assert "raised RuntimeError in simulation: agent exploded" in str(err.value)
    with pytest.raises(InvalidDataError) as err:
        submit(p, K, name="x", db=db, params={"b": 1}, split_by=("q",))
    assert err.value.field == "--split-by"
    with Store(db) as store:
        assert store.count() == 1  # only the first submission was stored


def test_table_marks_means_of_estimates_and_bounds():
    """Two estimated seeds: means carry ``≈``; a mean over values of which one is a lower bound is a lower
    bound (``≥``); the interval is shown for a single row only."""

    base = {"problem": "flexible", "method": "agent", "method_id": "agent", "params": {}, "status": "ok",
            "stable": True, "estimated": True, "lqg_cost": 2.0, "m_d": math.nan, "alpha": math.nan}
    rows = [dict(base, seed=0, cost=1.0, cost_ratio=0.5, cost_ci_low=0.9, cost_ci_high=1.1, gain_margin_low=0.5,
                 gain_margin_high=10.0, delay_margin_steps=3, bounds={"gain_margin_high": ">="}),
            dict(base, seed=1, cost=3.0, cost_ratio=1.5, cost_ci_low=2.9, cost_ci_high=3.1, gain_margin_low=0.3,
                 gain_margin_high=4.0, delay_margin_steps=5, bounds={})]
    (line,) = problem_table(rows)
    cells = dict(zip(table_headers(rows), line))
    assert cells["cost"] == "≈2 ± 1.41" and cells["cost ratio"] == "≈1 ± 0.707"  # sample std of 1 and 3: sqrt(2)
    assert cells["gain margins"] == "[≈0.4, ≥ 7]" and cells["delay margin (samples)"] == "≈4 ± 1.41"
    assert cells["m_d"] == "—" and cells["disk gain range"] == "—"
    (single,) = problem_table(rows[:1])
    assert dict(zip(table_headers(rows[:1]), single))["cost ratio"] == "≈0.5 [0.45, 0.55]"
