"""rl-robust against structured-frontier at the same target: cost ratio per (problem, target, seed).

Reads a results file (nothing is run). A pair is one problem, one target (``m_d`` or ``m_d_factor``,
as given) and one seed where ``structured-frontier`` stored a scored controller: the target is
reachable by the model-based search of the same policy class. For each ``rl-robust`` oracle found,
the script prints the cost ratio ``J(rl-robust) / J(structured-frontier)`` of every pair (``failed``
where rl-robust stored no scored controller), whether rl-robust's scored margin meets the target, and
the summary: pairs, pairs within 5% and 10%, pairs where it is cheaper, pairs it failed. For every
absolute target (``m_d``) it also prints, per problem, the median over seeds of each method's cost
ratio and the cheapest ``rl-search`` trial (any parameters) whose scored margin is at least the target.

Run: ``python benchmarks/rl_robust_vs_frontier.py --db lqgbench.sqlite [--problems AC1,HE1] [--suite compleib-small]``
"""

from __future__ import annotations

import argparse
import math
import statistics
from collections import defaultdict
from typing import Any

from bench.harness.store import Store
from problems import compleib

_TARGET_KEYS = ("m_d", "m_d_factor")


def _target(row: dict[str, Any]) -> tuple[str, float]:
    """The target a row was asked for: ``("m_d", value)`` if absolute, else ``("m_d_factor", value)``."""
    params = row["params"]
    if params.get("m_d"):
        return "m_d", float(params["m_d"])
    return "m_d_factor", float(params["m_d_factor"])


def _scored(row: dict[str, Any]) -> bool:
    return row["status"] == "ok" and math.isfinite(row.get("cost_ratio") or math.nan)


def compare(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Per rl-robust oracle, the pairs (see the module docstring)."""
    frontier = {(r["problem"], _target(r), r["seed"]): r for r in rows
                if r["method"] == "structured-frontier" and _scored(r)}
    out: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        if r["method"] != "rl-robust" or r["status"] == "skipped":
            continue
        key = (r["problem"], _target(r), r["seed"])
        ref = frontier.get(key)
        if ref is None:
            continue
        kind, value = key[1]
        wanted = value if kind == "m_d" else value * float(r["lqg_m_d"])
        ok = _scored(r)
        out[r["params"].get("oracle", "exact")].append({
            "problem": r["problem"], "target": f"{kind}={value:g}", "seed": r["seed"],
            "ratio": r["cost_ratio"] / ref["cost_ratio"] if ok else math.inf,
            "met": bool(ok and r["m_d"] >= wanted * (1 - 1e-9)), "m_d": r["m_d"] if ok else math.nan,
            "target_m_d": wanted, "error": None if ok else str(r.get("error") or r["status"]).splitlines()[0][:90]})
    return out


def absolute_summary(rows: list[dict[str, Any]], searches: list[dict[str, Any]]) -> list[str]:
    """Lines: per problem and absolute target, median cost ratios and the cheapest rl-search trial above it."""
    groups: dict[tuple[str, float], dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        kind, value = _target(r)
        if kind == "m_d" and _scored(r) and r["status"] != "skipped":
            label = r["method"] + (f" ({r['params'].get('oracle')})" if r["method"] == "rl-robust" else "")
            groups[(r["problem"], value)][label].append(r["cost_ratio"] if r["m_d"] >= value * (1 - 1e-9)
                                                        else math.inf)
    lines = []
    for (problem, value), by in sorted(groups.items()):
        trials = [t["cost_ratio"] for t in searches if t["problem"] == problem and _scored(t) and t["m_d"] >= value]
        medians = ", ".join(f"{label} {statistics.median(v):.4g} (n={len(v)})" for label, v in sorted(by.items()))
        best = f"{min(trials):.4g} of {len(trials)} trials at or above" if trials else "no trial reaches it"
        lines.append(f"{problem} m_d >= {value:g}: {medians}; cheapest rl-search trial {best}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", required=True, help="results file")
    parser.add_argument("--problems", help="only these problems (comma-separated)")
    parser.add_argument("--suite", choices=("compleib-small",), help="only the problems of this suite")
    args = parser.parse_args()
    with Store(args.db) as store:
        wanted = None
        if args.problems:
            wanted = args.problems.split(",")
        elif args.suite == "compleib-small":
            wanted = list(compleib.small_names())
        rows = store.rows(problem=wanted, method=["rl-robust", "structured-frontier"])
        searches = store.rows(problem=sorted({r["problem"] for r in rows}), method="rl-search")
    for oracle, pairs in sorted(compare(rows).items()):
        print(f"rl-robust oracle={oracle} against structured-frontier ({len(pairs)} pairs where the frontier "
              f"reached the target)")
        print(f"{'problem':<20} {'target':<16} {'seed':>4} {'ratio':>8} {'m_d':>9} {'target m_d':>10}  note")
        for p in pairs:
            ratio = "failed" if not math.isfinite(p["ratio"]) else f"{p['ratio']:.4f}"
            note = p["error"] or ("" if p["met"] else "below target")
            print(f"{p['problem']:<20} {p['target']:<16} {p['seed']:>4} {ratio:>8} {p['m_d']:>9.5g} "
                  f"{p['target_m_d']:>10.5g}  {note}")
        n = len(pairs)
        within = lambda tol: sum(p["ratio"] <= 1 + tol and p["met"] for p in pairs)  # noqa: E731
        print(f"pairs {n}: within 5% and meeting the target {within(0.05)}, within 10% {within(0.10)}, "
              f"cheaper than the frontier {sum(p['ratio'] < 1 - 1e-6 for p in pairs)}, "
              f"below target {sum(not p['met'] and math.isfinite(p['ratio']) for p in pairs)}, "
              f"failed {sum(not math.isfinite(p['ratio']) for p in pairs)}\n")
    for line in absolute_summary(rows, searches):
        print(line)


if __name__ == "__main__":
    main()
