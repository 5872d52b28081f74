"""Kills and resume against an uninterrupted run (``benchmarks/fault_injection.py``).

Fast: a run whose parent is killed while a model-free cell computes in its agent process leaves no process
behind, and its resume stores the uninterrupted run's row, number for number (tests/test_resume.py kills
runs of model-based cells and checks the rows' contents). Serial executor, to keep it cheap; the slow test
and the benchmark kill agents under workers (parent -> worker -> agent).
Slow: the benchmark itself, three kills on its small suite."""

from __future__ import annotations

import importlib.util
import os
import signal
import sys
import time
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "fault_injection.py"
pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")

#: One small rl-search cell on Doyle.
MODEL_FREE = ("--problems", "doyle", "--methods", "rl-search", "--seeds", "0", "--param", "b=0",
              "--param", "n_init=1000", "--param", "n_steps=10")
JOBS = 1  # the serial executor: the agent is a child of the `bench run` process (no worker in between)


@pytest.fixture(scope="module")
def fi():
    spec = importlib.util.spec_from_file_location("fault_injection", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["fault_injection"] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop("fault_injection", None)


@pytest.fixture(scope="module")
def reference(fi, tmp_path_factory):
    """The uninterrupted run, started at once so that it runs beside the test's own runs (`_stored` waits
    for it)."""
    db = tmp_path_factory.mktemp("reference") / "reference.sqlite"
    proc = fi.start(db, MODEL_FREE, JOBS, db.with_suffix(".log"))
    yield db, proc
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _stored(fi, reference) -> list[dict]:
    db, proc = reference
    fi.finish(proc, 120)
    return fi.rows_of(db)


def _await_agent(fi, proc, timeout: float = 60.0) -> list:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the run ended before any agent process started"
        procs = fi.session(proc.pid)
        if any(p.role == "agent" for p in procs):
            return procs
        time.sleep(0.02)
    raise AssertionError("no agent process started in time")


def test_parent_killed_during_a_model_free_cell_leaves_no_process_and_resumes_to_the_same_row(fi, reference,
                                                                                            tmp_path):
    db = tmp_path / "faulted.sqlite"

    proc = fi.start(db, MODEL_FREE, JOBS, tmp_path / "killed.log")
    procs = _await_agent(fi, proc)
    os.kill(proc.pid, signal.SIGKILL)  # the parent only: its agent must notice and exit
    proc.wait()
    _, survivors = fi.await_exit(proc.pid, fi.EXIT_GRACE_S)
    fi.kill_all(survivors)
    assert not survivors, survivors
    assert {p.role for p in procs} >= {"parent", "agent"}
    before = fi.count(db)
    assert before == 0 and fi.integrity(db) in ("ok", "no file")

    fi.finish(fi.start(db, MODEL_FREE, JOBS, tmp_path / "resumed.log"), 120)
    assert fi.selected(tmp_path / "resumed.log") == (1, 0, 1)
    figures = fi.compare(_stored(fi, reference), fi.rows_of(db))
    assert figures["statuses"] == {"ok": 1}
    assert (figures["lost"], figures["extra"], figures["duplicated_identity"], figures["half_written"],
            figures["differing"]) == (0, 0, 0, 0, 0), figures
    assert fi.duplicated_ids(db) == 0


def test_incomplete_names_what_a_row_lacks(fi, reference):
    row = _stored(fi, reference)[0]
    assert fi.incomplete(row) == []
    assert "model-free row without its oracle counts" in fi.incomplete({**row, "oracle_calls": None})
    assert "controller missing" in fi.incomplete({**row, "controller": None})
    assert "cost not finite" in fi.incomplete({**row, "cost": float("nan")})
    assert "cell_id does not match (problem, method, params, seed)" in fi.incomplete({**row, "seed": 1})
    assert "failed row without its error or solver_status" in fi.incomplete({**row, "status": "failed"})
    assert fi.differences(row, {**row, "date": "later", "score_time": 9.0})[0] == []
    assert fi.differences(row, {**row, "cost": row["cost"] * (1 + 1e-15)})[0] == ["cost"]


@pytest.mark.slow
def test_fault_injection_benchmark_three_kills(fi, tmp_path, capsys):
    result = fi.main(["--small", "--kills", "3", "--workdir", str(tmp_path), "--out", str(tmp_path / "f.json")])
    store, kills = result["store"], result["kills"]["all"]
    assert kills["kills"] == 3 and result["kills"]["parent"]["kills"] == 2 and result["kills"]["group"]["kills"] == 1
    assert (store["lost"], store["duplicated_cell_id"], store["duplicated_identity"], store["extra"],
            store["half_written"], store["differing"]) == (0, 0, 0, 0, 0, 0), store
    assert (kills["orphans"], kills["integrity_failures"], kills["resume_mismatches"]) == (0, 0, 0)
    assert result["ok"] and "verdict: PASS" in capsys.readouterr().out
    assert (tmp_path / "f.json").exists()
