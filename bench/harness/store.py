"""The results store: one SQLite file (WAL mode), one row per cell, written as each cell finishes.

Only the parent process writes. Each row is one ``INSERT OR REPLACE`` in its own transaction
(``synchronous=FULL``), so a run killed at any moment (Ctrl-C, ``kill -9``) keeps every finished
cell and never a half-written row; rerunning resumes by skipping the stored ``cell_id``s.

Row format
----------
`Store.rows` returns plain dicts, the format every report and figure consumes:

- identity: ``cell_id``, ``problem``, ``method``, ``method_id``, ``params`` (dict), ``seed``,
  ``status`` (``"ok"``, ``"failed"``, ``"timeout"``, ``"skipped"``), ``error`` (str or None);
- what the method declares: ``access`` (``"model-based"``, ``"model-free"``, or ``"external"`` for a
  controller or policy scored by `bench.harness.submit`) and ``series`` (dict: ``label``, ``style``
  ``"pareto"``/``"points"``, ``split`` values, ``reference``; see `bench.toolkit.method.Series`), so
  that the report groups rows without knowing any method;
- the problem's reference: ``lqg_cost`` (``J_lqg``) and ``lqg_m_d`` (the optimal LQG controller's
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
- provenance: the keys of `bench.harness.provenance.FIELDS` and ``command`` (the CLI line that ran it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sqlite3
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from bench.harness.provenance import FIELDS as PROVENANCE_FIELDS
from bench.kernel.errors import InvalidDataError
from bench.kernel.scoring import Scores

DEFAULT_PATH = "lqgbench.sqlite"
TABLE = "results"
STATUSES = ("ok", "failed", "timeout", "skipped")


def _score_columns() -> list[tuple[str, str]]:
    cols = []
    for f in dataclasses.fields(Scores):
        t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        kind = "bool" if t == "bool" else "real" if t in ("float", "int") else "json"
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
    *((name, "text") for name in PROVENANCE_FIELDS), ("command", "text"),
)
_KIND = dict(COLUMNS)
_SQL_TYPE = {"text": "TEXT", "int": "INTEGER", "real": "REAL", "bool": "INTEGER", "json": "TEXT"}
_JSON_EMPTY: dict[str, Any] = {"alpha_loop": [], "extra": {}, "info": {}, "params": {}, "series": {}, "bounds": {}}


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


class Store:
    """The results database.

    Parameters
    ----------
    path : str or Path
        SQLite file; created (with its table) if missing. Columns added to the schema since the
        file was created (e.g. a new `Scores` field) are added on open.

    Examples
    --------
    >>> import tempfile, os
    >>> with Store(os.path.join(tempfile.mkdtemp(), "db.sqlite")) as store:
    ...     store.write({"cell_id": "x", "problem": "doyle", "method": "lqg", "method_id": "lqg",
    ...                  "params": {}, "seed": 0, "status": "failed", "error": "boom"})
    ...     [(r["status"], r["cost"]) for r in store.rows()]
    [('failed', nan)]
    """

    def __init__(self, path: str | Path = DEFAULT_PATH) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise InvalidDataError("--db", f"{self.path} is a directory, not a database file")
        if not self.path.parent.exists():
            raise InvalidDataError("--db", f"folder {self.path.parent} does not exist")
        try:
            self._conn = sqlite3.connect(str(self.path), timeout=30.0, isolation_level=None)
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA synchronous=FULL")
            self._create()
        except sqlite3.DatabaseError as exc:
            raise InvalidDataError("--db", f"{self.path} is not a usable SQLite results file ({exc})") from None

    def _create(self) -> None:
        cols = ", ".join(f"{n} {_SQL_TYPE[k]}" + (" PRIMARY KEY" if n == "cell_id" else "") for n, k in COLUMNS)
        self._conn.execute(f"CREATE TABLE IF NOT EXISTS {TABLE} ({cols})")
        have = {r[1] for r in self._conn.execute(f"PRAGMA table_info({TABLE})")}
        for name, kind in COLUMNS:
            if name not in have:
                self._conn.execute(f"ALTER TABLE {TABLE} ADD COLUMN {name} {_SQL_TYPE[kind]}")
        self._conn.execute(f"CREATE INDEX IF NOT EXISTS idx_{TABLE}_pm ON {TABLE} (problem, method)")

    # ------------------------------------------------------------------ writing
    def write(self, row: Mapping[str, Any]) -> None:
        """Insert (or replace) one finished cell, in one transaction. Unknown keys are an error."""
        self.write_many([row])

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

    def write_many(self, rows: Iterable[Mapping[str, Any]]) -> int:
        """Insert (or replace) several rows in ONE transaction: all of them are stored, or none.

        Returns the number of rows written. Each row is checked as by `write` before any is written.
        """
        rows = list(rows)
        statements = []
        for row in rows:
            self._check(row)
            names = list(row)
            statements.append((f"INSERT OR REPLACE INTO {TABLE} ({', '.join(names)}) "
                               f"VALUES ({', '.join('?' for _ in names)})", [_encode(n, row[n]) for n in names]))
        with self._conn:  # BEGIN ... COMMIT (rolled back if anything raises)
            self._conn.execute("BEGIN IMMEDIATE")
            for sql, values in statements:
                self._conn.execute(sql, values)
        return len(rows)

    # ------------------------------------------------------------------ reading
    def cell_ids(self, statuses: Iterable[str] | None = None) -> set[str]:
        """Stored cell ids, optionally only those with one of ``statuses``."""
        if statuses is None:
            cur = self._conn.execute(f"SELECT cell_id FROM {TABLE}")
        else:
            st = list(statuses)
            cur = self._conn.execute(f"SELECT cell_id FROM {TABLE} WHERE status IN ({', '.join('?' for _ in st)})",
                                     st)
        return {r[0] for r in cur}

    def rows(self, problem: str | Iterable[str] | None = None, method: str | Iterable[str] | None = None,
             *, cell_ids: Iterable[str] | None = None) -> list[dict[str, Any]]:
        """Decoded rows (see the module docstring), ordered by problem, method id, seed.

        Parameters
        ----------
        problem, method : str or iterable of str, optional
            Keep only these problems / methods.
        cell_ids : iterable of str, optional
            Keep only these cells.
        """
        wanted = None
        if cell_ids is not None and not isinstance(cell_ids, str):
            cell_ids = list(cell_ids)
            if len(cell_ids) > 500:  # beyond SQLite's bound-variable limit on old builds: filter here
                wanted, cell_ids = set(cell_ids), None
        where, args = [], []
        for col, value in (("problem", problem), ("method", method), ("cell_id", cell_ids)):
            if value is None:
                continue
            values = [value] if isinstance(value, str) else list(value)
            if not values:
                return []
            where.append(f"{col} IN ({', '.join('?' for _ in values)})")
            args.extend(values)
        sql = f"SELECT * FROM {TABLE}" + (f" WHERE {' AND '.join(where)}" if where else "")
        sql += " ORDER BY problem, method_id, seed, cell_id"
        cur = self._conn.execute(sql, args)
        names = [d[0] for d in cur.description]
        rows = [{n: _decode(n, v) for n, v in zip(names, r)} for r in cur]
        return rows if wanted is None else [r for r in rows if r["cell_id"] in wanted]

    def count(self) -> int:
        """Number of stored rows."""
        return int(self._conn.execute(f"SELECT COUNT(*) FROM {TABLE}").fetchone()[0])

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Close the connection (idempotent)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None  # type: ignore[assignment]

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
