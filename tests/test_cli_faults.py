"""The command line under faults and in daily use: failures in sight, tables that fit, filters, dry runs,
deleting rows, damaged and read-only files, a closed output, and two runs on one file."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_cli import _run
from test_runner import REPO, harness_plugin, make_test_plugin  # noqa: F401 - fixture

import problems
from bench.cli import EXIT_PIPE, main
from bench.harness.store import Store, StoreError
from bench.kernel.lqg_solution import lqg_solution
from bench.report.tables import TERMINAL_WIDTH


@pytest.fixture
def db(tmp_path: Path, harness_plugin) -> Path:  # noqa: F811
    """lqg (ok), t-unstable (failed), t-boom (failed), t-mimo-only (skipped), ltr at two q, on doyle."""
    path = tmp_path / "r.sqlite"
    assert main(["run", "--db", str(path), "--problems", "doyle", "--methods", "lqg,t-unstable,t-boom,t-mimo-only,ltr",
                 "--param", "q=1,10", "--jobs", "1", "--quiet"]) == 0
    return path


def test_a_run_ends_with_the_failures_and_the_retry_hint(tmp_path, harness_plugin, capsys):  # noqa: F811
    rc, out, err = _run(capsys, "run", "--db", str(tmp_path / "r.sqlite"), "--problems", "doyle", "--methods",
                        "lqg,t-boom,t-unstable", "--jobs", "1")
    assert rc == 0
    assert "2 of these 3 rows failed or timed out, per method (first line of each error):" in err
    assert "  t-boom: 1 rows (1 solver failed)\n      1x  ValueError: boom from t-boom" in err
    assert "t-unstable: 1 rows (1 solver failed)\n      1x  closed loop unstable: spectral radius 1.1052" in err
    assert "python -m bench show --failed" in err and "--retry-failed" in err
    rc, out, err = _run(capsys, "run", "--db", str(tmp_path / "r.sqlite"), "--problems", "doyle", "--methods",
                        "lqg,t-boom,t-unstable", "--jobs", "1")
    assert "2 of the stored cells failed or timed out and are not rerun (add --retry-failed" in err


def test_show_failed_lists_every_row_that_is_not_ok_with_its_error(db, capsys):
    rc, out, _ = _run(capsys, "show", "--db", str(db), "--failed")
    assert rc == 0
    assert out.startswith("== doyle (2 failed, 1 skipped)")
    assert "t-boom  seed=0  failed" in out and "    ValueError: boom from t-boom" in out
    assert "t-mimo-only  seed=0  skipped" in out and "needs >= 2 inputs" in out
    assert "lqg" not in out and max(map(len, out.splitlines())) <= TERMINAL_WIDTH
    rc, out, _ = _run(capsys, "show", "--db", str(db), "--failed", "--format", "csv")
    records = list(csv.DictReader(io.StringIO(out)))
    assert sorted(r["method_id"] for r in records) == ["t-boom", "t-mimo-only", "t-unstable"]
    assert next(r for r in records if r["method_id"] == "t-boom")["error"] == "ValueError: boom from t-boom"


def test_tables_fit_100_columns_label_every_row_and_take_columns_and_formats(db, capsys):
    rc, out, _ = _run(capsys, "show", "--db", str(db))
    lines = out.splitlines()
    assert max(map(len, lines)) <= TERMINAL_WIDTH
    assert lines[2].split() == ["method", "n", "failed", "J/J_LQG", "m_d", "disk", "PM°", "stable", "time", "(s)"]
    labels = [ln.split()[0] for ln in lines[4:] if ln and not ln.startswith(" ") and not ln.startswith("†")]
    assert "ltr[form=delayed,q=1]" in labels and "ltr[form=delayed,q=10]" in labels  # q=10 is ltr's default
    rc, out, _ = _run(capsys, "show", "--db", str(db), "--columns", "cost,alpha,n", "--format", "md",
                      "--methods", "ltr[form=delayed,q=10],lqg")
    assert "| method | cost | alpha | n |" in out and "| lqg | 137316 |" in out and "q=1]" not in out
    rc, out, _ = _run(capsys, "show", "--db", str(db), "--format", "csv", "--columns", "n,m_d")
    records = list(csv.DictReader(io.StringIO(out)))
    assert records[0].keys() == {"problem", "method", "n", "m_d"} and records[0]["method"] == "lqg"
    assert main(["show", "--db", str(db), "--columns", "nope"]) == 2
    assert "unknown column (--columns) 'nope'" in capsys.readouterr().err


def test_a_long_method_id_wraps_inside_its_column():
    from bench.report.tables import text_table

    body = [["structured-frontier[form=delayed,m_d_factor=1.25,n_freq=256]", "5", "1.652 ± 0.01"]]
    text = text_table(("method", "n", "J/J_LQG"), body, width=40)
    assert max(map(len, text.splitlines())) <= 40
    assert text.splitlines()[2:] == ["structured-frontier[     5  1.652 ± 0.01",
                                     "  form=delayed,", "  m_d_factor=1.25,", "  n_freq=256]"]


def test_filters_that_match_nothing_or_name_nothing_say_so(db, capsys):
    rc, _, err = _run(capsys, "show", "--db", str(db), "--problems", "typo")
    assert rc == 2 and "unknown problem (--problems) 'typo'; known:" in err
    rc, _, err = _run(capsys, "show", "--db", str(db), "--problems", "flexible")
    assert rc == 0 and "no stored rows match these filters (6 rows in" in err
    rc, _, err = _run(capsys, "show", "--db", str(db), "--status", "done")
    assert rc == 2 and "unknown status (--status) 'done'" in err


def test_dry_run_lists_the_cells_and_computes_none(db, capsys):
    before = Store(db, readonly=True).count()
    rc, out, err = _run(capsys, "run", "--db", str(db), "--problems", "doyle", "--methods", "lqg,ltr,t-boom",
                        "--param", "q=1,100", "--dry-run", "--retry-failed")
    assert rc == 0 and "4 cells selected, 2 already stored, 2 would run (dry run" in err
    assert [ln.split() for ln in out.splitlines()[2:]] == [["doyle", "ltr[form=delayed,q=100]", "0", "new"],
                                                           ["doyle", "t-boom", "0", "recompute", "(failed)"]]
    assert Store(db, readonly=True).count() == before


def test_delete_counts_first_and_deletes_with_yes(db, capsys):
    rc, _, err = _run(capsys, "delete", "--db", str(db), "--methods", "ltr")
    assert rc == 1 and "would delete 2 of 6 rows" in err and "add --yes" in err
    assert Store(db, readonly=True).count() == 6
    rc, _, err = _run(capsys, "delete", "--db", str(db), "--status", "failed,skipped", "--yes")
    assert rc == 0 and "deleted 3 rows (2 failed, 1 skipped)" in err and "3 remain" in err
    assert {r["method"] for r in Store(db, readonly=True).rows()} == {"lqg", "ltr"}
    rc, _, err = _run(capsys, "delete", "--db", str(db))
    assert rc == 2 and "give filters" in err


def _damage(path: Path) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 4096] = b"\xff" * 4096
    path.write_bytes(bytes(data))


def test_every_verb_gives_one_line_and_exit_2_on_a_damaged_or_foreign_file(db, tmp_path, capsys):
    with Store(db) as store:  # enough rows that the damage lands in the table, not in the header
        for i in range(60):
            store.write({"cell_id": f"pad{i}", "problem": "doyle", "method": "x", "status": "failed",
                         "error": "e" * 1500})
    damaged = tmp_path / "damaged.sqlite"
    with sqlite3.connect(db) as src, sqlite3.connect(damaged) as dst:
        src.backup(dst)
    _damage(damaged)
    foreign = tmp_path / "foreign.sqlite"
    foreign.write_bytes(b"these are not the rows you are looking for\n" * 100)
    controller = tmp_path / "k.json"
    controller.write_text(json.dumps(lqg_solution(problems.get("doyle")).controller.to_dict()))
    verbs = [["list"], ["show"], ["show", "--failed"], ["report", "--out", str(tmp_path / "rep" / "r.md")], ["export"],
             ["rescore"], ["delete", "--all", "--yes"], ["run", "--problems", "doyle", "--methods", "lqg"],
             ["run", "--problems", "doyle", "--methods", "lqg", "--dry-run"],
             ["score", "--problem", "doyle", "--name", "mine", str(controller)]]
    for path in (damaged, foreign):
        for verb in verbs:
            rc, out, err = _run(capsys, verb[0], "--db", str(path), *verb[1:])
            assert rc == 2, (path.name, verb, err)
            assert err.count("\n") == 1 and err.startswith(f"error: --db: results file {str(path)!r} is damaged"), \
                (verb, err)


def test_the_read_verbs_leave_the_file_as_it_was(db, capsys, tmp_path):
    before = db.read_bytes()
    for verb in (["show"], ["show", "--failed"], ["export"], ["report", "--out", str(tmp_path / "r.md")]):
        assert _run(capsys, verb[0], "--db", str(db), *verb[1:])[0] == 0
    assert db.read_bytes() == before


def _bench(site: Path, *argv: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    return subprocess.Popen([sys.executable, "-m", "bench", *argv], cwd=REPO, env=env, text=True, **kwargs)


SLOW = ("--problems", "doyle", "--methods", "t-slow", "--param", "delay=0.4", "--jobs", "1")


def test_a_closed_output_ends_the_run_cleanly_and_keeps_its_rows(tmp_path):
    site = make_test_plugin(tmp_path / "site")
    db = tmp_path / "r.sqlite"
    # `bench run ... 2>&1 | head -2`: the progress lines fill the pipe's reader, which goes away
    proc = _bench(site, "run", "--db", str(db), "--seeds", "0-9", *SLOW, stdout=subprocess.PIPE,
                  stderr=subprocess.STDOUT)
    for _ in range(2):
        proc.stdout.readline()
    proc.stdout.close()
    assert proc.wait(timeout=120) == EXIT_PIPE
    with Store(db, readonly=True) as store:
        kept = store.count()
        assert 1 <= kept < 10 and all(r["status"] == "ok" for r in store.rows())
    # `bench run ... | head`: only stdout closed; the run completes and says where its rows are
    proc = _bench(site, "run", "--db", str(db), "--seeds", "0-9", *SLOW, stdout=subprocess.PIPE,
                  stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.communicate(timeout=120)[1]
    assert proc.returncode == EXIT_PIPE and "Traceback" not in err
    assert "output closed before the tables were written; every row is stored in" in err
    assert f"{10 - kept} to run" in err and Store(db, readonly=True).count() == 10


def test_two_runs_on_one_file_compute_each_cell_once(tmp_path):
    site = make_test_plugin(tmp_path / "site")
    db = tmp_path / "r.sqlite"
    argv = ("run", "--db", str(db), "--problems", "doyle", "--methods", "t-slow", "--param", "delay=1.0", "--jobs", "1")
    first = _bench(site, *argv, "--seeds", "0-9", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # the second starts once the first holds its claims
        with contextlib.suppress(StoreError):
            if db.exists() and Store(db, readonly=True).claims():
                break
        time.sleep(0.05)
    second = _bench(site, *argv, "--seeds", "0-11", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    outs = [p.communicate(timeout=180) for p in (first, second)]
    assert first.returncode == second.returncode == 0, outs
    ran = [int(err.split("ran ")[1].split(" cells")[0]) for _, err in outs]
    assert ran == [10, 2]  # the second run computed only the two cells the first did not hold
    assert "cells are being computed by another run (pid" in outs[1][1]
    with Store(db, readonly=True) as store:
        rows = store.rows()
        assert len(rows) == len({r["cell_id"] for r in rows}) == 12 and store.claims() == {}


def test_a_killed_run_leaves_claims_that_the_next_run_takes_over(tmp_path):
    site = make_test_plugin(tmp_path / "site")
    db = tmp_path / "r.sqlite"
    argv = ("run", "--db", str(db), "--seeds", "0-3", *SLOW)
    proc = _bench(site, *argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with contextlib.suppress(StoreError):  # the file may exist before its table does
            if db.exists() and Store(db, readonly=True).count() >= 1:
                break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert Store(db, readonly=True).claims()  # left behind by the killed run
    again = _bench(site, *argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    err = again.communicate(timeout=120)[1]
    assert again.returncode == 0 and "being computed by another run" not in err
    with Store(db, readonly=True) as store:
        assert store.count() == 4 and store.claims() == {}


def test_a_table_of_long_ids_and_tiny_spreads_still_fits():
    """Method ids longer than the table leaves them, and stds far below the means' precision (the
    quick suite's rl-robust rows on spinning-satellite)."""
    from bench.report.tables import show

    base = {"problem": "doyle", "method": "rl-robust", "status": "ok", "stable": True, "lqg_cost": 1.0,
            "params": {}, "origin": "built-in"}
    rows = [dict(base, method_id=f"rl-robust[m_d_factor={f},oracle=exact,probe_period=64]", seed=s,
                 cost_ratio=1.003 + 1.4e-4 * s, m_d=2.644 + 5e-4 * s, disk_phase_margin_deg=48.56 + 7.2e-3 * s,
                 synthesis_time=61.0 + 15 * s) for f in (1.1, 1.25) for s in (0, 1)]
    text = show(rows)
    assert max(map(len, text.splitlines())) <= TERMINAL_WIDTH
    assert "1.003 ± 0.0001" in text and "68.5 ± 11" in text  # 4 significant digits, stds to 1 (whole above 10)
