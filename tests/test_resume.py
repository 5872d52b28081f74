"""Killing a run (kill -9, Ctrl-C) keeps every finished cell; rerunning completes each cell exactly once."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_runner import REPO, make_test_plugin

from bench.harness.store import Store

N_SEEDS = 4


def _start(site: Path, db: Path, jobs: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    argv = [sys.executable, "-m", "bench", "run", "--db", str(db), "--problems", "doyle", "--methods", "t-slow",
            "--seeds", f"0-{N_SEEDS - 1}", "--param", "delay=0.5", "--jobs", str(jobs)]
    # A run started in the background of a non-interactive shell inherits SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler: restore the default, as a terminal's Ctrl-C finds it.
    return subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_rows(proc: subprocess.Popen, db: Path, at_least: int = 1, timeout: float = 60.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"run ended early: {proc.communicate()}"
        if db.exists():
            with Store(db) as store:
                n = store.count()
            if n >= at_least:
                return n
        time.sleep(0.05)
    raise AssertionError("no row was written in time")


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(x) for x in path.read_text().split()] if path.exists() else []


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(") ")[1].startswith("Z"))  # zombies are dead


def _check_complete(db: Path, before: dict[str, dict]) -> None:
    with Store(db) as store:
        rows = store.rows()
    assert len(rows) == N_SEEDS and len({r["cell_id"] for r in rows}) == N_SEEDS
    assert sorted(r["seed"] for r in rows) == list(range(N_SEEDS))
    for r in rows:  # every row complete, none half-written
        assert r["status"] == "ok" and math.isclose(r["cost"], 1.37316e5, rel_tol=1e-5)
        assert r["controller"]["order"] == 2 and r["info"]["seed"] == r["seed"]
    for r in rows:  # cells finished before the kill were kept, not recomputed
        if r["cell_id"] in before:
            assert r["date"] == before[r["cell_id"]]["date"]
            assert r["synthesis_time"] == before[r["cell_id"]]["synthesis_time"]


@pytest.fixture
def site(tmp_path: Path) -> Path:
    return make_test_plugin(tmp_path / "site")


def test_kill_9_mid_run_then_resume(site, tmp_path):
    db = tmp_path / "db.sqlite"
    proc = _start(site, db, jobs=2)
    _wait_for_rows(proc, db)
    workers = _children(proc.pid)
    proc.kill()  # SIGKILL: no cleanup code runs in the parent
    proc.communicate(timeout=30)
    with Store(db) as store:
        before = {r["cell_id"]: r for r in store.rows()}
    assert 1 <= len(before) < N_SEEDS
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "orphaned workers outlived the killed parent"

    rerun = _start(site, db, jobs=1)
    out, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    assert f"{N_SEEDS} cells selected, {len(before)} already stored, {N_SEEDS - len(before)} to run" in err
    _check_complete(db, before)


def test_ctrl_c_keeps_finished_cells(site, tmp_path):
    db = tmp_path / "db.sqlite"
    proc = _start(site, db, jobs=1)
    _wait_for_rows(proc, db)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "rerun the same command to resume" in err
    with Store(db) as store:
        before = {r["cell_id"]: r for r in store.rows()}
    assert 1 <= len(before) < N_SEEDS
    rerun = _start(site, db, jobs=1)
    _, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    _check_complete(db, before)
