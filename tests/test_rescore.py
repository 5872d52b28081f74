"""``python -m bench rescore``: stored controllers scored again by the current scorer, methods not rerun."""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest

import methods
import problems
from bench import Controller, score
from bench.cli import main
from bench.harness import rescore as rescore_module
from bench.harness import runner as runner_module
from bench.harness.rescore import SCORE_FIELDS, rescore
from bench.harness.runner import SUPPORT_COLUMNS
from bench.harness.store import TABLE, Store
from bench.harness.submit import controller_row
from bench.kernel.lqg_solution import lqg_solution
from bench.kernel.scoring import SCORER_VERSION, Scores, lqg_reference


@pytest.fixture
def db(tmp_path: Path) -> Path:
    """lqg on doyle and boeing747-lateral, ltr on doyle, and a user's unstable controller."""
    path = tmp_path / "r.sqlite"
    assert main(["run", "--db", str(path), "--problems", "doyle,boeing747-lateral", "--methods", "lqg,ltr",
                 "--param", "q=0,10", "--jobs", "1", "--quiet"]) == 0
    p = problems.get("doyle")
    unstable = Controller(AK=[[0.0]], BK=[[1.0]], CK=[[50.0]], dt=p.Ts)
    with Store(path) as store:
        store.write(controller_row(p, unstable, name="mine", params={}, seed=0, source="test"))
    return path


def _strip(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in ("score_time", "scorer_version")}


def _forget(path: Path, *columns: str) -> None:
    """Make every row look as if written before ``columns`` existed (NULL) and before versions were recorded."""
    con = sqlite3.connect(path)
    with con:
        con.execute(f"UPDATE {TABLE} SET {', '.join(f'{c} = NULL' for c in (*columns, 'scorer_version'))}")
    con.close()


def test_rows_from_before_a_score_gain_it_and_keep_every_other_column(db, capsys):
    with Store(db) as store:
        before = {r["cell_id"]: r for r in store.rows()}
    _forget(db, "disk_margin_freq", "phase_margin_freq")
    with Store(db) as store:
        assert all(math.isnan(r["disk_margin_freq"]) and r["scorer_version"] is None for r in store.rows())
    assert main(["rescore", "--db", str(db)]) == 0
    err = capsys.readouterr().err
    assert f"rescored {len(before)} rows with scorer version {SCORER_VERSION}" in err
    with Store(db) as store:
        after = {r["cell_id"]: r for r in store.rows()}
    assert set(after) == set(before)
    for cid, row in after.items():
        assert row["scorer_version"] == SCORER_VERSION
        old, new = _strip(before[cid]), _strip(row)
        assert set(old) == set(new)
        # Scores are deterministic: every column (the forgotten ones included) as first stored.
        for key in old:
            a, b = old[key], new[key]
            same = a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))
            assert same, (row["method_id"], key, a, b)


def test_a_changed_scorer_changes_only_scores(db, monkeypatch):
    real = rescore_module.score_columns

    def shifted(problem, controller, levels=None):  # a "new scorer" that reports 10% more cost
        out = real(problem, controller, levels)
        out["cost"] = out["cost"] * 1.1
        return out

    monkeypatch.setattr(rescore_module, "score_columns", shifted)
    with Store(db) as store:
        before = {r["cell_id"]: r for r in store.rows()}
        result = rescore(store, methods=["lqg"])
        after = {r["cell_id"]: r for r in store.rows()}
    lqg = [c for c, r in before.items() if r["method"] == "lqg"]
    assert result.rescored == len(lqg) == 2 and result.rows_changed == 2 and result.changed == {"cost": 2}
    for cid in lqg:
        assert after[cid]["cost"] == pytest.approx(before[cid]["cost"] * 1.1, rel=1e-14)
        for key in ("controller", "synthesis_time", "info", "solver_status", "command", "cost_ratio"):
            assert after[cid][key] == before[cid][key]
    for cid in set(before) - set(lqg):
        assert after[cid] == before[cid]  # outside the filter: untouched


