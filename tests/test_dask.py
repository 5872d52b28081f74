"""The Dask executor: the same cells through a real LocalCluster (loopback only) and the local pool.

Both runs go through the CLI in a subprocess (``python -m bench run``), each into its own store;
every score column and the controllers must be identical (same seeds, same code, BLAS limited
to one thread in the workers of both).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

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


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"
    return env


def _run(db: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", "run", "--db", str(db), "--quiet", *CELLS, *extra],
                          cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def cluster():
    old = {k: os.environ.get(k) for k in ("PYTHONPATH", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    os.environ.update({k: v for k, v in _env().items() if k in old})  # inherited by the worker processes
    try:
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=None) as c:
            yield c
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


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
