"""The results store: one SQLite file (WAL mode), one row per cell, written as each cell finishes.

Only the parent process writes. Each row is one ``INSERT OR REPLACE`` in its own transaction
(``synchronous=FULL``), so a run killed at any moment (Ctrl-C, ``kill -9``) keeps every finished
cell and never a half-written row; rerunning resumes by skipping the stored ``cell_id``\\ s.

Row format
----------
`Store.rows` returns plain dicts, the format every report and figure consumes:

- identity: ``cell_id``, ``problem``, ``method``, ``method_id``, ``params`` (dict), ``seed``,
  ``status`` (``"ok"``, ``"failed"``, ``"timeout"``, ``"skipped"``), ``error`` (str or None);
- what the method declares: ``access`` (``"model-based"``, ``"model-free"``, or ``"external"`` for a
  controller or policy scored by `bench.harness.submit`) and ``series`` (dict: ``label``, ``style``
  ``"pareto"``/``"points"``, ``split`` values, ``reference``; see `bench.toolkit.method.Series`), so
  that the report groups rows without knowing any method;
- the problem's reference: ``lqg_cost`` (``J_LQG``) and ``lqg_m_d`` (the optimal LQG controller's
  disk margin), and ``problem_order`` (int: the plant's number of states), stored with every row whose
  problem loaded; ``problem_order`` is None in rows written before the column existed;
- every field of `bench.kernel.scoring.Scores` under its own name (``stable``, ``cost``, ``cost_ratio``,
  ``alpha``, ``m_d``, ``disk_gain_low``, ..., ``alpha_loop`` as a list, ``extra`` as a dict);
  ``inf`` round-trips, NaN is stored as NULL and read back as ``nan``; rows that were never
  scored have ``stable=None``, ``alpha_loop=[]`` and ``nan`` in every float score;
- how the scores were obtained: ``estimated`` (False: exact, by `bench.score`; True: by simulation,
  `bench.toolkit.estimated_margins`; None for rows written before the column existed or never
  scored); for estimated rows ``cost_ci_low`` / ``cost_ci_high`` (95% interval of the simulated
  cost), ``delay_margin_steps`` / ``delay_margin_s`` and ``bounds`` (dict: column name to ``">="``
  or ``"<="`` for every stored number that is a bound because a margin search stopped at its cap);
  the disk-margin columns of an estimated row are ``nan`` (not estimated), and so is every margin
  of an unstable external row (never ``m_d = 1``);
- ``controller``: ``Controller.to_dict()`` (``AK``, ``BK``, ``CK``, ``DK``, ``dt``, ``order``) or None;
- synthesis facts: ``synthesis_time`` (s), ``iterations``, ``evaluations`` (as the method reports
  them), ``oracle_evaluations``, ``oracle_rollouts``, ``oracle_steps``, ``oracle_calls`` (a model-free
  row's use of its environment, counted by the harness: `bench.toolkit.environment.Usage`; None for
  model-based rows), ``converged``,
  ``solver_status`` (what the solver or search reported, or why it did not run), ``info`` (dict),
  ``score_time`` (s) and ``scorer_version`` (`bench.kernel.scoring.SCORER_VERSION` of the scorer that
  computed the scores; None for rows scored before versions were recorded or never scored);
- scores over the input-perturbation set of a row trained against one (a method's
  ``perturbation_parameter``) or asked for (``score``/``rescore --support-level``):
  ``support_level`` (list, ``b_i`` per input), ``stable_over_support`` (bool, None if undetermined),
  ``cost_expected``, ``cost_worst`` (``inf`` unless stable over the set), ``support_certificate`` (how
  stability was decided) and ``support_tolerance`` (`bench.kernel.support`); None / ``nan`` otherwise;
- ``origin``: ``"built-in"``, ``"plugin"`` (a method installed through an entry point), ``"external"`` (a
  controller scored with ``bench score``), ``"unknown"``; None for rows written before the column existed;
- provenance: the keys of `bench.harness.provenance.FIELDS` and ``command`` (the CLI line that ran it);
- ``warnings`` (list of ``{"category", "message", "count"}``): the warnings raised while the cell ran
  (a library's convergence warning is also named in ``solver_status``); ``[]`` where none was raised
  or the row was written before the column existed.

Readers and writers
-------------------
``Store(path)`` opens for writing (creating the file, its table and any column added to the schema
since); ``Store(path, readonly=True)`` opens an existing file read-only (SQLite ``mode=ro``: nothing
is created or changed, so a read-only file, or one on a read-only disk, can be shown, exported and
reported). A file that is not a results store, or is damaged, raises `StoreError` naming the file and
the damage, at open or at the first query that meets it.

Claims: two runs on one file
----------------------------
A run claims the cells it is about to compute (`Store.claim`: one transaction that skips cells
already stored and cells another live run has claimed), keeps its claims alive with a heartbeat
(`Store.touch`), and drops each claim in the same transaction that writes the cell's row. A second
``bench run`` on the same file therefore computes only the cells nobody else is computing. A claim
is stale, and taken over, when its owner's heartbeat is older than `STALE_S` seconds or its owner
is a process of this host that no longer exists (a run killed with ``kill -9``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import socket
import sqlite3
import time
import urllib.parse
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from bench.harness.provenance import FIELDS as PROVENANCE_FIELDS
from bench.kernel.errors import InvalidDataError
from bench.kernel.scoring import Scores

DEFAULT_PATH = "lqgbench.sqlite"
TABLE = "results"
CLAIMS = "claims"
STATUSES = ("ok", "failed", "timeout", "skipped")
#: Seconds after its last heartbeat that a run's claims are stale (it beats every `HEARTBEAT_S`).
STALE_S = 120.0
HEARTBEAT_S = 20.0
#: Seconds a writer waits for another writer's transaction before giving up.
BUSY_TIMEOUT_S = 60.0


def _score_columns() -> list[tuple[str, str]]:
    cols = []
    for f in dataclasses.fields(Scores):
        t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        kind = {"bool": "bool", "float": "real", "int": "int", "str": "text"}.get(t, "json")
        cols.append((f.name, kind))
    return cols


#: (name, kind) of every column; kind is one of text, int, real, bool, json.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("cell_id", "text"), ("problem", "text"), ("method", "text"), ("method_id", "text"), ("params", "json"),
    ("seed", "int"), ("status", "text"), ("error", "text"), ("access", "text"), ("origin", "text"),
    ("series", "json"),
    *_score_columns(), ("lqg_cost", "real"), ("lqg_m_d", "real"), ("problem_order", "int"),
    ("estimated", "bool"), ("cost_ci_low", "real"), ("cost_ci_high", "real"), ("delay_margin_steps", "int"),
    ("delay_margin_s", "real"), ("bounds", "json"),
    ("controller", "json"), ("synthesis_time", "real"), ("iterations", "int"), ("evaluations", "int"),
    ("oracle_evaluations", "int"), ("oracle_rollouts", "int"), ("oracle_steps", "int"), ("oracle_calls", "int"),
    ("converged", "bool"), ("solver_status", "text"), ("info", "json"), ("score_time", "real"),
    ("scorer_version", "int"), ("support_level", "json"), ("stable_over_support", "bool"), ("cost_expected", "real"),
    ("cost_worst", "real"), ("support_certificate", "text"), ("support_tolerance", "real"),
    *((name, "text") for name in PROVENANCE_FIELDS), ("command", "text"), ("warnings", "json"),
)
_KIND = dict(COLUMNS)
_SQL_TYPE = {"text": "TEXT", "int": "INTEGER", "real": "REAL", "bool": "INTEGER", "json": "TEXT"}
_JSON_EMPTY: dict[str, Any] = {"alpha_loop": [], "extra": {}, "info": {}, "params": {}, "series": {}, "bounds": {},
                               "warnings": []}


def to_jsonable(value: Any) -> Any:
    """Convert numpy arrays/scalars and tuples to plain Python (for JSON); anything else unknown to str."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def canonical_json(value: Any) -> str:
    """Sorted-key, compact JSON (NaN/Infinity tokens allowed): the stored and hashed form."""
    return json.dumps(to_jsonable(value), sort_keys=True, separators=(",", ":"))


