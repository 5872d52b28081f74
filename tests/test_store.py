"""Results store: round trips (inf, nan, JSON params, controllers), validation, schema upgrade, WAL."""

from __future__ import annotations

import math
import sqlite3

import numpy as np
import pytest

import problems
from bench import Controller, score
from bench.harness.provenance import FIELDS, collect
from bench.harness.runner import Cell, run_cell
from bench.harness.store import COLUMNS, Store
from bench.kernel.errors import InvalidDataError
from bench.kernel.lqg_solution import lqg_solution
from bench.report.document import write_report
from bench.report.export import export_text
from bench.report.tables import MULTILOOP_HEADER, problem_table, table_headers


def _row(**extra):
    row = {"cell_id": "c1", "problem": "doyle", "method": "m", "method_id": "m[b=0.1]",
           "params": {"b": 0.1, "poles": (0.5, 0.25), "name": "x", "flag": True}, "seed": 3, "status": "ok"}
    row.update(extra)
    return row


def test_inf_nan_params_controller_round_trip(tmp_path):
    ctrl = lqg_solution(problems.get("doyle")).controller
    row = _row(cost=math.inf, cost_ratio=-math.inf, alpha=math.nan, m_d=1.0006531567354682,
               alpha_loop=[math.inf, 0.5, math.nan], stable=True, controller=ctrl.to_dict(),
               info={"theta": np.array([1.5, -2.0]), "n": np.int64(7)}, converged=False, iterations=4,
               synthesis_time=0.25, **collect())
    with Store(tmp_path / "r.sqlite") as store:
        store.write(row)
    with Store(tmp_path / "r.sqlite") as store:  # reopened: data is on disk
        (back,) = store.rows()
    assert back["cost"] == math.inf and back["cost_ratio"] == -math.inf
    assert math.isnan(back["alpha"])
    assert back["m_d"] == 1.0006531567354682  # REAL keeps all 53 bits
    assert back["alpha_loop"][:2] == [math.inf, 0.5] and math.isnan(back["alpha_loop"][2])
    assert back["params"] == {"b": 0.1, "poles": [0.5, 0.25], "name": "x", "flag": True}
    assert back["info"] == {"theta": [1.5, -2.0], "n": 7}
    assert back["stable"] is True and back["converged"] is False and back["iterations"] == 4
    assert back["seed"] == 3 and back["method_id"] == "m[b=0.1]"
    rebuilt = Controller.from_dict(back["controller"])
    for name in ("AK", "BK", "CK", "DK"):
        np.testing.assert_array_equal(getattr(rebuilt, name), getattr(ctrl, name))  # exact: JSON floats round-trip
    assert rebuilt.dt == ctrl.dt
    assert {k: back[k] for k in FIELDS} == {k: row[k] for k in FIELDS}


def test_unscored_row_defaults(tmp_path):
    with Store(tmp_path / "r.sqlite") as store:
        store.write(_row(status="failed", error="ValueError: x"))
        (back,) = store.rows()
    assert back["stable"] is None and back["alpha_loop"] == [] and back["controller"] is None
    assert math.isnan(back["cost"]) and back["info"] == {} and back["error"] == "ValueError: x"


def test_required_keys_cover_the_documented_row_format(tmp_path):
    """A real cell's row has every key figure/report code relies on."""
    row = run_cell(Cell("doyle", "lqg", {}, 0))
    with Store(tmp_path / "r.sqlite") as store:
        store.write(row)
        (back,) = store.rows()
    required = ("problem method method_id params seed status error stable cost cost_ratio alpha m_d "
                "disk_gain_low disk_gain_high disk_phase_margin_deg alpha_loop gain_margin_low gain_margin_high "
                "phase_margin_deg synthesis_time iterations evaluations converged info controller").split()
    assert set(required) <= set(back)
    expected = score(problems.get("doyle"), Controller.from_dict(back["controller"])).to_dict()
    for key in ("cost", "alpha", "m_d", "gain_margin_low", "gain_margin_high", "phase_margin_deg"):
        assert back[key] == expected[key]
    assert back["alpha_loop"] == expected["alpha_loop"]


def test_filters_replace_and_validation(tmp_path):
    with Store(tmp_path / "r.sqlite") as store:
        store.write(_row())
        store.write(_row(cell_id="c2", problem="flexible", method="lqg"))
        store.write(_row(status="failed"))  # same cell id replaces
        assert store.count() == 2
        assert [r["problem"] for r in store.rows(problem="flexible")] == ["flexible"]
        assert [r["cell_id"] for r in store.rows(method=["m"])] == ["c1"]
        assert store.rows(problem=[]) == []
        assert store.cell_ids(("failed",)) == {"c1"}
        with pytest.raises(InvalidDataError, match="row.status"):
            store.write(_row(status="weird"))
        with pytest.raises(InvalidDataError, match="unknown columns"):
            store.write(_row(bogus=1))
        with pytest.raises(InvalidDataError, match="row.cell_id"):
            store.write(_row(cell_id=""))
        assert store.count() == 2  # failed writes left nothing behind
        mode = store._conn.execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_old_schema_gains_new_columns(tmp_path):
    path = tmp_path / "old.sqlite"
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE results (cell_id TEXT PRIMARY KEY, problem TEXT, method TEXT, status TEXT)")
    con.execute("INSERT INTO results VALUES ('a', 'doyle', 'lqg', 'ok')")
    con.commit()
    con.close()
    with Store(path) as store:
        (row,) = store.rows()
        assert set(name for name, _ in COLUMNS) <= set(row)
        assert math.isnan(row["cost"])
        assert row["problem_order"] is None  # unknown in a store written before the column existed


