"""Accuracy of the multiloop disk margin on random MIMO closed loops, against slycot's ab13dd and ab13md.

The loops are those of ``tests/multiloop_reference.py`` (`random_loops`): random stable discrete
plants with 2-4 inputs closed by their detuned LQG controllers, closed-loop orders 4-60, generic,
lightly damped (poles of modulus 0.99-0.999) and with repeated modes; ``tests/test_multiloop_random.py``
checks the first 24 of them. For each loop, `bench.kernel.margins.multiloop_disk_margin` against:

- ``alpha_unstructured = 1 / ||S - I/2||_inf`` (ab13dd, tol 1e-12): ``alpha_low`` must not be below
  it by more than 1e-12 relative (the certificate is never looser than the identity scaling);
- ``alpha_ref = 1 / sup`` of ab13md's D-scaled bound over a dense grid (``--points`` uniform angles
  plus each pole's angle) refined by Brent at its largest peaks: for up to three channels ``mu``
  equals that bound and both ends must agree with ``alpha_ref`` to 1e-5 relative;
- the bracket ``alpha_high / alpha_low - 1`` must be at most 1e-6 on at least 95% of the loops, each
  other one with a ``gap_reason``;
- the destabilising perturbation: ``|det(I - M Delta)| / (1 + ||M Delta||)`` at ``frequency_high``.

Prints one row per number of inputs and the failures. Run from the repository root:
``python benchmarks/multiloop_accuracy.py [--count 200] [--seed 0] [--points 2000] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from bench.kernel.margins import multiloop_disk_margin  # noqa: E402
from multiloop_reference import (  # noqa: E402
    SEED,
    destabilises,
    random_loop,
    reference_sup_mu,
    unstructured_alpha,
)

AB13DD_TOL = 1e-12
UNSTRUCTURED_SLACK = 1e-12
AGREEMENT = 1e-5
BRACKET = 1e-6
CLOSED_FRACTION = 0.95
DESTABILISES = 1e-9


@dataclass
class Row:
    """One loop's figures."""

    index: int
    m: int
    kind: str
    order: int
    dt: float
    spectral_radius: float
    alpha_low: float
    alpha_high: float
    alpha_unstructured: float
    alpha_ref: float
    gap: float
    gap_reason: str
    frequency: float
    frequency_ref: float
    destabilises: float
    seconds: float
    ref_seconds: float
    ab13md_calls: int
    ab13md_seconds: float

    @property
    def versus_unstructured(self) -> float:
        return self.alpha_low / self.alpha_unstructured - 1

    @property
    def low_error(self) -> float:
        return self.alpha_low / self.alpha_ref - 1

    @property
    def high_error(self) -> float:
        return self.alpha_high / self.alpha_ref - 1

    def failures(self) -> list[str]:
        """The checks this loop fails."""
        out = []
        if self.alpha_low < self.alpha_unstructured * (1 - UNSTRUCTURED_SLACK):
            out.append(f"alpha_low/unstructured-1={self.versus_unstructured:.3e}")
        if not self.alpha_low <= self.alpha_high:
            out.append("alpha_low > alpha_high")
        if self.m <= 3 and abs(self.low_error) > AGREEMENT:
            out.append(f"alpha_low/ref-1={self.low_error:.3e}")
        if self.m <= 3 and abs(self.high_error) > AGREEMENT:
            out.append(f"alpha_high/ref-1={self.high_error:.3e}")
        if self.gap > BRACKET and not self.gap_reason:
            out.append(f"gap {self.gap:.3e} without gap_reason")
        if not self.destabilises <= DESTABILISES:
            out.append(f"|det(I - M Delta)| residual {self.destabilises:.1e}")
        return out

    def label(self) -> str:
        return f"loop {self.index} (m={self.m}, {self.kind}, order {self.order}, dt={self.dt})"


def run_loop(seed: int, index: int, points: int) -> Row:
    """Build loop ``index`` of the family of ``seed``, run the margin and both references on it."""
    loop = random_loop(seed, index)
    S = loop.realisation
    start = time.perf_counter()
    r = multiloop_disk_margin(*S, loop.dt)
    seconds = time.perf_counter() - start
    unstructured, _ = unstructured_alpha(*S, tol=AB13DD_TOL)
    ref = reference_sup_mu(*S, points=points)
    return Row(index=loop.index, m=loop.m, kind=loop.kind, order=loop.order, dt=loop.dt,
               spectral_radius=loop.spectral_radius, alpha_low=r.alpha_low, alpha_high=r.alpha_high,
               alpha_unstructured=unstructured, alpha_ref=ref.alpha, gap=r.alpha_high / r.alpha_low - 1,
               gap_reason=getattr(r, "gap_reason", ""), frequency=r.frequency, frequency_ref=ref.theta / loop.dt,
               destabilises=destabilises(*S, r.frequency_high * loop.dt, r.perturbation), seconds=seconds,
               ref_seconds=ref.seconds, ab13md_calls=ref.calls, ab13md_seconds=ref.ab13md_seconds)


