"""CLI verbs (in-process through `bench.cli.main`), tables, report sections and export formats."""

from __future__ import annotations

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from test_runner import REPO, harness_plugin  # noqa: F401 - fixture

from bench.cli import main, recorded_command
from bench.harness import runner, suites
from bench.harness.progress import Progress, clock
from bench.harness.runner import Cell
from bench.harness.store import Store
from bench.report import document
from bench.report import tables as report


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def db(tmp_path: Path, harness_plugin) -> Path:  # noqa: F811
    """A results file holding lqg (ok) and t-unstable (failed, cost inf) on doyle."""
    path = tmp_path / "r.sqlite"
    rc = main(["run", "--db", str(path), "--problems", "doyle", "--methods", "lqg,t-unstable", "--jobs", "1",
               "--quiet"])
    assert rc == 0
    return path


def test_run_prints_table_and_resumes(db, capsys):
    rc, out, err = _run(capsys, "run", "--db", str(db), "--problems", "doyle", "--methods", "lqg,t-unstable",
                        "--jobs", "1")
    assert rc == 0
    assert "2 cells selected, 2 already stored, 0 to run" in err
    assert "1 of the stored cells failed or timed out and are not rerun (add --retry-failed" in err
    assert "== doyle" in out and "J/J_LQG" in out
    assert max(map(len, out.splitlines())) <= report.TERMINAL_WIDTH
    lines = [ln for ln in out.splitlines() if ln.startswith("t-unstable")]
    assert len(lines) == 1 and " 1 " in lines[0] and "0/1" in lines[0]  # one failed, zero stable
    rc, out, _ = _run(capsys, "show", "--db", str(db), "--columns", "cost,n")
    assert "137316" in out  # the verified LQG cost of Doyle's example


def test_usage_errors_exit_2_with_the_field(capsys, tmp_path):
    db = str(tmp_path / "x.sqlite")
    cases = [
        (["run", "--db", db, "--methods", "nope"], "unknown method 'nope'"),
        (["run", "--db", db, "--problems", "nope"], "unknown problem 'nope'"),
        (["run", "--db", db, "--methods", "lqg", "--param", "x=1"], "unknown parameter"),
        (["run", "--db", db, "--seeds", "2-1"], "--seeds"),
        (["run", "--db", db, "--suite", "nope"], "unknown suite 'nope'"),
        (["show", "--db", db], "--db"),
        (["export", "--db", db], "--db"),
    ]
    for argv, message in cases:
        rc, out, err = _run(capsys, *argv)
        assert rc == 2, argv
        assert message in err, (argv, err)
    assert not Path(db).exists()  # nothing ran, nothing was created


def test_list_shows_problems_methods_suites(capsys, harness_plugin):  # noqa: F811
    rc, out, _ = _run(capsys, "list")
    assert rc == 0
    for text in ("doyle", "flexible", "lqg", "t-grid", "a=1.0", "grid: a in [1.0, 2.0]", "quick", "paper-doyle",
                 "Broken plugins: none", "Executors: "):
        assert text in out, text


def test_export_jsonl_and_csv(db, capsys, tmp_path):
    rc, out, _ = _run(capsys, "export", "--db", str(db), "--format", "jsonl")
    assert rc == 0
    rows = {r["method"]: r for r in map(json.loads, out.splitlines())}  # strict JSON: no NaN/Infinity tokens
    keys = ("problem method params seed status error cost cost_ratio alpha m_d gain_margin_low gain_margin_high "
            "phase_margin_deg controller solver_status access series lqg_cost lqg_m_d").split()
    for r in rows.values():
        assert set(keys) <= set(r)
        assert r["solver_status"] and r["access"] == "model-based"
        assert {"AK", "BK", "CK", "DK"} <= set(r["controller"])
    assert rows["t-unstable"]["cost"] == "inf" and rows["t-unstable"]["status"] == "failed"
    assert rows["lqg"]["cost_mc"] is None  # nan -> null
    assert math.isclose(rows["lqg"]["cost"], 1.37316e5, rel_tol=1e-5)

    out_file = tmp_path / "r.csv"
    assert main(["export", "--db", str(db), "--format", "csv", "--out", str(out_file)]) == 0
    with open(out_file, newline="") as fh:
        table = {r["method"]: r for r in csv.DictReader(fh)}
    assert table["t-unstable"]["cost"] == "inf" and table["lqg"]["cost_mc"] == ""
    assert json.loads(table["lqg"]["controller"])["AK"] == rows["lqg"]["controller"]["AK"]
    assert float(table["lqg"]["cost"]) == rows["lqg"]["cost"]