def _encode(name: str, value: Any) -> Any:
    kind = _KIND[name]
    if value is None:
        return None
    if kind == "json":
        return canonical_json(value)
    if kind == "bool":
        return int(bool(value))
    if kind == "real":
        v = float(value)
        return None if math.isnan(v) else v  # SQLite stores inf as REAL; NaN becomes NULL
    if kind == "int":
        return int(value)
    return str(value)


def _decode(name: str, value: Any) -> Any:
    kind = _KIND.get(name, "text")
    if kind == "real":
        return math.nan if value is None else float(value)
    if kind == "json":
        if value is None:
            empty = _JSON_EMPTY.get(name)
            return None if empty is None else type(empty)()
        return json.loads(value)
    if kind == "bool":
        return None if value is None else bool(value)
    return value


class StoreError(InvalidDataError):
    """A results file that cannot be used: not a results store, damaged, or locked by another writer.

    The message names the file and what is wrong with it (one line)."""

    def __init__(self, path: Path, reason: str) -> None:
        self.path = path
        super().__init__("--db", f"results file {str(path)!r} {reason}")


#: SQLite error texts that mean the file itself is bad, not the query.
_DAMAGE = ("malformed", "not a database", "disk i/o", "file is encrypted", "corrupt")


def _owner_alive(host: str, pid: int) -> bool:
    """Whether a claim's owner may still run: a process of another host is assumed alive (its heartbeat
    decides); on this host, whether the pid exists."""
    if host != socket.gethostname():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