def summary(rows: list[Row]) -> list[dict]:
    """One line per number of inputs (and one for all)."""
    out = []
    for m in sorted({r.m for r in rows}) + [0]:
        group = [r for r in rows if m in (0, r.m)]
        agreeing = [r for r in group if r.m <= 3]
        open_ = [r for r in group if r.gap > BRACKET]
        out.append({
            "m": m or "all",
            "loops": len(group),
            "orders": f"{min(r.order for r in group)}-{max(r.order for r in group)}",
            "worst_low_vs_unstructured": min(r.versus_unstructured for r in group),
            "worst_low_vs_ref": max((abs(r.low_error) for r in agreeing), default=math.nan),
            "worst_high_vs_ref": max((abs(r.high_error) for r in agreeing), default=math.nan),
            "m4_low_vs_ref": max((abs(r.low_error) for r in group if r.m > 3), default=math.nan),
            "closed": len(group) - len(open_),
            "worst_gap": max(r.gap for r in group),
            "gap_reasons": dict(Counter(r.gap_reason or "(none)" for r in open_)),
            "worst_destabilises": max(r.destabilises for r in group),
            "seconds_per_loop": sum(r.seconds for r in group) / len(group),
            "max_seconds": max(r.seconds for r in group),
            "ref_seconds_per_loop": sum(r.ref_seconds for r in group) / len(group),
            "ab13md_ms_per_call": 1e3 * sum(r.ab13md_seconds for r in group)
            / max(1, sum(r.ab13md_calls for r in group)),
        })
    return out


def print_table(lines: list[dict]) -> None:
    head = ("m", "loops", "orders", "min low/unstr-1", "max|low/ref-1|", "max|high/ref-1|", "closed<=1e-6",
            "max gap", "max det res", "s/loop", "max s", "ref s/loop", "ab13md ms")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for d in lines:
        low = f"{d['worst_low_vs_ref']:.2e}" if d["m"] != 4 else f"({d['m4_low_vs_ref']:.2e})"
        high = f"{d['worst_high_vs_ref']:.2e}" if d["m"] != 4 else "n/a"
        cells = (str(d["m"]), str(d["loops"]), d["orders"], f"{d['worst_low_vs_unstructured']:.3e}", low, high,
                 f"{d['closed']}/{d['loops']}", f"{d['worst_gap']:.2e}", f"{d['worst_destabilises']:.1e}",
                 f"{d['seconds_per_loop']:.3f}", f"{d['max_seconds']:.2f}", f"{d['ref_seconds_per_loop']:.2f}",
                 f"{d['ab13md_ms_per_call']:.2f}")
        print("| " + " | ".join(cells) + " |")
    print("(m=4: alpha_low against the D-scaled reference in parentheses, for information; mu may lie below"
          " its D-scaled bound there, so alpha_high is not compared)")
    for d in lines:
        if d["gap_reasons"]:
            print(f"gap_reason of the open brackets, m={d['m']}: {d['gap_reasons']}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=200, help="loops (default 200)")
    parser.add_argument("--seed", type=int, default=SEED, help=f"family seed (default {SEED}, the test's)")
    parser.add_argument("--points", type=int, default=2000, help="uniform reference grid points (default 2000)")
    parser.add_argument("--json", metavar="FILE", help="also write every loop's figures and the summary here")
    args = parser.parse_args(argv)

    rows = []
    for i in range(args.count):
        rows.append(run_loop(args.seed, i, args.points))
        print(f"\r{i + 1}/{args.count}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    lines = summary(rows)
    print_table(lines)
    failing = [(r, r.failures()) for r in rows if r.failures()]
    open_count = sum(r.gap > BRACKET for r in rows)
    print(f"\nbrackets <= {BRACKET:g}: {len(rows) - open_count}/{len(rows)}"
          f" (needed: {math.ceil(CLOSED_FRACTION * len(rows))})")
    print(f"loops failing a check: {len(failing)}")
    for r, what in failing:
        print(f"  {r.label()}: " + "; ".join(what))
    if args.json:
        payload = {"seed": args.seed, "count": args.count, "points": args.points,
                   "summary": lines, "loops": [asdict(r) | {"failures": r.failures()} for r in rows]}
        Path(args.json).write_text(json.dumps(payload, indent=1, default=float), encoding="utf-8")
    closed_ok = len(rows) - open_count >= CLOSED_FRACTION * len(rows)
    return 0 if not failing and closed_ok else 1


if __name__ == "__main__":
    sys.exit(main())
