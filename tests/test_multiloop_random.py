"""The multiloop disk margin on random MIMO closed loops, against slycot's ``ab13dd`` and ``ab13md``.

Loops 0-29 of the family of `multiloop_reference.SEED` (the first 30 of the 200 that
``benchmarks/multiloop_accuracy.py`` runs): two of each pair of input count (2, 3, 4) and kind
(`multiloop_reference.KINDS`: generic, lightly damped, repeated modes, repeated plant modes,
decoupled), closed-loop orders 4-60. The reference's grid is smaller than the benchmark's (`GRID`
uniform points plus each pole's angle), still refined by Brent at its largest peaks.
"""

from __future__ import annotations

import numpy as np
import pytest

slycot = pytest.importorskip("slycot")

from bench.kernel.margins import MultiloopDiskMargin, multiloop_disk_margin  # noqa: E402
from multiloop_reference import (  # noqa: E402
    SEED,
    MuReference,
    RandomLoop,
    destabilises,
    random_loops,
    reference_sup_mu,
    unstructured_alpha,
)

COUNT = 30
GRID = 1000
# ab13dd returns a gain g it evaluated, after its level test at (1 + tol) g found no unit-circle
# eigenvalue: g <= ||S - I/2||_inf <= (1 + tol) g. With tol = 1e-12 the reference 1/g is at or above
# the true unstructured margin and at most 1e-12 relative above it, so alpha_low below 1/g by more than
# 1e-12 relative is below the true unstructured margin: a certificate looser than the identity scaling.
AB13DD_TOL = 1e-12
UNSTRUCTURED_SLACK = 1e-12
# For up to three complex scalars mu equals its D-scaled bound; ab13md's own accuracy (its internal
# threshold 100 sqrt(eps), about 1.5e-6) and Brent in frequency leave the reference well inside this.
AGREEMENT = 1e-5
BRACKET = 1e-6
CLOSED_FRACTION = 0.95


class Checked:
    """One loop with the margin under test and both references."""

    def __init__(self, loop: RandomLoop) -> None:
        self.loop = loop
        self.result: MultiloopDiskMargin = multiloop_disk_margin(*loop.realisation, loop.dt)
        self.unstructured, _ = unstructured_alpha(*loop.realisation, tol=AB13DD_TOL)
        self.reference: MuReference = reference_sup_mu(*loop.realisation, points=GRID)

    def __repr__(self) -> str:
        L = self.loop
        return f"loop {L.index} (m={L.m}, {L.kind}, order {L.order}, dt={L.dt})"


@pytest.fixture(scope="module")
def checked() -> list[Checked]:
    return [Checked(loop) for loop in random_loops(COUNT, SEED)]


def test_the_loops_cover_the_cases(checked):
    cases = {(c.loop.m, c.loop.kind) for c in checked}
    assert len(cases) == 15
    orders = [c.loop.order for c in checked]
    assert min(orders) >= 4 and max(orders) <= 60
    assert all(c.loop.spectral_radius < 0.9995 for c in checked)
    assert max(c.loop.spectral_radius for c in checked) > 0.99  # lightly damped loops are there


def test_the_certificate_is_never_looser_than_the_identity_scaling(checked):
    bad = [(c, c.result.alpha_low / c.unstructured - 1) for c in checked
           if c.result.alpha_low < c.unstructured * (1 - UNSTRUCTURED_SLACK)]
    assert not bad, bad


def test_the_bracket_is_ordered(checked):
    bad = [(c, c.result.alpha_low, c.result.alpha_high) for c in checked
           if not c.result.alpha_low <= c.result.alpha_high]
    assert not bad, bad


def test_both_ends_agree_with_the_d_scaled_reference_up_to_three_channels(checked):
    bad = []
    for c in checked:
        if c.loop.m <= 3:
            low = c.result.alpha_low / c.reference.alpha - 1
            high = c.result.alpha_high / c.reference.alpha - 1
            if max(abs(low), abs(high)) > AGREEMENT:
                bad.append((c, low, high))
    assert not bad, bad


def test_brackets_close_or_say_why(checked):
    gaps = [c.result.alpha_high / c.result.alpha_low - 1 for c in checked]
    for c, gap in zip(checked, gaps):
        assert c.result.gap == pytest.approx(gap, rel=1e-9, abs=1e-15), c
    open_ = [(c, gap, c.result.gap_reason) for c, gap in zip(checked, gaps) if gap > BRACKET]
    assert len(open_) <= (1 - CLOSED_FRACTION) * len(checked), open_
    assert all(reason for _, _, reason in open_), open_
    assert all(c.result.gap_reason == "" for c, gap in zip(checked, gaps) if gap <= BRACKET)


def test_the_perturbation_destabilises(checked):
    bad = []
    for c in checked:
        r = c.result
        residual = destabilises(*c.loop.realisation, r.frequency_high * c.loop.dt, r.perturbation)
        if residual > 1e-9 or not np.allclose(np.abs(r.perturbation), r.alpha_high, rtol=1e-9):
            bad.append((c, residual, r.alpha_high, np.abs(r.perturbation)))
    assert not bad, bad
