"""The perturbation knob's own objective: gradient search against pure random search at equal oracle use.

The knob (training with input perturbations of level ``b``) optimises the expected cost over the
input gains ``1 + U[-b, b]``. Every ``rl-search`` row trained at ``b > 0`` carries that number exactly,
``cost_expected`` (`bench.kernel.support`: infinite unless the loop is stable for every gain of the
support). This script compares, per problem and level, three searches on it:

- ``gradient``: the seed's Algorithm 1 as the paper suite runs it (``perturbation=episode``, sampled
  plants, the paper's ``n_init`` and ``n_steps``);
- ``random``: pure random search, the same draws and the same sampled objective with ``n_steps=0``,
  given as many oracle evaluations as the gradient search used (median over its seeds);
- ``support``: the gradient search on the exact expectation over the whole support
  (``perturbation=support``, the paper suite's second entry).

``plan`` prints the ``python -m bench run`` commands of the random-search cells, their ``n_init``
chosen from the stored gradient rows so that the evaluations match: a random search of ``N`` draws
costs ``N`` screening evaluations, ``n_pert`` for each nominally stabilising draw, and ``n_pert + 1``
for each of the twice ``N f`` candidates of the final ranking, with the fractions ``f`` measured by the
gradient rows themselves (``info``). Without ``plan`` the script reads the results and prints, per
problem and level: median oracle evaluations, trials stable over the whole support, median and best
``cost_expected / J_LQG`` of those, and which search wins (the lower median over trials, a trial
unstable on the support counting as infinite; neither when both medians are infinite).

Run: ``python benchmarks/knob_search.py --db lqgbench.sqlite plan`` (then the printed commands), and
``python benchmarks/knob_search.py --db lqgbench.sqlite [--problems doyle,flexible]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
from typing import Any

from bench.doc_tables import knob_groups, knob_objective
from bench.harness.store import Store


def matched_draws(gradient: list[dict[str, Any]]) -> int:
    """``n_init`` of a random search using the gradient rows' median oracle evaluations (two digits)."""
    done = [r for r in gradient if r.get("oracle_evaluations")]
    if not done:
        raise SystemExit("no gradient row with oracle_evaluations: run the paper suite first")
    budget = statistics.median(r["oracle_evaluations"] for r in done)
    n_pert = done[0]["params"]["n_pert"]
    f_nominal = statistics.median(r["info"]["nominally_stabilising_inits"] / r["info"]["n_init"] for r in done)
    f_finite = statistics.median(r["info"]["stabilising_inits"] / r["info"]["n_init"] for r in done)
    per_draw = 1.0 + f_nominal * n_pert + 2.0 * f_finite * (n_pert + 1)
    n = budget / per_draw
    digits = max(0, int(math.floor(math.log10(n))) - 1)
    return int(round(n / 10 ** digits) * 10 ** digits)


def plan(groups: dict, problems: list[str] | None, db: str) -> None:
    for (problem, b), kinds in sorted(groups.items()):
        if problems and problem not in problems or "gradient" not in kinds:
            continue
        seeds = sorted(r["seed"] for r in kinds.get("support", [])) or [0, 1, 2, 3, 4]
        print(f"python -m bench run --db {db} --problems {problem} --methods rl-search --param b={b:g} "
              f"--param n_init={matched_draws(kinds['gradient'])} --param n_steps=0 "
              f"--seeds {min(seeds)}-{max(seeds)}")


def compare(groups: dict, problems: list[str] | None) -> None:
    print("problem   b    search    trials  median evals  stable/support  median E[J]/J*  best E[J]/J*")
    for (problem, b), kinds in sorted(groups.items()):
        if problems and problem not in problems:
            continue
        medians, shares = {}, {}
        for kind in ("gradient", "random", "support"):
            rows = kinds.get(kind, [])
            if not rows:
                continue
            values = sorted(knob_objective(r) for r in rows)
            finite = [v for v in values if math.isfinite(v)]
            evals = [r["oracle_evaluations"] for r in rows if r.get("oracle_evaluations")]
            medians[kind] = statistics.median(values)
            shares[kind] = len(finite) / len(rows)
            print(f"{problem:<9} {b:<4g} {kind:<9} {len(rows):>6}  {statistics.median(evals) if evals else 0:>12.3g}"
                  f"  {len(finite):>6}/{len(rows):<7}  {medians[kind]:>14.5g}  "
                  f"{min(finite) if finite else math.inf:>12.5g}")
        if "gradient" in medians and "random" in medians:
            g, r = medians["gradient"], medians["random"]
            if math.isinf(g) and math.isinf(r):
                verdict = (f"neither: most trials of both are unstable on the support (stable: gradient "
                           f"{shares['gradient']:.0%}, random {shares['random']:.0%})")
            else:
                verdict = f"{'gradient' if g < r else 'random'} wins on the knob's objective (median)"
            print(f"{'':<15}at equal evaluations, {verdict}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", required=True)
    parser.add_argument("--problems", default=None, help="comma-separated (default doyle,flexible)")
    parser.add_argument("what", nargs="?", choices=("plan", "compare"), default="compare")
    args = parser.parse_args()
    problems = args.problems.split(",") if args.problems else None
    with Store(args.db, readonly=True) as store:
        groups = knob_groups(store.rows(method="rl-search"))
    if args.what == "plan":
        plan(groups, problems, args.db)
    else:
        compare(groups, problems)


if __name__ == "__main__":
    main()
