"""Fault injection: ``python -m bench run`` killed with SIGKILL at random moments and resumed, compared
with an uninterrupted run of the same command.

1. Reference: the suite (``SUITE``: Doyle, the flexible system and the distillation column x ``lqg``,
   ``ltr``, ``rl-search``, ``rl-robust``, seeds 0-2, reduced budgets: 81 cells, 63 of them model-free,
   which run in agent processes; some ``rl-search`` cells fail by design of their small budget) runs
   uninterrupted into a fresh store (``--repeat-reference``: twice, to check that the runs are
   deterministic). A second run of the command on the finished store must compute nothing; its wall
   time is the cost of starting the CLI.
2. Faulted: the same command into another fresh store, started in a session of its own and killed with
   SIGKILL; started again (the resume), killed again, until ``--kills`` kills have happened; the last
   run finishes. Each run's kill moment is drawn (seeded ``numpy`` generator) uniformly between its
   start and ``S + 2 W / (m + 1)``, with ``S`` the reference's time to its first row, ``W`` the
   reference's computing time scaled to the cells still missing and ``m`` the kills still to make: so
   the kills spread over the whole suite, some fall during startup and the last run still has a
   share to finish. Kills alternate between the ``bench run`` parent alone (``parent``: its workers
   and their agents must then exit by themselves: they watch their parent's pid) and the whole
   process group (``group``: what a terminal's job control or a batch system does). Every other pair
   of kills is aimed at a write (``aim=write``): after its drawn moment the parent's system call is
   polled (``/proc/PID/syscall``) and the kill sent while the parent is inside its first, second or
   third (drawn) write or sync on one of the store's files (``-wal`` included). After a kill, every
   process of the run's session must be gone within ``EXIT_GRACE_S`` seconds (survivors are counted as
   orphans, listed and killed), and the store must pass SQLite's ``PRAGMA integrity_check``. The
   store is only read between runs (read-only connections, which neither checkpoint nor remove the
   ``-wal`` file), so each resume opens the store with the ``-wal`` the kill left.
3. Comparison of the faulted store with the reference: rows lost, duplicated (by ``cell_id`` in the
   table itself, and by the identity ``(problem, method, params, seed)``), extra; half-written rows
   (`incomplete`: a row not complete for its status, from the row format of `bench.harness.store`);
   rows whose numbers differ (every column but `EXCLUDED`, the wall-clock ones, and timing keys of
   ``info``; the stored controller included). Also: kills during startup (no worker started yet),
   before the run's first row, while a row was being written; cells interrupted mid-computation (their
   worker was killed: they are computed again by a later run); stored cells a resumed run computed
   again (from its ``N cells selected, M already stored`` line); orphan processes; wall times.

Kills on Linux only (``/proc``). Write-aimed kills need the system-call numbers of the machine
(x86_64 and aarch64 are known; elsewhere those kills fall back to their drawn moment).

Run: ``python benchmarks/fault_injection.py [--kills 20] [--seed 0] [--jobs 2] [--workdir DIR] [--out figures.json]
[--repeat-reference] [--small] [--json]`` (``--small``: a 12-cell suite, Doyle only, for a quick check)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from bench.harness.provenance import FIELDS as PROVENANCE_FIELDS
from bench.harness.runner import cell_id
from bench.harness.store import COLUMNS, STATUSES, TABLE, Store, canonical_json

REPO = Path(__file__).resolve().parents[1]

#: The suite of the full check: 81 cells, 1 to 1.5 minutes uninterrupted with --jobs 2 on two cores.
SUITE: tuple[str, ...] = (
    "--suite", "quick", "--problems", "doyle,flexible,distillation", "--methods", "lqg,ltr,rl-search,rl-robust",
    "--seeds", "0-2", "--param", "n_init=300", "--param", "n_steps=30", "--param", "n_screen=1000",
    "--param", "n_starts=2", "--param", "maxiter=50",
)
#: ``--small``: 12 cells on Doyle (lqg, ltr's grid, rl-search's b grid x 2 seeds), a few seconds.
SMALL_SUITE: tuple[str, ...] = (
    "--suite", "quick", "--problems", "doyle", "--methods", "lqg,ltr,rl-search", "--seeds", "0-1",
    "--param", "n_init=300", "--param", "n_steps=30",
)

#: Columns left out of the comparison of numbers, and why.
EXCLUDED: dict[str, str] = {
    "synthesis_time": "wall-clock seconds of the method's synthesis",
    "score_time": "wall-clock seconds of the scorer",
    "date": "when the row was computed",
}
#: Keys of ``info`` left out of the comparison: timings a method may report there.
INFO_TIMING = re.compile(r"(time|seconds|elapsed|wall|_s$)")
#: Seconds every process of a killed run's session is given to exit.
EXIT_GRACE_S = 15.0
#: Write and sync system calls by number, per machine (the kernel's syscall tables).
WRITE_SYSCALLS: dict[str, dict[int, str]] = {
    "x86_64": {1: "write", 18: "pwrite64", 20: "writev", 74: "fsync", 75: "fdatasync", 77: "ftruncate",
               296: "pwritev", 328: "pwritev2"},
    "aarch64": {64: "write", 68: "pwrite64", 66: "writev", 82: "fsync", 83: "fdatasync", 46: "ftruncate",
                70: "pwritev", 287: "pwritev2"},
}
_SELECTED = re.compile(r"(\d+) cells selected, (\d+) already stored, (\d+) to run")


# --------------------------------------------------------------------------- processes
@dataclass(frozen=True)
class Proc:
    """A living process of a run's session: ``role`` is parent, worker, agent, tracker or other."""

    pid: int
    ppid: int
    role: str
    cmdline: str