def test_report_tables_and_sections(db, tmp_path, capsys):
    def extra(rows, figures_dir):
        return f"## Extra section\n\n{len(rows)} rows, figures in {figures_dir.name}"

    def broken(rows, figures_dir):
        raise RuntimeError("section bug")

    out = tmp_path / "docs" / "results.md"
    assert main(["report", "--db", str(db), "--out", str(out)]) == 0
    assert "## Extra section" not in out.read_text()
    with Store(db) as store:
        document.write_report(store.rows(), out, sections=document.SECTIONS + (extra, broken))
    text = out.read_text()
    assert text.startswith("# lqgbench results")
    assert "- rows: 2 (1 ok, 1 failed)" in text and "git revision:" in text and "numpy " in text
    assert "### doyle" in text
    assert "Reproduce: `python -m bench run --problems doyle --methods lqg,t-unstable`" in text
    assert "| method | n | failed | cost | cost ratio | alpha | m_d |" in text
    assert "| lqg | 1 | 0 | 137316 | 1 |" in text
    assert "closed loop unstable: spectral radius 1.1052" in text
    assert "## Extra section\n\n2 rows, figures in figures" in text
    assert "section bug" in text.split("## Report errors")[1]
    assert "section bug" in capsys.readouterr().err


def test_table_mean_std_over_seeds():
    base = {"problem": "p", "method": "m", "method_id": "m", "params": {}, "status": "ok", "stable": True}
    rows = [dict(base, seed=i, cost=c, cost_ratio=c, synthesis_time=1.0) for i, c in enumerate((1.0, 2.0, 3.0))]
    rows.append(dict(base, seed=3, status="timeout", stable=None, cost=math.nan, synthesis_time=math.nan))
    (line,) = report.problem_table(rows)
    cells = dict(zip(report.HEADERS, line))
    assert cells["n"] == "4" and cells["failed"] == "1 (1 timeout)"
    assert cells["cost"] == "2 ± 1"  # mean and sample std (ddof=1) of 1, 2, 3
    assert cells["stable"] == "3/3" and cells["alpha"] == "—"


def test_recorded_command_drops_non_result_options():
    assert recorded_command(["run", "--db", "a", "--jobs", "2", "--seeds", "0-4", "--quiet", "--executor=local"]) \
        == "python -m bench run --seeds 0-4"


def test_python_dash_m_bench_entry_point(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--db", str(tmp_path / "d.sqlite"), "--problems",
                           "doyle", "--methods", "lqg", "--jobs", "2"], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "[1/1] doyle lqg seed=0 ok in " in proc.stderr  # non-terminal progress: one line per cell
    assert "lqg  " in proc.stdout and "J/J_LQG" in proc.stdout


def test_progress_bar_on_a_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")  # the bar fits the terminal; this one is 100 columns wide

    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    cells = [Cell("doyle", "lqg", {}, 0), Cell("doyle", "ltr", {"q": 1.0}, 0, "ltr[q=1]")]
    bar = Progress(cells, stream, delay=0.0)
    bar.started(cells[0])
    assert "running: doyle lqg seed=0 0:00" in stream.getvalue()
    bar.update({**_finished(cells[0]), "status": "failed"})
    bar.update({**_finished(cells[1]), "status": "ok"})
    bar.close()
    text = stream.getvalue()
    assert text.startswith("\r\033[K[") and "1/2 done (1 failed)" in text and "ETA" in text
    assert text.endswith("2/2 done (1 failed), 0:00 elapsed, ETA 0:00\n")
    quiet = Tty()
    Progress(1, quiet, enabled=False).update({"status": "ok", "cell_id": "x", "method": "m", "problem": "p"})
    assert quiet.getvalue() == ""


def _finished(cell, seconds=0.0, order=2):
    return {"cell_id": cell.id, "problem": cell.problem, "method": cell.method, "method_id": cell.method_id,
            "seed": cell.seed, "synthesis_time": seconds, "score_time": 0.0, "problem_order": order}


def test_the_eta_counts_each_remaining_cell_by_its_method_and_problem_size():
    a = [Cell("p2", "fast", {}, s) for s in range(4)] + [Cell("p2", "slow", {}, s) for s in range(2)]
    b = [Cell("p20", "slow", {}, 0), Cell("p20", "fast", {}, 0), Cell("p200", "slow", {}, 0), Cell("px", "new", {}, 0)]
    bar = Progress(a + b, io.StringIO(), workers=2)
    assert bar.eta() == "ETA ?"
    bar.update({**_finished(a[0], 1.0, order=2), "status": "ok"})
    bar.update({**_finished(a[4], 100.0, order=2), "status": "ok"})
    bar.update({**_finished(b[0], 1000.0, order=20), "status": "ok"})
    est = bar.estimator
    assert est.seconds("fast", "p2") == 1.0 and est.seconds("slow", "p20") == 1000.0
    assert est.seconds("slow", "px") == (100.0 + 1000.0) / 2  # order unknown: the method's mean
    bar.update({**_finished(b[1], 5.0, order=20), "status": "ok"})
    bar.update({"cell_id": "other", "problem": "p200", "method": "lqg", "problem_order": 200, "status": "ok"})
    assert est.seconds("slow", "p200") == 1000.0  # the nearest order measured (20), not the order-2 cells
    # left: fast on p2 x3 (1 s each), slow on p2 x1 (100 s), slow on p200 (1000 s), new on px (not timed)
    assert bar.eta() == f"ETA >= {clock((3 * 1.0 + 100.0 + 1000.0) / 2)} (+1 cells not timed yet)"


