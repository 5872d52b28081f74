"""The problem table of docs/problems.md: ``python -m problems.table`` prints it (markdown).

One row per registered problem (order, inputs, outputs, ``Ts`` and why, noise and weights,
regularisations, the optimal LQG cost and its disk gain margin), then the COMPleib plants that are not
posed and why. Scoring the largest plants' LQG loops takes a few minutes.
"""

from __future__ import annotations

import sys

import numpy as np

import problems
from bench.kernel.scoring import lqg_reference
from problems import compleib


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def row(name: str) -> list[str]:
    """The table row of problem ``name``."""
    p = problems.get(name)
    ref = lqg_reference(p)
    cross = ", ".join(k for k, v in (("N", p.N), ("S", p.S)) if np.any(v)) or "—"
    if name in compleib.NAMES:
        ps = compleib.posing(name)
        why = f"0.5/omega, omega = {ps.omega:.3g} rad/s ({ps.omega_from})"
        noise = "rule (problems.compleib)"
        reg = ps.regularisations()
    else:
        why = "see the problem's notes"
        noise = "per problem (notes)"
        reg = "—"
    return [f"`{name}`", f"{p.n_states} / {p.n_inputs} / {p.n_outputs}", f"{p.Ts:g}", why, noise, cross, reg,
            _fmt(ref.cost), _fmt(ref.m_d)]


def main() -> None:
    head = ["name", "n / m / p", "Ts (s)", "why this Ts", "noise and weights", "cross terms", "regularisations",
            "J_lqg", "m_d (LQG)"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for name in problems.names():
        print("| " + " | ".join(row(name)) + " |", flush=True)
    print()
    print("COMPleib plants not posed:")
    print()
    for name, why in compleib.NOT_POSED.items():
        print(f"- `{name}` ({compleib.load(name).n_states} states): {why}.")


if __name__ == "__main__":
    sys.exit(main())
