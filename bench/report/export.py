"""Row export: every stored row as JSON lines or CSV.

Numbers that JSON cannot hold: ``nan`` is written as ``null`` (CSV: empty), ``inf`` / ``-inf`` as
the strings ``"inf"`` / ``"-inf"``. In CSV, nested values (``params``, ``series``, ``controller``,
``alpha_loop``, ``info``, ``extra``) are JSON text.
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any, Iterable, TextIO

from bench.kernel.errors import InvalidDataError


def _plain(value: Any) -> Any:
    if isinstance(value, float):
        if math.isnan(value):
            return None
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return value
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def export(rows: Iterable[dict[str, Any]], fmt_: str, stream: TextIO) -> int:
    """Write rows as ``jsonl`` or ``csv`` (see the module docstring); returns the number written."""

    rows = list(rows)
    if fmt_ == "jsonl":
        for r in rows:
            stream.write(json.dumps(_plain(r), allow_nan=False) + "\n")
    elif fmt_ == "csv":
        keys = list(dict.fromkeys(k for r in rows for k in r))
        writer = csv.DictWriter(stream, fieldnames=keys, lineterminator="\n")
        writer.writeheader()
        for r in rows:
            flat = {}
            for k, v in _plain(r).items():
                flat[k] = json.dumps(v, allow_nan=False) if isinstance(v, (dict, list)) else ("" if v is None else v)
            writer.writerow(flat)
    else:
        raise InvalidDataError("--format", f"must be csv or jsonl, got {fmt_!r}")
    return len(rows)


def export_text(rows: Iterable[dict[str, Any]], fmt_: str) -> str:
    """`export` into a string."""
    buf = io.StringIO()
    export(rows, fmt_, buf)
    return buf.getvalue()