@dataclasses.dataclass(frozen=True)
class Claimed:
    """What `Store.claim` did: the cells now claimed by the caller, and those another live run holds
    (``held``: a description of each owner, ``"pid P on HOST since HH:MM:SS"``, with its count)."""

    cell_ids: list[str]
    held: dict[str, int]


class Store:
    """The results database.

    Parameters
    ----------
    path : str or Path
        SQLite file. For writing it is created (with its table) if missing; columns added to the
        schema since the file was created (e.g. a new `Scores` field) are added on open.
    readonly : bool
        Open an existing file read-only: nothing is created or written (`rows`, `count`, `cell_ids`
        only). Columns the file lacks read back as in rows never scored.

    Raises
    ------
    StoreError
        The file is missing (read-only), not a results store, or damaged; the message names it.

    Examples
    --------
    >>> import tempfile, os
    >>> with Store(os.path.join(tempfile.mkdtemp(), "db.sqlite")) as store:
    ...     store.write({"cell_id": "x", "problem": "doyle", "method": "lqg", "method_id": "lqg",
    ...                  "params": {}, "seed": 0, "status": "failed", "error": "boom"})
    ...     [(r["status"], r["cost"]) for r in store.rows()]
    [('failed', nan)]
    """

    def __init__(self, path: str | Path = DEFAULT_PATH, *, readonly: bool = False) -> None:
        self.path = Path(path)
        self.readonly = readonly
        self._conn: sqlite3.Connection | None = None
        if self.path.is_dir():
            raise InvalidDataError("--db", f"{self.path} is a directory, not a database file")
        if readonly and not self.path.is_file():
            raise InvalidDataError("--db", f"no results file {str(self.path)!r} (run `python -m bench run "
                                           f"--db {self.path}` first)")
        if not self.path.parent.exists():
            raise InvalidDataError("--db", f"folder {self.path.parent} does not exist")
        try:
            if readonly:
                tables = self._open_readonly()
                if TABLE not in tables:
                    raise StoreError(self.path, f"is an SQLite file without a {TABLE!r} table: not a results file")
            else:
                self._conn = sqlite3.connect(str(self.path), timeout=BUSY_TIMEOUT_S, isolation_level=None)
                self._conn.execute("PRAGMA journal_mode=WAL")
                self._conn.execute("PRAGMA synchronous=FULL")
                self._create()
        except sqlite3.DatabaseError as exc:
            self.close()
            raise self._error(exc) from None
        except BaseException:
            self.close()
            raise

    def _open_readonly(self) -> set[str]:
        """Connect read-only (``mode=ro``); where SQLite cannot create the WAL index beside a file it may not
        write (a read-only folder), open it as immutable instead, which needs neither. Returns the tables."""
        base = f"file:{urllib.parse.quote(str(self.path.resolve()))}?mode=ro"
        try:
            return self._connect_readonly(base)
        except sqlite3.OperationalError as exc:
            if "readonly" not in str(exc).lower():
                raise
            self.close()
        return self._connect_readonly(base + "&immutable=1")

    def _connect_readonly(self, uri: str) -> set[str]:
        self._conn = sqlite3.connect(uri, uri=True, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        return {r[0] for r in self._conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}

    def _error(self, exc: sqlite3.DatabaseError) -> StoreError:
        text = str(exc)
        if any(word in text.lower() for word in _DAMAGE):
            return StoreError(self.path, f"is damaged ({text}); restore it from a copy, or recover what is "
                                         f"readable with `sqlite3 {self.path} .recover`")
        if "readonly" in text.lower() or "read-only" in text.lower():
            return StoreError(self.path, f"cannot be written ({text}); `show`, `export` and `report` read it")
        if "locked" in text.lower() or "busy" in text.lower():
            return StoreError(self.path, f"stayed locked by another process for {BUSY_TIMEOUT_S:g} s ({text})")
        return StoreError(self.path, f"is not a usable SQLite results file ({text})")

    def _execute(self, sql: str, args: Iterable[Any] = ()) -> list[tuple[Any, ...]]:
        """Run one statement and fetch all its rows (SQLite meets damage while reading them, too)."""
        return self._query(sql, args)[1]

    def _query(self, sql: str, args: Iterable[Any] = ()) -> tuple[list[str], list[tuple[Any, ...]]]:
        """Column names and all rows of one statement."""
        if self._conn is None:
            raise InvalidDataError("store", f"{self.path} is closed")
        try:
            cur = self._conn.execute(sql, list(args))
            return [d[0] for d in cur.description or ()], cur.fetchall()
        except sqlite3.DatabaseError as exc:
            raise self._error(exc) from None

    def check(self) -> None:
        """Read the whole file once (SQLite's ``quick_check``): damage anywhere raises `StoreError` now rather
        than at the query that meets it (the command line checks every file it opens)."""
        result = self._execute("PRAGMA quick_check")
        problems = [line.strip() for r in result if r[0] != "ok" for line in str(r[0]).splitlines()
                    if line.strip() and not line.startswith("***")]
        if problems:
            more = f" and {len(problems) - 1} more" if len(problems) > 1 else ""
            raise StoreError(self.path, f"is damaged ({problems[0]}{more}); restore it from a copy, or recover "
                                        f"what is readable with `sqlite3 {self.path} .recover`")

    def copy_to(self, dest: str | Path) -> Path:
        """Write a compact, checked copy of the results to ``dest`` (SQLite ``VACUUM INTO``; claims
        are left out), replacing ``dest`` only once the copy is complete. Returns ``dest``."""
        self.check()
        dest = Path(dest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        partial = dest.with_name(dest.name + ".partial")
        partial.unlink(missing_ok=True)
        self._execute("VACUUM INTO ?", [str(partial)])
        copy = sqlite3.connect(str(partial), isolation_level=None)
        try:
            copy.execute("PRAGMA journal_mode=DELETE")  # one self-contained file, no -wal beside it
            copy.execute(f"DROP TABLE IF EXISTS {CLAIMS}")
            copy.execute("VACUUM")
        finally:
            copy.close()
        os.replace(partial, dest)
        return dest

    def _create(self) -> None:
        cols = ", ".join(f"{n} {_SQL_TYPE[k]}" + (" PRIMARY KEY" if n == "cell_id" else "") for n, k in COLUMNS)
        self._execute(f"CREATE TABLE IF NOT EXISTS {TABLE} ({cols})")
        have = {r[1] for r in self._execute(f"PRAGMA table_info({TABLE})")}
        for name, kind in COLUMNS:
            if name not in have:
                self._execute(f"ALTER TABLE {TABLE} ADD COLUMN {name} {_SQL_TYPE[kind]}")
        self._execute(f"CREATE INDEX IF NOT EXISTS idx_{TABLE}_pm ON {TABLE} (problem, method)")
        self._execute(f"CREATE TABLE IF NOT EXISTS {CLAIMS} (cell_id TEXT PRIMARY KEY, owner TEXT NOT NULL, "
                      f"host TEXT, pid INTEGER, started REAL, heartbeat REAL)")

    def _writable(self) -> None:
        if self.readonly:
            raise InvalidDataError("store", f"{self.path} was opened read-only")

    def _transaction(self, statements: Iterable[tuple[str, Sequence[Any]]]) -> None:
        """Run ``statements`` in ONE write transaction: all take effect, or none."""
        self._writable()
        conn = self._conn
        assert conn is not None
        try:
            with conn:  # BEGIN ... COMMIT (rolled back if anything raises)
                conn.execute("BEGIN IMMEDIATE")
                for sql, values in statements:
                    conn.execute(sql, list(values))
        except sqlite3.DatabaseError as exc:
            raise self._error(exc) from None

    # ------------------------------------------------------------------ writing
    def write(self, row: Mapping[str, Any], *, release: str | None = None) -> None:
        """Insert (or replace) one finished cell, in one transaction. Unknown keys are an error.

        ``release``: a claim owner (`claim`) whose claim of this cell is dropped in the same transaction."""
        self.write_many([row], release=release)

    @staticmethod
    def _check(row: Mapping[str, Any]) -> None:
        unknown = set(row) - set(_KIND)
        if unknown:
            raise InvalidDataError("row", f"unknown columns {sorted(unknown)}")
        for key in ("cell_id", "problem", "method", "status"):
            if not row.get(key):
                raise InvalidDataError(f"row.{key}", "is required")
        if row["status"] not in STATUSES:
            raise InvalidDataError("row.status", f"must be one of {STATUSES}, got {row['status']!r}")

    def write_many(self, rows: Iterable[Mapping[str, Any]], *, release: str | None = None) -> int:
        """Insert (or replace) several rows in ONE transaction: all of them are stored, or none.

        Returns the number of rows written. Each row is checked as by `write` before any is written;
        ``release`` as for `write`.
        """
        rows = list(rows)
        statements: list[tuple[str, Sequence[Any]]] = []
        for row in rows:
            self._check(row)
            names = list(row)
            statements.append((f"INSERT OR REPLACE INTO {TABLE} ({', '.join(names)}) "
                               f"VALUES ({', '.join('?' for _ in names)})", [_encode(n, row[n]) for n in names]))
            if release is not None:
                statements.append((f"DELETE FROM {CLAIMS} WHERE cell_id = ? AND owner = ?", [row["cell_id"], release]))
        self._transaction(statements)
        return len(rows)

    def delete(self, problem: str | Iterable[str] | None = None, method: str | Iterable[str] | None = None, *,
               statuses: Iterable[str] | None = None, seeds: Iterable[int] | None = None,
               cell_ids: Iterable[str] | None = None) -> int:
        """Delete the rows matching every given filter (as for `rows`), in one transaction; returns how many."""
        ids = [r["cell_id"] for r in self.rows(problem, method, statuses=statuses, seeds=seeds, cell_ids=cell_ids)]
        for start in range(0, len(ids), 500):
            chunk = ids[start:start + 500]
            self._transaction([(f"DELETE FROM {TABLE} WHERE cell_id IN ({', '.join('?' for _ in chunk)})", chunk)])
        return len(ids)

    # ------------------------------------------------------------------ claims
    def claim(self, cell_ids: Sequence[str], owner: str, *, replace: Iterable[str] = ()) -> Claimed:
        """Claim the cells of ``cell_ids`` that are free, in one transaction.

        A cell is free when no live run claims it (stale claims are dropped first: see the module
        docstring) and it is not stored, or stored with a status in ``replace`` (``("failed",
        "timeout")`` for ``--retry-failed``, every status for ``--force``).

        Returns
        -------
        Claimed
        """
        self._writable()
        conn = self._conn
        assert conn is not None
        now, host, pid = time.time(), socket.gethostname(), os.getpid()
        replace = set(replace)
        try:
            with conn:
                conn.execute("BEGIN IMMEDIATE")
                for other, o_host, o_pid, beat in conn.execute(
                        f"SELECT DISTINCT owner, host, pid, heartbeat FROM {CLAIMS} WHERE owner != ?", [owner]).fetchall():
                    if now - (beat or 0.0) > STALE_S or not _owner_alive(o_host, int(o_pid or 0)):
                        conn.execute(f"DELETE FROM {CLAIMS} WHERE owner = ?", [other])
                held_rows = conn.execute(f"SELECT cell_id, host, pid, started FROM {CLAIMS} WHERE owner != ?",
                                         [owner]).fetchall()
                held_by = {c: f"pid {p} on {h} since {time.strftime('%H:%M:%S', time.localtime(t or 0))}"
                           for c, h, p, t in held_rows}
                stored = dict(conn.execute(f"SELECT cell_id, status FROM {TABLE}").fetchall())
                mine, held = [], {}
                for cid in dict.fromkeys(cell_ids):
                    if cid in held_by:
                        held[held_by[cid]] = held.get(held_by[cid], 0) + 1
                    elif cid not in stored or stored[cid] in replace:
                        mine.append(cid)
                conn.executemany(f"INSERT OR REPLACE INTO {CLAIMS} (cell_id, owner, host, pid, started, heartbeat) "
                                 f"VALUES (?, ?, ?, ?, ?, ?)", [(c, owner, host, pid, now, now) for c in mine])
        except sqlite3.DatabaseError as exc:
            raise self._error(exc) from None
        return Claimed(mine, held)

    def touch(self, owner: str) -> None:
        """Renew the heartbeat of ``owner``'s claims."""
        self._transaction([(f"UPDATE {CLAIMS} SET heartbeat = ? WHERE owner = ?", [time.time(), owner])])

    def release(self, owner: str) -> None:
        """Drop every claim of ``owner`` (a run that ends, finished or interrupted)."""
        self._transaction([(f"DELETE FROM {CLAIMS} WHERE owner = ?", [owner])])

    def claims(self) -> dict[str, str]:
        """Cell id -> owner of every current claim (stale ones included)."""
        if self.readonly and CLAIMS not in {r[0] for r in self._execute("SELECT name FROM sqlite_master")}:
            return {}
        return dict(self._execute(f"SELECT cell_id, owner FROM {CLAIMS}"))

    # ------------------------------------------------------------------ reading
    def cell_ids(self, statuses: Iterable[str] | None = None) -> set[str]:
        """Stored cell ids, optionally only those with one of ``statuses``."""
        if statuses is None:
            cur = self._execute(f"SELECT cell_id FROM {TABLE}")
        else:
            st = list(statuses)
            cur = self._execute(f"SELECT cell_id FROM {TABLE} WHERE status IN ({', '.join('?' for _ in st)})", st)
        return {r[0] for r in cur}

    def rows(self, problem: str | Iterable[str] | None = None, method: str | Iterable[str] | None = None,
             *, cell_ids: Iterable[str] | None = None, statuses: Iterable[str] | None = None,
             seeds: Iterable[int] | None = None) -> list[dict[str, Any]]:
        """Decoded rows (see the module docstring), ordered by problem, method id, seed.

        Parameters
        ----------
        problem : str or iterable of str, optional
            Keep only these problems.
        method : str or iterable of str, optional
            Keep only these methods, each given by name (``ltr``) or full method id (``ltr[q=10]``).
        cell_ids : iterable of str, optional
            Keep only these cells.
        statuses : iterable of str, optional
            Keep only rows with one of these statuses (`STATUSES`).
        seeds : iterable of int, optional
            Keep only these seeds.
        """
        wanted = None
        if cell_ids is not None and not isinstance(cell_ids, str):
            cell_ids = list(cell_ids)
            if len(cell_ids) > 500:  # beyond SQLite's bound-variable limit on old builds: filter here
                wanted, cell_ids = set(cell_ids), None
        where, args = [], []
        for cols, value in ((("problem",), problem), (("method", "method_id"), method), (("cell_id",), cell_ids),
                            (("status",), statuses), (("seed",), seeds)):
            if value is None:
                continue
            values = [value] if isinstance(value, (str, int)) else list(value)
            if not values:
                return []
            marks = ", ".join("?" for _ in values)
            where.append("(" + " OR ".join(f"{c} IN ({marks})" for c in cols) + ")")
            args.extend(values * len(cols))
        sql = f"SELECT * FROM {TABLE}" + (f" WHERE {' AND '.join(where)}" if where else "")
        sql += " ORDER BY problem, method_id, seed, cell_id"
        names, records = self._query(sql, args)
        missing = [n for n, _ in COLUMNS if n not in names]  # an older file opened read-only
        try:
            rows = [{**{n: _decode(n, v) for n, v in zip(names, r)}, **{n: _decode(n, None) for n in missing}}
                    for r in records]
        except ValueError as exc:  # a stored JSON value that does not parse
            raise StoreError(self.path, f"is damaged (a stored value does not parse: {exc})") from None
        return rows if wanted is None else [r for r in rows if r["cell_id"] in wanted]

    def distinct(self, *columns: str) -> dict[str, set[Any]]:
        """The distinct stored values of each of ``columns`` (names of `COLUMNS`)."""
        for name in columns:
            if name not in _KIND:
                raise InvalidDataError("column", f"unknown column {name!r}")
        return {name: {r[0] for r in self._execute(f"SELECT DISTINCT {name} FROM {TABLE}") if r[0] is not None}
                for name in columns}

    def count(self) -> int:
        """Number of stored rows."""
        return int(self._execute(f"SELECT COUNT(*) FROM {TABLE}")[0][0])

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Close the connection (idempotent)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