def _stat(pid: int) -> tuple[str, int, int] | None:
    """``(state, ppid, session id)`` from ``/proc/PID/stat``, or None if the process is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return fields[0], int(fields[1]), int(fields[3])


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def _role(pid: int, sid: int, cmdline: str) -> str:
    if pid == sid:
        return "parent"
    if "bench.harness.agent" in cmdline:
        return "agent"
    if "resource_tracker" in cmdline:
        return "tracker"
    if "spawn_main" in cmdline:
        return "worker"
    return "other"


def session(sid: int) -> list[Proc]:
    """The living (not zombie) processes of session ``sid``: a run started with ``start_new_session``."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        stat = _stat(int(entry))
        if stat is None or stat[2] != sid or stat[0] in ("Z", "X"):
            continue
        cmd = _cmdline(int(entry))
        out.append(Proc(int(entry), stat[1], _role(int(entry), sid, cmd), cmd))
    return out


def store_syscall(pid: int, db: Path, table: dict[int, str]) -> str | None:
    """The write or sync system call ``pid``'s main thread is in on one of the store's files, else None."""
    try:
        parts = Path(f"/proc/{pid}/syscall").read_text().split()
    except OSError:
        return None
    if not parts or not parts[0].isdigit() or int(parts[0]) not in table or len(parts) < 2:
        return None
    try:
        target = os.readlink(f"/proc/{pid}/fd/{int(parts[1], 16)}")
    except (OSError, ValueError):
        return None
    return table[int(parts[0])] if target.startswith(str(db)) else None


def await_exit(sid: int, grace: float) -> tuple[float, list[Proc]]:
    """Seconds until session ``sid`` has no living process (at most ``grace``), and the survivors."""
    t0 = time.monotonic()
    while True:
        alive = session(sid)
        elapsed = time.monotonic() - t0
        if not alive or elapsed >= grace:
            return elapsed, alive
        time.sleep(0.02)


def kill_all(procs: Iterable[Proc]) -> None:
    """SIGKILL each process (orphans found after the grace period: they must not disturb the next run)."""
    for p in procs:
        try:
            os.kill(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# --------------------------------------------------------------------------- runs
def start(db: Path, suite: Sequence[str], jobs: int, log: Path) -> subprocess.Popen:
    """Start ``python -m bench run --db DB --jobs JOBS SUITE`` in a session of its own, output to ``log``."""
    argv = [sys.executable, "-m", "bench", "run", "--db", str(db), "--jobs", str(jobs), *suite]
    with open(log, "wb") as fh:
        return subprocess.Popen(argv, cwd=REPO, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)


def _read_only(db: Path) -> sqlite3.Connection:
    """A read-only connection: it reads what a killed run left (its ``-wal`` included) without checkpointing or
    removing anything, so that the next run finds the store exactly as the kill left it."""
    return sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30.0)


