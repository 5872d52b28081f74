"""The Dask executor on a real LocalCluster (loopback only): the same rows as the local pool, the per-cell
timeout enforced on the workers, and a worker killed mid-run.

Runs go through the CLI in a subprocess (``python -m bench run``), each into its own store. Rows of the
dask and local executors must be identical in every score column and the controllers (same seeds,
same code, BLAS limited to one thread in the workers of both). The cluster's workers import the test
plugin (`test_runner.make_test_plugin`: ``t-hang``, ``t-slow``).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from test_runner import make_test_plugin  # noqa: E402

from bench.harness import cell_process  # noqa: E402
from bench.harness.executors import DaskExecutor  # noqa: E402
from bench.harness.runner import Cell, run_cell  # noqa: E402
from bench.harness.store import Store  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCORES = ("stable", "spectral_radius", "cost", "cost_ratio", "alpha", "m_d", "disk_gain_low", "disk_gain_high",
          "disk_phase_margin_deg", "alpha_loop", "gain_margin_low", "gain_margin_high", "phase_margin_deg",
          "gain_margin_low_freq", "gain_margin_high_freq", "phase_margin_freq", "disk_margin_freq", "status",
          "iterations", "evaluations", "controller", "method_id", "params", "seed")
CELLS = ["--suite", "quick", "--problems", "doyle", "--methods", "lqg,ltr,rl-rollout", "--seeds", "0,1",
         "--param", "q=0,10", "--param", "b=0,0.4", "--param", "n_init=2", "--param", "n_steps=1",
         "--param", "episode_steps=200", "--param", "burn_in=100", "--param", "final_steps=400",
         "--param", "final_episodes=4", "--param", "screen_episodes=2"]


SLOW = ["--problems", "doyle", "--methods", "t-slow"]
_SITE: list[Path] = []  # the test plugin's directory, once the cluster fixture has made it


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([*map(str, _SITE), str(ROOT), env.get("PYTHONPATH", "")])
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"
    return env


def _bench(db: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", "run", "--db", str(db), "--quiet", *args], cwd=ROOT,
                          env=_env(), capture_output=True, text=True, timeout=timeout)


def _run(db: Path, *extra: str) -> subprocess.CompletedProcess:
    return _bench(db, *CELLS, *extra)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    _SITE[:] = [make_test_plugin(tmp_path_factory.mktemp("site"))]
    old = {k: os.environ.get(k) for k in ("PYTHONPATH", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    os.environ.update({k: v for k, v in _env().items() if k in old})  # inherited by the worker processes
    try:
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=None) as c:
            yield c
    finally:
        _SITE.clear()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def client(cluster):
    with distributed.Client(cluster.scheduler_address, timeout="30s") as c:
        yield c


@pytest.fixture
def own_cluster(cluster):
    """A cluster of two workers for one test that kills a worker, so that no later test depends on the
    killed worker's restart (distributed may close its Nanny instead of restarting it). Started after the
    module's cluster, whose fixture has set the workers' environment."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as c:
        with distributed.Client(c.scheduler_address, timeout="30s") as cl:
            yield c, cl


def _idle_children() -> list[int]:
    """Pids of the idle cell processes of the Dask worker this runs on (through ``client.run``)."""
    return [child.process.pid for child in cell_process._IDLE if child.alive()]


def _children(pid: int) -> list[int]:
    """Child processes of ``pid``, started by any of its threads (Linux ``/proc``)."""
    return [int(x) for path in Path(f"/proc/{pid}/task").glob("*/children") for x in path.read_text().split()]


def _count(db: Path) -> int:
    with Store(db) as store:
        return store.count()


def _rows(db: Path) -> list[dict]:
    with Store(db) as store:
        return store.rows()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(") ")[1].startswith("Z"))  # zombies are dead