def test_problem_order_round_trips_as_an_int(tmp_path):
    with Store(tmp_path / "db.sqlite") as store:
        store.write({"cell_id": "a", "problem": "doyle", "method": "lqg", "status": "ok", "problem_order": 2})
        store.write({"cell_id": "b", "problem": "doyle", "method": "lqg", "status": "failed"})
        orders = {r["cell_id"]: r["problem_order"] for r in store.rows()}
    assert orders == {"a": 2, "b": None} and type(orders["a"]) is int


def test_bad_paths_name_the_option(tmp_path):
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(InvalidDataError, match="--db"):
        Store(junk)
    with pytest.raises(InvalidDataError, match="--db"):
        Store(tmp_path)
    with pytest.raises(InvalidDataError, match="--db"):
        Store(tmp_path / "missing" / "db.sqlite")


def test_rows_by_many_cell_ids(tmp_path):
    with Store(tmp_path / "r.sqlite") as store:
        for i in range(620):
            store.write(_row(cell_id=f"c{i}"))
        wanted = [f"c{i}" for i in range(0, 1200, 2)]  # 600 ids, half of them not stored
        assert {r["cell_id"] for r in store.rows(cell_ids=wanted)} == {f"c{i}" for i in range(0, 620, 2)}
        assert [r["cell_id"] for r in store.rows(cell_ids=["c3", "c5"])] == ["c3", "c5"]


def test_multiloop_bounds_are_stored_exported_and_reported_and_old_rows_still_load(tmp_path):
    # A row of a two-input plant stored before the multiloop bounds existed (only the old score
    # columns), then a row scored now.
    path = tmp_path / "old.sqlite"
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE results (cell_id TEXT PRIMARY KEY, problem TEXT, method TEXT, method_id TEXT, "
                "status TEXT, stable INTEGER, alpha REAL, m_d REAL, alpha_loop TEXT)")
    con.execute("INSERT INTO results VALUES ('old', 'distillation', 'lqg', 'lqg', 'ok', 1, 1.35, 8.4, '[1.6, 1.7]')")
    con.commit()
    con.close()
    p = problems.get("distillation")
    s = score(p, lqg_solution(p).controller)
    with Store(path) as store:
        store.write({"cell_id": "new", "problem": "distillation", "method": "ltr", "method_id": "ltr",
                     "status": "ok", **s.to_dict()})
        rows = {r["cell_id"]: r for r in store.rows()}
    assert math.isnan(rows["old"]["alpha_multiloop_low"]) and math.isnan(rows["old"]["alpha_multiloop_high"])
    assert rows["new"]["alpha_multiloop_low"] == s.alpha_multiloop_low == s.alpha
    assert rows["new"]["alpha_multiloop_high"] == s.alpha_multiloop_high >= s.alpha
    # Export: both keys, null (csv: empty) for the old row.
    lines = export_text(list(rows.values()), "jsonl").splitlines()
    assert all('"alpha_multiloop_low"' in x and '"alpha_multiloop_high"' in x for x in lines)
    assert '"alpha_multiloop_low": null' in [x for x in lines if '"old"' in x][0]
    header = export_text(list(rows.values()), "csv").splitlines()[0].split(",")
    assert {"alpha_multiloop_low", "alpha_multiloop_high"} <= set(header)
    # Report: the column appears for the two-input plant, "—" for the old row, both bounds for the new one.
    headers = table_headers(list(rows.values()))
    assert MULTILOOP_HEADER in headers
    cells = {line[0]: dict(zip(headers, line))[MULTILOOP_HEADER] for line in problem_table(list(rows.values()))}
    assert cells["lqg"] == "—"
    assert cells["ltr"] == f"[{s.alpha_multiloop_low:.7g}, {s.alpha_multiloop_high:.7g}]"
    report = write_report(list(rows.values()), tmp_path / "results.md").read_text(encoding="utf-8")
    assert MULTILOOP_HEADER in report and "## Results by problem" in report
    # A one-input plant's table has no such column.
    assert MULTILOOP_HEADER not in table_headers([{"problem": "doyle", "status": "ok", "alpha_loop": [0.1]}])