def count(db: Path) -> int:
    """Rows in the store (0 if it or its table does not exist yet), read-only."""
    if not db.exists():
        return 0
    conn = _read_only(db)
    try:
        if conn.execute("SELECT 1 FROM sqlite_master WHERE name = ?", (TABLE,)).fetchone() is None:
            return 0
        return int(conn.execute(f"SELECT COUNT(*) FROM {TABLE}").fetchone()[0])
    finally:
        conn.close()


def rows_now(db: Path) -> int:
    """`count` while a run writes the store (0 where the store cannot be read yet)."""
    try:
        return count(db)
    except sqlite3.Error:
        return 0


def integrity(db: Path) -> str:
    """SQLite's ``PRAGMA integrity_check`` of the store, read-only (``"ok"``; ``"no file"`` before the first open)."""
    if not db.exists():
        return "no file"
    conn = _read_only(db)
    try:
        return "; ".join(r[0] for r in conn.execute("PRAGMA integrity_check"))
    except sqlite3.Error as exc:
        return f"cannot be read: {exc}"
    finally:
        conn.close()


def selected(log: Path) -> tuple[int, int, int] | None:
    """``(selected, already stored, to run)`` from a run's log, or None if it was killed before saying."""
    match = _SELECTED.search(log.read_text(errors="replace")) if log.exists() else None
    return tuple(int(g) for g in match.groups()) if match else None  # type: ignore[return-value]


def finish(proc: subprocess.Popen, timeout: float) -> None:
    """Wait for ``proc`` to end; raise if it failed."""
    rc = proc.wait(timeout=timeout)
    if rc != 0:
        raise RuntimeError(f"`bench run` exited with status {rc}: {' '.join(map(str, proc.args))}")


def reference_run(db: Path, suite: Sequence[str], jobs: int, log: Path) -> dict[str, float]:
    """An uninterrupted run: wall time, time to its first row, rows."""
    t0 = time.monotonic()
    proc = start(db, suite, jobs, log)
    first = math.nan
    while proc.poll() is None:
        if math.isnan(first) and rows_now(db) > 0:
            first = time.monotonic() - t0
        time.sleep(0.05)
    wall = time.monotonic() - t0
    finish(proc, 0)
    return {"wall_s": wall, "first_row_s": first if not math.isnan(first) else wall, "rows": count(db)}


def noop_run(db: Path, suite: Sequence[str], jobs: int, log: Path) -> dict[str, Any]:
    """The command again on a finished store: wall time and what it found to run (must be 0)."""
    t0 = time.monotonic()
    finish(start(db, suite, jobs, log), 600)
    said = selected(log)
    return {"wall_s": time.monotonic() - t0, "to_run": said[2] if said else None}


# --------------------------------------------------------------------------- kills
@dataclass
class Attempt:
    """One start of the command in the faulted store, and its kill."""

    index: int
    mode: str  # parent | group
    aim: str  # timed | write
    planned_s: float
    nth_write: int = 1  # aim=write: the kill hits the nth store write after planned_s
    killed: bool = False
    at_s: float = math.nan
    syscall: str | None = None
    phase: str = ""  # startup | writing | running | finished
    rows_before: int = 0
    rows_after: int = 0
    workers: int = 0
    agents: int = 0
    in_flight: int = 0
    exit_s: float = math.nan
    orphans: list[str] = field(default_factory=list)
    integrity: str = ""
    already_stored: int | None = None
    wall_s: float = math.nan


def kill_window(first_row_s: float, work_s: float, missing: int, total: int, kills_left: int) -> float:
    """Upper end of a run's kill moment: startup plus twice its share of the remaining work.

    Examples
    --------
    >>> kill_window(2.0, 60.0, 40, 80, 4)
    14.0
    """
    return first_row_s + 2.0 * work_s * missing / max(total, 1) / (kills_left + 1)


def _wait_until(proc: subprocess.Popen, t0: float, moment: float) -> bool:
    """Sleep until ``moment`` seconds after ``t0``; False if ``proc`` ended first."""
    while time.monotonic() - t0 < moment:
        if proc.poll() is not None:
            return False
        time.sleep(0.005)
    return proc.poll() is None