def test_dask_rows_equal_local_rows_and_resume(cluster, tmp_path):
    address = cluster.scheduler_address
    assert address.startswith("tcp://127.0.0.1:")
    dask_db, local_db = tmp_path / "dask.sqlite", tmp_path / "local.sqlite"
    out = _run(dask_db, "--executor", "dask", "--address", address)
    assert out.returncode == 0, out.stderr
    out = _run(local_db, "--executor", "local", "--jobs", "2")
    assert out.returncode == 0, out.stderr
    dask_rows = {r["cell_id"]: r for r in Store(dask_db).rows()}
    local_rows = {r["cell_id"]: r for r in Store(local_db).rows()}
    # doyle: lqg (1 seed, deterministic) + ltr q in {0, 10} + rl-rollout b in {0, 0.4} x 2 seeds
    assert len(dask_rows) == 1 + 2 + 4
    assert dask_rows.keys() == local_rows.keys()
    for cid, row in dask_rows.items():
        assert row["status"] == "ok", row.get("error")
        for col in SCORES:
            assert _same(row[col], local_rows[cid][col]), (row["method_id"], col, row[col], local_rows[cid][col])
    # resume: a second dask run finds every cell stored and runs nothing
    out = subprocess.run([sys.executable, "-m", "bench", "run", "--db", str(dask_db), *CELLS, "--executor", "dask",
                          "--address", address], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "0 to run" in out.stderr


def test_dask_without_address_is_a_clear_error(tmp_path):
    out = subprocess.run([sys.executable, "-m", "bench", "run", "--db", str(tmp_path / "x.sqlite"), "--quiet",
                          "--problems", "doyle", "--methods", "lqg", "--executor", "dask"],
                         cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "--address" in out.stderr


def test_dask_timeout_kills_the_cell_and_the_worker_runs_the_next(cluster, client, tmp_path):
    db = tmp_path / "hang.sqlite"
    t0 = time.monotonic()
    out = _bench(db, "--problems", "doyle", "--methods", "t-hang,lqg", "--executor", "dask", "--address",
                 cluster.scheduler_address, "--timeout", "5", timeout=120)
    wall = time.monotonic() - t0
    assert out.returncode == 0, out.stderr
    assert "--timeout 5 s per cell on the workers" in DaskExecutor(address="tcp://x:1", timeout=5).describe()
    rows = {r["method"]: r for r in _rows(db)}
    assert rows["lqg"]["status"] == "ok"
    hang = rows["t-hang"]
    assert hang["status"] == "timeout" and "timed out after 5 s" in hang["error"]
    # Counted from the cell's start, not from the end of the child's imports (which would read below
    # 5 s); the upper bound allows for a loaded machine: without the kill the cell hangs for good.
    assert 5.0 <= hang["synthesis_time"] < 15.0
    assert wall < 100, wall
    idle = client.run(_idle_children)
    assert sorted(len(pids) for pids in idle.values()) == [0, 1]  # the hung cell's child was killed, not kept
    hung_on = next(address for address, pids in idle.items() if not pids)
    # the next cells: a new child on the worker whose child was killed; on_start once per cell, before its row
    cells = [Cell("doyle", "t-slow", {"delay": 0.3}, seed) for seed in range(6)]
    started, order = [], []
    executor = DaskExecutor(address=cluster.scheduler_address, timeout=30)
    for row in executor.run(cells, run_cell, on_start=lambda c: (started.append(c.id), order.append(("s", c.id)))):
        assert row["status"] == "ok", row["error"]
        order.append(("r", row["cell_id"]))
    assert sorted(r for k, r in order if k == "r") == sorted(c.id for c in cells)
    assert sorted(started) == sorted(c.id for c in cells)
    assert all(order.index(("s", cid)) < order.index(("r", cid)) for cid in started)
    assert len(client.run(_idle_children)[hung_on]) == 1


@pytest.mark.parametrize("allowed_failures", [0, 3])
def test_dask_worker_killed_mid_run_gives_one_row_per_cell(own_cluster, tmp_path, allowed_failures):
    cluster, client = own_cluster
    scheduler = cluster.scheduler
    default, scheduler.allowed_failures = scheduler.allowed_failures, allowed_failures
    db = tmp_path / "killed.sqlite"
    cells = [*SLOW, "--seeds", "0-5", "--param", "delay=1.5", "--executor", "dask", "--address",
             cluster.scheduler_address, "--timeout", "60"]
    try:
        pids = client.run(os.getpid)
        victim_address, victim = sorted(pids.items())[0]
        proc = subprocess.Popen([sys.executable, "-m", "bench", "run", "--db", str(db), "--quiet", *cells],
                                cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while not (db.exists() and _count(db) >= 1):  # the first round done: both workers mid-cell
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.1)
        time.sleep(0.5)
        grandchildren = _children(victim)
        assert grandchildren, "the worker runs its cell in a child process"
        os.kill(victim, signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    finally:
        scheduler.allowed_failures = default
    end = time.monotonic() + 5
    while any(_alive(p) for p in grandchildren) and time.monotonic() < end:
        time.sleep(0.1)
    assert not any(_alive(p) for p in grandchildren), "a cell process outlived its killed worker"

    rows = _rows(db)
    assert len(rows) == 6 and len({r["cell_id"] for r in rows}) == 6
    assert sorted(r["seed"] for r in rows) == list(range(6))
    failed = [r for r in rows if r["status"] != "ok"]
    for r in failed:
        assert r["status"] == "failed" and f"lost Dask worker {victim_address}" in r["error"], r["error"]
    if allowed_failures:
        assert not failed  # the scheduler ran the lost cell again elsewhere
        return
    assert 1 <= len(failed) <= 2  # the cell it ran, and one it may have held queued
    # retried on the surviving worker (or on the killed one's restart, whichever the scheduler has)
    out = _bench(db, *cells, "--retry-failed", timeout=120)
    assert out.returncode == 0, out.stderr
    rows = _rows(db)
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)


def test_cell_process_reports_a_child_that_dies_mid_cell(tmp_path):
    site = str(make_test_plugin(tmp_path / "site"))
    sys.path.insert(0, site)  # the child receives this process's sys.path
    try:
        cell = Cell("doyle", "t-hang", {}, 0)
        child = cell_process.CellProcess(startup_s=120)
        assert child.wait_ready() is None
        cell_process._release(child)
        threading.Timer(1.0, os.kill, (child.process.pid, signal.SIGKILL)).start()
        row = cell_process.run_in_child(run_cell, cell, 30, startup_s=120)
        assert row["status"] == "failed" and "died (exit status -9) while running this cell" in row["error"]
        assert child not in cell_process._IDLE
    finally:
        sys.path.remove(site)