def test_report_section_prints_one_documentation_table(db, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, _ = _run(capsys, "report", "--db", str(db), "--section", "matched-doyle")
    assert rc == 0
    assert out.startswith("| doyle | m_d >= 1.1 m_d_LQG |") and "| lqg | — | — | — | — |" in out
    assert "*Rows: 2, from `python -m bench run --problems doyle --methods lqg,t-unstable`" in out
    assert not (tmp_path / "lqgbench-report").exists()  # prints, writes nothing
    rc, _, err = _run(capsys, "report", "--db", str(db), "--section", "nope")
    assert rc == 2 and "unknown section 'nope'; known: " in err and "matched-doyle" in err


def test_report_writes_to_its_own_folder_by_default(db, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["report", "--db", str(db)]) == 0
    out = tmp_path / "lqgbench-report" / "results.md"
    assert out.read_text().startswith("# lqgbench results")
    figures = tmp_path / "lqgbench-report" / "figures"
    assert (figures / "tradeoff_doyle.png").is_file()
    assert json.loads((figures / document.MANIFEST).read_text()) == ["tradeoff_doyle.png"]
    assert not (tmp_path / "docs").exists()


def test_a_report_removes_only_its_own_figures_it_no_longer_links(tmp_path):
    figures = tmp_path / "figures"
    figures.mkdir()
    for name in ("old.png", "kept.png", "users-own.png"):
        (figures / name).write_bytes(b"png")
    (figures / document.MANIFEST).write_text(json.dumps(["old.png", "kept.png"]))
    removed = document.prune_figures(figures, {"kept.png", "new.png"})
    assert removed == ["old.png"]
    assert sorted(p.name for p in figures.glob("*.png")) == ["kept.png", "users-own.png"]
    assert json.loads((figures / document.MANIFEST).read_text()) == ["kept.png", "new.png"]


def test_methods_filter_takes_a_method_id_by_the_parameters_it_gives(tmp_path, capsys):
    # ltr's stored ids carry form= as well as q= (form splits its series): 'ltr[q=10]' names the one
    # stored id with q=10, 'ltr[q=1000]' two of them (an error naming both), 'ltr[q=7]' none.
    path = str(tmp_path / "ltr.sqlite")
    assert main(["run", "--db", path, "--problems", "doyle", "--methods", "ltr", "--param", "q=10,1000",
                 "--quiet"]) == 0
    assert main(["run", "--db", path, "--problems", "doyle", "--methods", "ltr", "--param", "q=1000",
                 "--param", "form=current", "--quiet"]) == 0
    capsys.readouterr()
    rc, out, _ = _run(capsys, "show", "--db", path, "--methods", "ltr[q=10.0]")
    assert rc == 0 and "ltr[form=delayed,q=10]" in out and "q=1000" not in out
    rc, _, err = _run(capsys, "show", "--db", path, "--methods", "ltr[q=1000]")
    assert rc == 2 and "ltr[form=current,q=1000], ltr[form=delayed,q=1000]" in err
    rc, _, err = _run(capsys, "show", "--db", path, "--methods", "ltr[q=7]")
    assert rc == 2 and "unknown method (--methods) 'ltr[q=7]'" in err and "ltr[form=delayed,q=10]" in err


def test_run_without_suite_is_quick_and_a_selection_runs_the_default_budgets(tmp_path, capsys):
    # a documented `--problems/--methods` command computes the budgets it names, not the quick suite's
    db = str(tmp_path / "plan.sqlite")
    rc, out, _ = _run(capsys, "run", "--db", db, "--dry-run", "--problems", "doyle", "--methods", "structured-frontier")
    assert rc == 0 and "structured-frontier[m_d_factor=1.1]" in out and "n_starts" not in out
    rc, out, _ = _run(capsys, "run", "--db", db, "--dry-run", "--suite", "quick", "--problems", "doyle",
                      "--methods", "structured-frontier")
    assert rc == 0 and "structured-frontier[m_d_factor=1.25,n_starts=2]" in out
    rc, _, err = _run(capsys, "run", "--db", db, "--dry-run")
    assert rc == 0 and f"{len(runner.plan(suites.get('quick').entries))} cells selected" in err