def test_rows_whose_verdict_or_margin_moved_are_listed(db, capsys):
    """A stored margin off by 1e-6 and a stored verdict flipped come back as the scorer's, and both rows
    are listed with the old and new values; a move below LISTED_CHANGE (1e-10) and a column the row did
    not have yet are not listed."""
    con = sqlite3.connect(db)
    with con:
        con.execute(f"UPDATE {TABLE} SET alpha = alpha * (1 + 1e-6) WHERE method = 'lqg' AND problem = 'doyle'")
        con.execute(f"UPDATE {TABLE} SET m_d = m_d * (1 + 1e-12) WHERE method = 'ltr'")
        con.execute(f"UPDATE {TABLE} SET stable = 0, status = 'failed' WHERE problem = 'boeing747-lateral' "
                    "AND method = 'lqg'")
        con.execute(f"UPDATE {TABLE} SET minimal_order = NULL")
    con.close()
    assert main(["rescore", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    lines = [ln.strip() for ln in out.splitlines()]
    assert lines[0] == "2 rows whose verdict or a margin moved (beyond 1e-10 relative):"
    listed = sorted(lines[1:])
    assert len(listed) == 2
    assert listed[0].startswith("boeing747-lateral lqg seed=0: status failed -> ok; stable False -> True")
    assert listed[1].startswith("doyle lqg seed=0: alpha ") and "->" in listed[1]
    with Store(db) as store:
        assert all(isinstance(r["minimal_order"], int) for r in store.rows() if r["controller"])


def test_an_unstable_users_row_stays_without_margins(db):
    with Store(db) as store:
        rescore(store, methods=["mine"])
        (row,) = store.rows(method="mine")
    assert row["status"] == "failed" and row["stable"] is False and math.isnan(row["m_d"])
    assert "unstable" in row["error"]


def test_rescored_values_are_the_scorers(db):
    _forget(db, "cost", "alpha")
    with Store(db) as store:
        rescore(store, problems=["boeing747-lateral"])
        (row,) = [r for r in store.rows(problem="boeing747-lateral") if r["method"] == "lqg"]
    p = problems.get("boeing747-lateral")
    s = score(p, lqg_solution(p).controller)
    assert row["cost"] == s.cost and row["alpha"] == s.alpha
    assert np.isfinite(row["lqg_cost"]) and row["problem_order"] == p.n_states


def test_rows_without_a_controller_get_the_current_reference(db):
    with Store(db) as store:
        store.write({"cell_id": "x", "problem": "doyle", "method": "lqg", "method_id": "lqg", "params": {}, "seed": 9,
                     "status": "failed", "error": "boom", "lqg_cost": 1.0, "lqg_m_d": 1.0})
        result = rescore(store)
        (row,) = [r for r in store.rows(problem="doyle") if r["cell_id"] == "x"]
    ref = lqg_reference(problems.get("doyle"))
    assert result.references_refreshed == 1 and result.skipped["no controller stored"] == 1
    assert row["lqg_cost"] == ref.cost and row["lqg_m_d"] == ref.m_d
    assert row["status"] == "failed" and row["error"] == "boom" and row["controller"] is None


def test_rows_that_cannot_be_rescored_are_left_and_counted(db, monkeypatch):
    real_get = problems.get
    monkeypatch.setattr(rescore_module.problem_registry, "get",
                        lambda name: (_ for _ in ()).throw(KeyError("gone")) if name == "doyle" else real_get(name))
    with Store(db) as store:
        before = store.rows(problem="doyle")
        result = rescore(store)
        assert store.rows(problem="doyle") == before
    assert sum(n for reason, n in result.skipped.items() if "'doyle' does not load" in reason) == len(before)


def test_rows_trained_against_perturbations_gain_support_scores(tmp_path, capsys):
    path = tmp_path / "rl.sqlite"
    assert main(["run", "--db", str(path), "--problems", "flexible", "--methods", "rl-search", "--param", "b=0,0.2",
                 "--param", "n_init=200", "--param", "n_steps=20", "--seeds", "0", "--jobs", "1", "--quiet"]) == 0
    with Store(path) as store:
        rows = {r["params"]["b"]: r for r in store.rows()}
    assert rows[0.0]["support_level"] is None and math.isnan(rows[0.0]["cost_expected"])
    trained = rows[0.2]
    assert trained["controller"] and trained["support_level"] == [0.2]
    assert trained["stable_over_support"] is False or trained["support_certificate"] == "exact gain margins"
    _forget(path, *SUPPORT_COLUMNS)  # as if stored before these scores existed
    assert main(["rescore", "--db", str(path)]) == 0
    with Store(path) as store:
        again = {r["params"]["b"]: r for r in store.rows()}
    for key in SUPPORT_COLUMNS:
        assert again[0.2][key] == trained[key] or (math.isnan(trained[key]) and math.isnan(again[0.2][key]))
    # Asked for at another level: every row, the untrained one included.
    assert main(["rescore", "--db", str(path), "--support-level", "0.05"]) == 0
    with Store(path) as store:
        levels = [r["support_level"] for r in store.rows()]
    assert levels == [[0.05], [0.05]]
    capsys.readouterr()


def test_support_level_of_a_users_controller(tmp_path, capsys):
    p = problems.get("doyle")
    K = lqg_solution(p).controller
    f = tmp_path / "k.json"
    f.write_text(json.dumps(K.to_dict()))
    db = tmp_path / "u.sqlite"
    assert main(["score", "--db", str(db), "--problem", "doyle", "--name", "mine", str(f), "--support-level", "0.1"]) == 0
    with Store(db) as store:
        (row,) = store.rows()
    # LQG's gain margins on Doyle are [0.980, 1.0007]: unstable somewhere on [0.9, 1.1].
    assert row["stable_over_support"] is False and row["cost_expected"] == math.inf
    with pytest.raises(SystemExit) as stop:  # argparse's usage error
        main(["score", "--db", str(db), "--problem", "doyle", "--name", "mine", str(f), "--support-level", "1.5"])
    assert stop.value.code == 2
    assert "--support-level" in capsys.readouterr().err


def test_score_fields_cover_every_scores_field():
    assert set(Scores.__dataclass_fields__) <= set(SCORE_FIELDS)


def test_a_failing_support_score_keeps_the_nominal_scores(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("quadrature broke")

    monkeypatch.setattr(runner_module, "support_scores", broken)
    p = problems.get("doyle")
    out = runner_module.score_columns(p, lqg_solution(p).controller, 0.2)
    assert out["status"] == "ok" and out["cost"] == score(p, lqg_solution(p).controller).cost
    assert out["cost_expected"] is None and "quadrature broke" in out["support_certificate"]


def test_rescore_gives_rows_stored_with_a_bare_id_their_full_method_id(tmp_path):
    params = runner_module.resolve(methods.get("ltr"), "doyle")  # what a run stores: every parameter
    rows = [runner_module.run_cell(runner_module.Cell("doyle", "ltr", params, 0, "ltr")),
            runner_module.run_cell(runner_module.Cell("doyle", "t-none", {}, 0))]  # not a registered method
    assert rows[0]["method_id"] == "ltr" and rows[1]["status"] == "failed"
    with Store(tmp_path / "r.sqlite") as store:
        store.write_many(rows)
        result = rescore(store)
        ids = {r["method"]: r["method_id"] for r in store.rows()}
    assert ids == {"ltr": "ltr[form=delayed,q=10]", "t-none": "t-none"} and result.relabelled == 1


def test_a_stored_empty_sequence_equals_its_declared_default():
    """A run stores parameters as JSON, so a default ``()`` comes back as ``[]``: the id leaves it out."""
    method = methods.get("rl-robust")
    defaults = method.resolve(runner_module.problem_settings("AC1", method))
    stored = json.loads(json.dumps({**defaults, "m_d_factor": 1.1}))
    assert stored["box_high"] == [] and defaults["box_high"] == ()
    assert runner_module.labelled_id(method, stored, defaults) == "rl-robust[m_d_factor=1.1,oracle=exact]"
