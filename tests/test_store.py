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


# --------------------------------------------------------------------------- faults
def _stored(tmp_path, n=3):
    path = tmp_path / "r.sqlite"
    with Store(path) as store:
        store.write_many(_row(cell_id=f"c{i}", seed=i, status="ok" if i else "failed", error=None if i else "x",
                              info={"pad": "p" * 2000}) for i in range(n))
    return path


def test_a_read_only_store_reads_and_writes_nothing(tmp_path):
    path = _stored(tmp_path)
    before = (path.read_bytes(), path.stat().st_mtime_ns)
    with Store(path, readonly=True) as store:
        assert store.count() == 3 and len(store.rows(statuses=["ok"])) == 2
        with pytest.raises(InvalidDataError, match="read-only"):
            store.write(_row(cell_id="new"))
        with pytest.raises(sqlite3.OperationalError, match="readonly"):
            store._conn.execute("DELETE FROM results")  # the connection itself refuses writes (mode=ro)
    assert (path.read_bytes(), path.stat().st_mtime_ns) == before
    wal = tmp_path / "r.sqlite-wal"  # SQLite's WAL index may be created beside the file, never written to
    assert not wal.exists() or wal.stat().st_size == 0


def test_a_read_only_store_falls_back_to_immutable_where_sqlite_cannot_create_its_wal_index(tmp_path, monkeypatch):
    """In a folder it may not write, SQLite cannot open a WAL file with mode=ro ("attempt to write a readonly
    database"); the store then opens it immutable. Root ignores permissions, so the refusal is simulated."""
    path = _stored(tmp_path)
    real = sqlite3.connect
    tried = []

    class Refusing:
        def __init__(self, conn):
            self.conn = conn

        def execute(self, *args):
            raise sqlite3.OperationalError("attempt to write a readonly database")

        def close(self):
            self.conn.close()

    def connect(target, *args, **kwargs):
        tried.append(target)
        conn = real(target, *args, **kwargs)
        return conn if "immutable=1" in target else Refusing(conn)

    monkeypatch.setattr(sqlite3, "connect", connect)
    with Store(path, readonly=True) as store:
        assert store.count() == 3
    assert [t.endswith("?mode=ro") for t in tried] == [True, False] and tried[1].endswith("&immutable=1")


def test_a_damaged_or_foreign_file_is_one_clear_error(tmp_path):
    from bench.harness.store import StoreError

    path = _stored(tmp_path, n=40)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 4096] = b"\xff" * 4096
    path.write_bytes(bytes(data))
    for readonly in (True, False):
        with pytest.raises(StoreError) as info:
            with Store(path, readonly=readonly) as store:
                store.check()
        message = str(info.value)
        assert message.startswith(f"--db: results file {str(path)!r} is damaged (") and "\n" not in message
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database" * 100)
    with pytest.raises(StoreError, match="is damaged \\(file is not a database\\)"):
        Store(junk, readonly=True)
    other = tmp_path / "other.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(StoreError, match="without a 'results' table"):
        Store(other, readonly=True)
    with pytest.raises(InvalidDataError, match="no results file"):
        Store(tmp_path / "missing.sqlite", readonly=True)


def test_filters_by_method_id_status_seed_and_delete(tmp_path):
    path = _stored(tmp_path, n=4)
    with Store(path) as store:
        assert len(store.rows(method="m[b=0.1]")) == 4 and len(store.rows(method="m")) == 4
        assert store.rows(method="m[b=0.2]") == []
        assert [r["seed"] for r in store.rows(seeds=[0, 2])] == [0, 2]
        assert [r["cell_id"] for r in store.rows(statuses=["failed"])] == ["c0"]
        assert store.distinct("problem", "status") == {"problem": {"doyle"}, "status": {"ok", "failed"}}
        assert store.delete(statuses=["ok"], seeds=[1, 2, 9]) == 2
        assert sorted(store.cell_ids()) == ["c0", "c3"]


def test_claims_exclude_stored_and_live_cells_and_expire(tmp_path, monkeypatch):
    import bench.harness.store as store_module

    path = _stored(tmp_path, n=2)  # c0 failed, c1 ok
    with Store(path) as store:
        first = store.claim(["c0", "c1", "n1", "n2"], "A")
        assert first.cell_ids == ["n1", "n2"] and first.held == {}
        assert store.claim(["c0"], "R", replace=("failed", "timeout")).cell_ids == ["c0"]
        second = store.claim(["n1", "n2", "n3"], "B")
        assert second.cell_ids == ["n3"] and sum(second.held.values()) == 2
        store.write(_row(cell_id="n1"), release="A")  # the row and the release of its claim: one transaction
        assert "n1" not in store.claims() and store.claims()["n2"] == "A"
        # A owner on this host whose process is gone (kill -9): its claims are taken over at once.
        store._conn.execute("UPDATE claims SET pid = ? WHERE owner = 'A'", [2**22 + 12345])
        assert store.claim(["n2"], "C").cell_ids == ["n2"]
        # An owner whose heartbeat stopped: stale after STALE_S.
        store._conn.execute("UPDATE claims SET heartbeat = heartbeat - ? WHERE owner = 'C'",
                            [store_module.STALE_S + 1])
        assert store.claim(["n2"], "D").cell_ids == ["n2"]
        store.touch("D")
        assert store.claim(["n2"], "E").cell_ids == []
        store.release("D")
        assert store.claim(["n2"], "E").cell_ids == ["n2"]