def _wait_for_write(proc: subprocess.Popen, db: Path, table: dict[int, str], nth: int, limit_s: float
                    ) -> tuple[str | None, list[Proc]]:
    """Poll the parent's system call until its ``nth`` write or sync on the store (a call seen after none was),
    it ends, or ``limit_s`` passes: the call's name (or None) and the run's processes as last seen (scanned
    twice a second: a scan of /proc outlasts a write)."""
    deadline = time.monotonic() + limit_s
    procs, scanned = session(proc.pid), time.monotonic()
    seen, previous = 0, None
    while time.monotonic() < deadline and proc.poll() is None:
        call = store_syscall(proc.pid, db, table)
        seen += call is not None and previous is None
        if seen >= nth:
            return call, procs
        previous = call
        if call is None and time.monotonic() - scanned > 0.5:
            procs, scanned = session(proc.pid), time.monotonic()
        time.sleep(0.0002)
    return None, procs


def kill_run(proc: subprocess.Popen, attempt: Attempt, db: Path, total: int, t0: float,
             table: dict[int, str]) -> None:
    """Kill ``proc`` as ``attempt`` says (at its moment, or at its nth store write after it) and record what the
    kill hit and how the run's processes went (a run of ``--jobs 1`` has no workers: its agents stand in)."""
    if not _wait_until(proc, t0, attempt.planned_s):
        attempt.phase = "finished"
        return
    if attempt.aim == "write" and table:
        attempt.syscall, procs = _wait_for_write(proc, db, table, attempt.nth_write, limit_s=60.0)
    else:
        procs = session(proc.pid)  # before the system call is read: a scan of /proc outlasts a write
        attempt.syscall = store_syscall(proc.pid, db, table) if table else None
    try:
        if attempt.mode == "group":
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            os.kill(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    attempt.at_s = time.monotonic() - t0
    proc.wait()
    attempt.killed = proc.returncode == -signal.SIGKILL
    if not attempt.killed:  # it finished between the last look and the signal
        attempt.phase = "finished"
        return
    attempt.workers = sum(p.role == "worker" for p in procs)
    attempt.agents = sum(p.role == "agent" for p in procs)
    attempt.phase = "writing" if attempt.syscall else "running" if attempt.workers or attempt.agents else "startup"
    attempt.exit_s, survivors = await_exit(proc.pid, EXIT_GRACE_S)
    attempt.orphans = [f"{p.pid} {p.role}: {p.cmdline[:120]}" for p in survivors]
    kill_all(survivors)
    await_exit(proc.pid, 5.0)
    attempt.rows_after = count(db)
    attempt.in_flight = min(max(attempt.workers, attempt.agents), total - attempt.rows_after)
    attempt.integrity = integrity(db)


def faulted_run(db: Path, suite: Sequence[str], jobs: int, kills: int, seed: int, reference: dict[str, float],
                noop_s: float, workdir: Path) -> tuple[list[Attempt], dict[str, Any]]:
    """Start, kill and resume the command until ``kills`` kills have happened; then let it finish.

    ``reference``: the uninterrupted run's wall time, time to its first row and rows; ``noop_s``: the wall time
    of the command on a finished store (the kill window of a run with nothing left to do)."""
    rng = np.random.default_rng(seed)
    table = WRITE_SYSCALLS.get(platform.machine(), {})
    total = int(reference["rows"])
    work_s = max(reference["wall_s"] - reference["first_row_s"], 0.0)
    attempts: list[Attempt] = []
    made = 0
    while made < kills and len(attempts) < 3 * kills + 10:
        before = count(db)
        mode = ("parent", "group")[made % 2]
        aim = ("timed", "write")[(made // 2) % 2] if before < total else "timed"  # a finished store: no writes
        window = (kill_window(reference["first_row_s"], work_s, total - before, total, kills - made)
                  if before < total else noop_s)
        moment = float(rng.uniform(0.0, window))
        attempt = Attempt(len(attempts), mode, aim, moment, int(rng.integers(1, 4)), rows_before=before)
        log = workdir / f"attempt-{attempt.index:02d}.log"
        t0 = time.monotonic()
        proc = start(db, suite, jobs, log)
        kill_run(proc, attempt, db, total, t0, table)
        attempt.wall_s = time.monotonic() - t0
        if not attempt.killed:
            attempt.rows_after = count(db)
            attempt.integrity = integrity(db)
        said = selected(log)
        attempt.already_stored = said[1] if said else None
        attempts.append(attempt)
        made += attempt.killed
        _print_attempt(attempt)
    t0 = time.monotonic()
    log = workdir / "final.log"
    proc = start(db, suite, jobs, log)
    finish(proc, 20 * reference["wall_s"] + 600)
    said = selected(log)
    final = {"wall_s": time.monotonic() - t0, "already_stored": said[1] if said else None,
             "rows_before": attempts[-1].rows_after if attempts else 0, "rows": count(db), "integrity": integrity(db)}
    return attempts, final


def _print_attempt(a: Attempt) -> None:
    armed = f" #{a.nth_write}, armed at {a.planned_s:.2f} s" if a.aim == "write" else ""
    if not a.killed:
        print(f"  run {a.index:2d}: finished in {a.wall_s:.2f} s, before its kill; rows {a.rows_before} -> "
              f"{a.rows_after}", flush=True)
        return
    print(f"  run {a.index:2d}: killed at {a.at_s:6.2f} s ({a.mode}, {a.aim}{armed}): {a.phase}"
          f"{' in ' + a.syscall if a.syscall else ''}; rows {a.rows_before} -> {a.rows_after}, {a.workers} workers, "
          f"{a.agents} agents, all gone in {a.exit_s:.2f} s{', ORPHANS ' + str(len(a.orphans)) if a.orphans else ''}",
          flush=True)


# --------------------------------------------------------------------------- checks (pure)
def _blank(value: Any) -> bool:
    return value is None or (isinstance(value, str) and not value.strip())


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _number(value: Any) -> bool:
    """A float that is not NaN (``inf`` allowed: e.g. a gain margin without a crossing)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value)


def _identity_problems(row: dict[str, Any]) -> list[str]:
    out = [f"{k} missing" for k in ("cell_id", "problem", "method", "method_id", "status", "access", "origin")
           if _blank(row.get(k))]
    if row.get("status") not in STATUSES:
        out.append(f"status {row.get('status')!r}")
    if not isinstance(row.get("params"), dict) or not isinstance(row.get("seed"), int):
        out.append("params or seed malformed")
    elif row.get("cell_id") != cell_id(row["problem"], row["method"], row["params"], row["seed"]):
        out.append("cell_id does not match (problem, method, params, seed)")
    if not isinstance(row.get("series"), dict) or "label" not in row["series"]:
        out.append("series missing")
    out += [f"{k} missing" for k in (*PROVENANCE_FIELDS, "command") if _blank(row.get(k))]
    if not str(row.get("command") or "").startswith("python -m bench run"):
        out.append("command is not a `bench run` line")
    return out


def _ok_problems(row: dict[str, Any]) -> list[str]:
    out = []
    if row.get("error") is not None:
        out.append("ok row with an error")
    if row.get("stable") is not True or row.get("estimated") is not False:
        out.append("ok row not stable or not scored exactly")
    out += [f"{k} not finite" for k in ("cost", "cost_ratio", "spectral_radius", "lqg_cost", "lqg_m_d",
                                        "synthesis_time", "score_time") if not _finite(row.get(k))]
    out += [f"{k} is NaN" for k in ("alpha", "m_d", "disk_gain_low", "disk_gain_high", "disk_phase_margin_deg",
                                    "gain_margin_low", "gain_margin_high", "phase_margin_deg") if not _number(row.get(k))]
    if not row.get("alpha_loop"):
        out.append("alpha_loop empty")
    controller = row.get("controller")
    if not isinstance(controller, dict) or not {"AK", "BK", "CK", "DK", "dt", "order"} <= set(controller):
        out.append("controller missing")
    if not isinstance(row.get("scorer_version"), int) or not isinstance(row.get("problem_order"), int):
        out.append("scorer_version or problem_order missing")
    if _blank(row.get("solver_status")):
        out.append("solver_status missing")
    if row.get("access") == "model-free" and not all(isinstance(row.get(f"oracle_{k}"), int) for k in
                                                    ("evaluations", "rollouts", "steps", "calls")):
        out.append("model-free row without its oracle counts")
    return out


def incomplete(row: dict[str, Any]) -> list[str]:
    """What is missing from a row for its status (empty: complete), by the row format of `bench.harness.store`.

    Every row: identity columns, a ``cell_id`` that is the hash of its identity, ``series``, provenance and
    ``command``. ``ok``: no error, stable and scored exactly, finite cost, cost ratio, spectral radius,
    reference and timings, margins not NaN, ``alpha_loop``, the controller, ``scorer_version``,
    ``problem_order``, ``solver_status`` and, for a model-free row, the oracle counts. ``failed``,
    ``timeout``, ``skipped``: an error and a ``solver_status``.
    """
    out = _identity_problems(row)
    if row.get("status") == "ok":
        out += _ok_problems(row)
    elif _blank(row.get("error")) or _blank(row.get("solver_status")):
        out.append(f"{row.get('status')} row without its error or solver_status")
    return out


def identity(row: dict[str, Any]) -> str:
    """The cell's identity ``(problem, method, params, seed)`` as canonical JSON."""
    return canonical_json([row["problem"], row["method"], row["params"], row["seed"]])


def same(a: Any, b: Any) -> bool:
    """Exact equality, NaN equal to NaN, through dicts and lists."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def _info(info: Any) -> tuple[Any, list[str]]:
    if not isinstance(info, dict):
        return info, []
    timing = sorted(k for k in info if INFO_TIMING.search(k))
    return {k: v for k, v in info.items() if k not in timing}, timing


def differences(reference: dict[str, Any], row: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Columns of ``row`` that differ from ``reference`` (all but `EXCLUDED`; ``info`` without timing keys),
    and the ``info`` keys left out as timings."""
    cols = [name for name, _ in COLUMNS if name not in EXCLUDED and name != "info"]
    out = [c for c in cols if not same(reference.get(c), row.get(c))]
    (ref_info, t1), (info, t2) = _info(reference.get("info")), _info(row.get("info"))
    if not same(ref_info, info):
        out.append("info")
    return out, sorted(set(t1) | set(t2))


def compare(reference: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Lost, extra and differing rows of ``rows`` against ``reference``, with half-written rows and
    duplicates by identity."""
    ref = {r["cell_id"]: r for r in reference}
    got = {r["cell_id"]: r for r in rows}
    per_column: Counter[str] = Counter()
    differing: dict[str, list[str]] = {}
    timing: set[str] = set()
    for cid in sorted(ref.keys() & got.keys()):
        cols, keys = differences(ref[cid], got[cid])
        timing.update(keys)
        if cols:
            differing[cid] = cols
            per_column.update(cols)
    half = {r["cell_id"]: incomplete(r) for r in rows}
    by_identity = Counter(identity(r) for r in rows)
    return {
        "rows": len(rows), "reference_rows": len(reference),
        "lost": len(ref.keys() - got.keys()), "extra": len(got.keys() - ref.keys()),
        "duplicated_identity": sum(n - 1 for n in by_identity.values() if n > 1),
        "half_written": sum(bool(v) for v in half.values()),
        "half_written_examples": {k: v for k, v in half.items() if v},
        "differing": len(differing), "differing_columns": dict(per_column.most_common()),
        "differing_examples": {_label(got[k]): v for k, v in list(differing.items())[:10]},
        "info_timing_keys_excluded": sorted(timing),
        "statuses": dict(Counter(r["status"] for r in rows)),
    }


def _label(row: dict[str, Any]) -> str:
    return f"{row['problem']} {row['method_id']} seed={row['seed']}"


def duplicated_ids(db: Path) -> int:
    """Rows beyond the first per ``cell_id`` in the table itself (the primary key should make it 0)."""
    conn = sqlite3.connect(str(db), timeout=30.0)
    try:
        return int(conn.execute(f"SELECT COALESCE(SUM(n - 1), 0) FROM (SELECT COUNT(*) AS n FROM {TABLE} "
                                f"GROUP BY cell_id HAVING n > 1)").fetchone()[0])
    finally:
        conn.close()


def rows_of(db: Path) -> list[dict[str, Any]]:
    """Every decoded row of the store."""
    with Store(db) as store:
        return store.rows()


# --------------------------------------------------------------------------- figures
def kill_figures(attempts: Sequence[Attempt]) -> dict[str, Any]:
    """Counts over the kills of ``attempts``: phases, writes hit, cells interrupted, orphans, exit times."""
    killed = [a for a in attempts if a.killed]
    exits = [a.exit_s for a in killed]
    return {
        "kills": len(killed),
        "startup": sum(a.phase == "startup" for a in killed),
        "before_first_row": sum(a.rows_after == a.rows_before for a in killed),
        "writing": sum(a.phase == "writing" for a in killed),
        "write_aimed": sum(a.aim == "write" for a in killed),
        "with_agents": sum(a.agents > 0 for a in killed),
        "cells_interrupted": sum(a.in_flight for a in killed),
        "rows_stored_by_killed_runs": sum(a.rows_after - a.rows_before for a in killed),
        "orphans": sum(len(a.orphans) for a in killed),
        "exit_s_max": max(exits) if exits else 0.0,
        "exit_s_median": float(np.median(exits)) if exits else 0.0,
        "integrity_failures": sum(a.integrity not in ("ok", "no file") for a in attempts),
        "resume_mismatches": sum(a.already_stored is not None and a.already_stored != a.rows_before
                                 for a in attempts),
    }


def machine() -> dict[str, Any]:
    """Cores, processor, platform, Python and the load when the script started."""
    return {"cores": os.cpu_count(), "processor": platform.processor() or platform.machine(),
            "platform": platform.platform(), "python": platform.python_version(),
            "load_average": list(os.getloadavg())}


def verdict(result: dict[str, Any]) -> bool:
    """True when nothing was lost, duplicated, half-written, different, orphaned or corrupted."""
    store, kills, final = result["store"], result["kills"]["all"], result["final"]
    zeros = (store["lost"], store["extra"], store["duplicated_cell_id"], store["duplicated_identity"],
             store["half_written"], store["differing"], store["reference_half_written"], kills["orphans"],
             kills["integrity_failures"], kills["resume_mismatches"])
    return (not any(zeros) and final["integrity"] == "ok" and final["already_stored"] == final["rows_before"]
            and result["noop_faulted"]["to_run"] == 0)


def print_figures(result: dict[str, Any]) -> None:
    """The table of figures on stdout."""
    k, s = result["kills"], result["store"]
    ref, final = result["reference"], result["final"]
    modes = ("all", "parent", "group")
    print(f"\nfault injection: {result['cells']} cells, {result['jobs']} jobs, seed {result['seed']}, "
          f"{result['machine']['cores']} cores ({result['machine']['processor']})")
    print(f"{'kills':<50}" + "".join(f"{m:>8}" for m in modes))
    for key, label in (("kills", "kills"), ("startup", "  during startup (no worker yet)"),
                       ("before_first_row", "  before the run's first row"),
                       ("writing", "  while the parent wrote the store"),
                       ("with_agents", "  with model-free agents running"),
                       ("cells_interrupted", "cells in flight when killed (run again)"),
                       ("rows_stored_by_killed_runs", "rows stored by runs later killed"),
                       ("orphans", "orphan processes (alive after grace)"),
                       ("exit_s_max", "seconds until all processes gone, max"),
                       ("integrity_failures", "integrity_check failures"),
                       ("resume_mismatches", "stored cells computed again")):
        print(f"{label:<50}" + "".join(f"{k[m][key]:>8.2f}" if isinstance(k[m][key], float) else f"{k[m][key]:>8}"
                                       for m in modes))
    print(f"\n{'store, against the uninterrupted run':<50}{'rows':>8}")
    for key, label in (("lost", "rows lost"), ("duplicated_cell_id", "rows duplicated (cell_id)"),
                       ("duplicated_identity", "rows duplicated (problem, method, params, seed)"),
                       ("extra", "extra rows"), ("half_written", "half-written rows"),
                       ("differing", "rows with differing numbers")):
        print(f"{label:<50}{s[key]:>8}")
    if result.get("reference_repeat"):
        print(f"{'reference vs its repeat: differing rows':<50}{result['reference_repeat']['differing']:>8}")
    statuses = ", ".join(f"{n} {st}" for st, n in sorted(s["statuses"].items()))
    print(f"\nrows: {s['rows']} ({statuses}); excluded from the comparison: {', '.join(EXCLUDED)}"
          f"{'; info keys ' + ', '.join(s['info_timing_keys_excluded']) if s['info_timing_keys_excluded'] else ''}")
    faulted_s = sum(a["wall_s"] for a in result["attempts"]) + final["wall_s"]
    print(f"wall: reference {ref['wall_s']:.1f} s (first row at {ref['first_row_s']:.1f} s), no-op rerun "
          f"{result['noop_reference']['wall_s']:.1f} s; faulted {faulted_s:.1f} s over {len(result['attempts']) + 1} "
          f"runs (last run {final['wall_s']:.1f} s, {final['rows'] - final['rows_before']} cells) = "
          f"{faulted_s / ref['wall_s']:.2f} x the reference")
    print(f"verdict: {'PASS' if result['ok'] else 'FAIL'}")


# --------------------------------------------------------------------------- main
def check(args: argparse.Namespace, workdir: Path) -> dict[str, Any]:
    """The whole check in ``workdir``: reference run(s), faulted runs, comparison; returns the figures."""
    suite = SMALL_SUITE if args.small else SUITE
    result: dict[str, Any] = {"command": f"python -m bench run --db DB --jobs {args.jobs} {' '.join(suite)}",
                              "machine": machine(), "seed": args.seed, "jobs": args.jobs, "kills_asked": args.kills}
    ref_db = workdir / "reference.sqlite"
    print(f"reference run: {result['command']}", flush=True)
    result["reference"] = reference_run(ref_db, suite, args.jobs, workdir / "reference.log")
    result["cells"] = int(result["reference"]["rows"])
    result["noop_reference"] = noop_run(ref_db, suite, args.jobs, workdir / "reference-noop.log")
    reference = rows_of(ref_db)
    if args.repeat_reference:
        repeat_db = workdir / "reference-repeat.sqlite"
        result["reference_repeat_run"] = reference_run(repeat_db, suite, args.jobs, workdir / "repeat.log")
        result["reference_repeat"] = compare(reference, rows_of(repeat_db))
    print(f"  {result['cells']} rows in {result['reference']['wall_s']:.1f} s; faulted runs:", flush=True)
    db = workdir / "faulted.sqlite"
    attempts, result["final"] = faulted_run(db, suite, args.jobs, args.kills, args.seed, result["reference"],
                                            result["noop_reference"]["wall_s"], workdir)
    result["attempts"] = [asdict(a) for a in attempts]
    result["noop_faulted"] = noop_run(db, suite, args.jobs, workdir / "faulted-noop.log")
    result["kills"] = {"all": kill_figures(attempts),
                       **{m: kill_figures([a for a in attempts if a.mode == m]) for m in ("parent", "group")}}
    store = compare(reference, rows_of(db))
    store["duplicated_cell_id"] = duplicated_ids(db)
    store["reference_half_written"] = compare(reference, reference)["half_written"]
    result["store"] = store
    result["ok"] = verdict(result)
    return result


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20, help="SIGKILLs to make before the last run finishes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    ap.add_argument("--jobs", type=int, default=2, help="--jobs of the runs")
    ap.add_argument("--workdir", type=Path, default=None, help="stores and logs (default: a temporary folder)")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    ap.add_argument("--repeat-reference", action="store_true",
                    help="run the reference twice and compare the two (determinism)")
    ap.add_argument("--small", action="store_true", help="the 12-cell Doyle suite instead of the 81-cell one")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    if args.workdir is None:
        with tempfile.TemporaryDirectory(prefix="lqgbench-faults-") as tmp:
            result = check(args, Path(tmp))
    else:
        args.workdir.mkdir(parents=True, exist_ok=True)
        result = check(args, args.workdir)
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2, default=str) + "\n")
    print(json.dumps(result, indent=2, default=str) if args.json else "", end="")
    print_figures(result)
    return result


if __name__ == "__main__":
    sys.exit(0 if main()["ok"] else 1)
