"""Robustness margins at the plant input: disk margins and classical gain/phase margins.

Conventions (python-control's; docs/conventions.md): the loop broken at the plant input is
``L = -K P`` with negative feedback, ``S = S_i = (I + L)^-1`` the input sensitivity (``S`` below).
The disk margin for skew ``sigma`` is ``alpha = 1 / ||S + (sigma - 1)/2 I||_inf`` (``sigma = 0``:
symmetric, ``||S - I/2||``), the disk gain margin ``m_d = (2 + alpha) / (2 - alpha)`` (the seed's
"disk margin") and the disk phase margin ``2 atan(alpha / 2)``. ``M = S + (sigma - 1)/2 I`` is the
matrix of the multiloop analysis.
Every computation on one closed loop shares one Schur form of its state matrix
(`bench.kernel.lti.SchurSystem`).

Tolerances, one constant each:

- SISO (and loop-at-a-time) disk margin: the norm ``g`` comes with the certificate
  ``g <= ||S + (sigma-1)/2||_inf <= g (1 + 2 HINF_TOL)`` (`bench.kernel.lti.HINF_TOL` = 1e-10), so
  ``alpha = 1/g`` is at or above the true margin by at most `DISK_MARGIN_TOL` = 2e-10 relative;
- multiloop disk margin (all channels at once): ``alpha_low <= alpha* <= alpha_high``, with
  ``alpha_low`` certified on the whole frequency axis and the branch and bound stopped at the
  relative tolerance `MULTILOOP_TOL` = 1e-7 (`multiloop_disk_margin`);
- classical margins: crossings are accepted where ``|Im L| <= PHASE_CROSSING_TOL max(1, |L|)``
  (1e-6) and ``| |L| - 1 | < GAIN_CROSSING_TOL`` (1e-5).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from bench.kernel.lti import (
    HINF_TOL,
    SchurForm,
    SchurSystem,
    band_hinf_norm,
    bands_above,
    eigenvalues,
    hinf_norm_of,
    schur_system,
    start_frequencies,
    to_rad_s,
)
from bench.kernel.mu import mu_lower, mu_upper

#: A SISO disk margin ``alpha = 1/g`` is certified by `bench.kernel.lti.hinf_norm_of`:
#: ``g <= ||S + (sigma-1)/2||_inf <= g (1 + 2 HINF_TOL)``, so ``alpha`` is at or above the true margin
#: and never above it (nor above any gridded value) by more than this relative amount.
DISK_MARGIN_TOL = 2.0 * HINF_TOL
#: Relative tolerance of the multiloop branch and bound: ``alpha_low = 1 / ((1 + MULTILOOP_TOL) mu_best)``
#: with ``mu_best`` the largest per-frequency D-scaled bound found, certified on the whole axis.
MULTILOOP_TOL = 1e-7
#: The multiloop bracket counts as closed when ``alpha_high / alpha_low - 1 <= BRACKET_TOL``; a wider one
#: carries its reason (`MultiloopDiskMargin.gap_reason`).
BRACKET_TOL = 1e-6
#: Tolerance of the identity-scaling (unstructured) norm that floors the multiloop certificate: the
#: Bruinsma-Steinbuch iteration is quadratic, so this costs about one more level test than `HINF_TOL`.
IDENTITY_TOL = 1e-13
#: A candidate phase crossover is accepted where ``|Im L| <= PHASE_CROSSING_TOL max(1, |L|)``.
PHASE_CROSSING_TOL = 1e-6
#: A candidate gain crossover is accepted where ``| |L| - 1 | < GAIN_CROSSING_TOL``.
GAIN_CROSSING_TOL = 1e-5
# Peaks of the gridded upper bound maximised in frequency before the branch and bound.
_REFINE_PEAKS = 3
# Only peaks at least this fraction of the grid's largest are refined.
_REFINE_FRACTION = 0.97
# Refined peaks at which the lower bound of mu is computed.
_LOWER_BOUND_PEAKS = 3
# Relative frequency overlap of neighbouring bands of the certificate (see `_MuSearch.certify`).
_OVERLAP = 1e-6
# Hamiltonian level tests of the branch and bound: this many plus this many per channel, times
# _CHEAP_TESTS_FACTOR below closed-loop order _CHEAP_ORDER, where one test (an eigenvalue problem of
# order 2n) takes milliseconds.
_MAX_TESTS_BASE = 40
_MAX_TESTS_PER_CHANNEL = 10
_CHEAP_ORDER = 100
_CHEAP_TESTS_FACTOR = 4


@dataclass(frozen=True)
class DiskMargin:
    """A disk margin and what it guarantees.

    Attributes
    ----------
    alpha : float
        Disk size; 0 for an unstable loop.
    skew : float
        Disk skew sigma.
    frequency : float
        Frequency (rad/s) of the worst case.
    """

    alpha: float
    skew: float = 0.0
    frequency: float = float("nan")

    @property
    def m_d(self) -> float:
        """The disk gain margin ``(2 + alpha)/(2 - alpha)`` of the symmetric disk (the seed's "disk margin"; inf for alpha >= 2)."""
        return disk_gain_range(self.alpha, self.skew)[1]

    @property
    def gain_range(self) -> tuple[float, float]:
        """Simultaneous gain variations ``[low, high]`` tolerated by the disk."""
        return disk_gain_range(self.alpha, self.skew)

    @property
    def phase_margin_deg(self) -> float:
        """Phase variation (degrees) tolerated by the disk."""
        return disk_phase_margin_deg(self.alpha, self.skew)


def alpha_of(m_d: float) -> float:
    """Disk size ``alpha = 2 (m_d - 1)/(m_d + 1)`` of the seed's symmetric gain margin ``m_d`` (2 for ``m_d = inf``).

    Examples
    --------
    >>> round(alpha_of(1.2), 6), round(m_d_of(alpha_of(1.2)), 12)
    (0.181818, 1.2)
    """
    return 2.0 if math.isinf(m_d) else 2.0 * (m_d - 1.0) / (m_d + 1.0)


def m_d_of(alpha: float) -> float:
    """Inverse of `alpha_of`: ``m_d = (2 + alpha)/(2 - alpha)`` (``inf`` for ``alpha >= 2``)."""
    return math.inf if alpha >= 2.0 else (2.0 + alpha) / (2.0 - alpha)


def disk_gain_range(alpha: float, skew: float = 0.0) -> tuple[float, float]:
    """Gain interval ``[(2 - a(1 - s))/(2 + a(1 + s)), (2 + a(1 - s))/(2 - a(1 + s))]`` of a disk.

    Follows Seiler, Packard & Gahinet, 'An introduction to disk margins', IEEE CSM 2020, eq. (9).
    """
    if alpha <= 0:
        return (1.0, 1.0)
    low = (2.0 - alpha * (1.0 - skew)) / (2.0 + alpha * (1.0 + skew))
    den = 2.0 - alpha * (1.0 + skew)
    high = (2.0 + alpha * (1.0 - skew)) / den if den > 0 else np.inf
    return (max(low, 0.0), high)


def disk_phase_margin_deg(alpha: float, skew: float = 0.0) -> float:
    """Disk-based phase margin in degrees (Seiler, Packard & Gahinet 2020, eq. (10)).

    For ``skew = 0`` this is ``2 atan(alpha / 2)``.
    """
    if alpha <= 0:
        return 0.0
    if skew == 0.0:
        return float(np.degrees(2.0 * np.arctan(alpha / 2.0)))
    lo, hi = disk_gain_range(alpha, skew)
    # The disk's boundary circle: centre c, radius r on the real axis through [lo, hi].
    hi = hi if np.isfinite(hi) else 1e12
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    if r >= c:  # disk contains 0 ... unbounded phase variation
        return 180.0
    cosang = (1.0 + c * c - r * r) / (2.0 * c)
    if abs(cosang) > 1.0:
        return 180.0 if c < 1 else 0.0
    return float(np.degrees(np.arccos(cosang)))


def sensitivity_disk_margin(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                            dt: float | None, skew: float = 0.0) -> DiskMargin:
    """Disk margin from a stable realisation of the sensitivity ``S`` (square)."""
    return sensitivity_margin(schur_system(SchurForm(A, dt), B, C, D), skew)


def sensitivity_margin(S: SchurSystem, skew: float = 0.0) -> DiskMargin:
    """Disk margin ``1/||S + (sigma-1)/2 I||_inf`` of a stable sensitivity held as a `SchurSystem`."""
    shift = 0.5 * (skew - 1.0) * np.eye(S.D.shape[0])
    norm = hinf_norm_of(S.with_feedthrough(S.D + shift))
    return DiskMargin(alpha=1.0 / norm.value if norm.value > 0 else np.inf, skew=skew,
                      frequency=float(norm.frequency))


@dataclass(frozen=True)
class ScalingBand:
    """One band of the multiloop certificate: on ``low <= w <= high`` (rad/s) the constant scaling
    ``D = diag(scaling)`` keeps ``sigma_max(D (S + (sigma-1)/2 I) D^-1)`` at or below the certified level."""

    low: float
    high: float
    scaling: tuple[float, ...]


@dataclass(frozen=True)
class MultiloopDiskMargin:
    """The all-channels-at-once disk margin ``alpha*``, bracketed: ``alpha_low <= alpha* <= alpha_high``.

    Attributes
    ----------
    alpha_low : float
        Certified lower bound: ``1 / gamma`` with ``gamma`` a certified upper bound on
        ``sup_w mu(S + (sigma-1)/2 I)`` over the whole frequency axis (`bands`).
    alpha_high : float
        Upper bound: ``1 / rho(Q M)`` for a diagonal unitary ``Q`` at ``frequency_high``, the size of a
        destabilising diagonal complex perturbation of the disk's kind.
    skew : float
        Disk skew sigma.
    frequency : float
        Frequency (rad/s) of the largest D-scaled upper bound of ``mu`` found.
    frequency_high : float
        Frequency (rad/s) of the destabilising perturbation.
    bands : tuple of ScalingBand
        The certificate: bands covering ``[0, pi/dt]`` (or ``[0, inf]``), each with its scaling.
    perturbation : tuple of complex
        The destabilising ``Delta = diag(perturbation)`` at ``frequency_high``: ``I - M Delta`` is
        singular there for ``M = S + (sigma-1)/2 I``, and every ``|Delta_i| = alpha_high``.
    gap_reason : str
        Empty when the bracket closed (`gap` <= `BRACKET_TOL`); otherwise why it did not.

    The disk quantities (`m_d`, `gain_range`, `phase_margin_deg`) are those of ``alpha_low``, the
    guaranteed one; `alpha` is ``alpha_low``.
    """

    alpha_low: float
    alpha_high: float
    skew: float = 0.0
    frequency: float = float("nan")
    frequency_high: float = float("nan")
    bands: tuple[ScalingBand, ...] = ()
    perturbation: tuple[complex, ...] = ()
    gap_reason: str = ""

    @property
    def gap(self) -> float:
        """Relative width of the bracket, ``alpha_high / alpha_low - 1`` (0 for a closed one-input margin)."""
        if not self.alpha_low > 0:
            return math.inf if self.alpha_high > 0 else 0.0
        return self.alpha_high / self.alpha_low - 1.0

    @property
    def alpha(self) -> float:
        """The certified lower bound ``alpha_low``."""
        return self.alpha_low

    @property
    def m_d(self) -> float:
        """``(2 + alpha_low)/(2 - alpha_low)`` for the symmetric disk (see `disk_gain_range`)."""
        return disk_gain_range(self.alpha_low, self.skew)[1]

    @property
    def gain_range(self) -> tuple[float, float]:
        """Simultaneous independent gain variations of every channel tolerated by the disk ``alpha_low``."""
        return disk_gain_range(self.alpha_low, self.skew)

    @property
    def phase_margin_deg(self) -> float:
        """Simultaneous independent phase variations (degrees) tolerated by the disk ``alpha_low``."""
        return disk_phase_margin_deg(self.alpha_low, self.skew)


def multiloop_disk_margin(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float | None,
                          skew: float = 0.0) -> MultiloopDiskMargin:
    """All-channels-at-once disk margin of a stable sensitivity ``S``, as certified bounds.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        Realisation of the (square) sensitivity ``S`` at the loop-breaking point; ``A`` stable.
    dt : float, optional
        Sample time; ``None`` for continuous time.
    skew : float
        Disk skew sigma (0: symmetric).

    Returns
    -------
    MultiloopDiskMargin
        ``alpha_low <= alpha* <= alpha_high`` for ``alpha* = 1 / sup_w mu(S + (sigma-1)/2 I)``, ``mu``
        for one independent complex scalar per channel (Seiler, Packard & Gahinet, 'An introduction to
        disk margins', IEEE CSM 2020, Sec. 'Multiple-input, multiple-output systems'): the margin
        MATLAB's ``diskmargin`` reports as ``LowerBound`` / ``UpperBound``.

    Notes
    -----
    ``alpha_low`` comes from frequency-dependent D-scaling certified over the whole axis:

    1. on the grid of `bench.kernel.lti.start_frequencies` (and ``w = inf``) the D-scaled upper bound
       of ``mu`` (`bench.kernel.mu.mu_upper`); its best peaks maximised in frequency (bounded Brent);
    2. branch and bound over bands: a band holds one scaling ``D_k``, and `bench.kernel.lti.bands_above`
       decides exactly where ``sigma_max(D_k M D_k^-1)`` exceeds ``gamma = (1 + MULTILOOP_TOL) mu_best``
       (``mu_best`` the largest per-frequency bound found); each such interval becomes a band with the
       scaling of its most critical frequency, and a frequency whose own bound exceeds ``mu_best``
       raises it. When every band passes, ``alpha_low = 1 / gamma``.

    ``alpha_high = 1 / max mu_lower`` over the refined peaks (`bench.kernel.mu.mu_lower`). For two and
    three channels ``mu`` equals its D-scaled bound, so ``alpha_low`` is exact to ``MULTILOOP_TOL``
    (plus the optimiser's accuracy at the peak); from four channels on the gap can be real.

    Examples
    --------
    Two decoupled loops ``S_i = (s + a_i)/(s + 2 a_i)``: ``|S_i(jw) - 1/2| = w / (2 |jw + 2 a_i|)`` rises
    to 1/2, and ``mu`` of a diagonal matrix is its largest entry's modulus, so ``alpha* = 2``.

    >>> import numpy as np
    >>> r = multiloop_disk_margin(np.diag([-2.0, -4.0]), np.eye(2), np.diag([-1.0, -2.0]), np.eye(2), None)
    >>> round(r.alpha_low, 6), round(r.alpha_high, 6), r.alpha_low <= r.alpha_high
    (2.0, 2.0, True)
    """
    return multiloop_margin(schur_system(SchurForm(A, dt), B, C, D), skew)


def multiloop_margin(S: SchurSystem, skew: float = 0.0, *, tol: float | None = None,
                     max_tests: int | None = None) -> MultiloopDiskMargin:
    """`multiloop_disk_margin` of a sensitivity held as a `SchurSystem` (every scaling shares its Schur form).

    ``tol`` (default `MULTILOOP_TOL`) is the branch and bound's relative tolerance; ``max_tests``
    (default ``_MAX_TESTS_BASE + _MAX_TESTS_PER_CHANNEL m``, four times that below closed-loop order
    ``_CHEAP_ORDER``) caps its Hamiltonian level tests, after which each band still open is certified
    by its exact band-limited norm (`bench.kernel.lti.band_hinf_norm`) under the better of its own
    scaling and the identity instead, so the result stays certified, only less tight. The identity
    scaling over the whole axis (the unstructured norm, to `IDENTITY_TOL`) is always admissible:
    ``alpha_low`` is never below ``1 / ((1 + 2 IDENTITY_TOL) ||S + (sigma-1)/2 I||_inf)``.
    """
    m = S.D.shape[0]
    tol = MULTILOOP_TOL if tol is None else tol
    if max_tests is None:
        max_tests = _MAX_TESTS_BASE + _MAX_TESTS_PER_CHANNEL * m
        max_tests *= _CHEAP_TESTS_FACTOR if S.form.order < _CHEAP_ORDER else 1
    M = S.with_feedthrough(S.D + 0.5 * (skew - 1.0) * np.eye(m))
    if m == 1:
        one = sensitivity_margin(S, skew)
        G = M.response([one.frequency * S.dt if S.dt is not None else one.frequency])[0, 0, 0]
        return MultiloopDiskMargin(one.alpha, one.alpha, skew, one.frequency, one.frequency,
                                   (ScalingBand(0.0, _top(S), (1.0,)),), (complex(1.0 / G) if G else 0j,))
    search = _MuSearch(M)
    gamma, bands, open_bands = search.certify(tol, max_tests)
    w_top, lb, delta = search.lower_bound()
    top = _top(S)
    out = tuple(ScalingBand(to_rad_s(S.form, lo), to_rad_s(S.form, hi) if np.isfinite(hi) else top,
                            tuple(float(x) for x in np.exp(L))) for lo, hi, L in sorted(bands, key=lambda b: b[0]))
    alpha_low, alpha_high = _inverse(gamma), _inverse(lb)
    reason = ""
    if alpha_high > alpha_low * (1.0 + BRACKET_TOL):
        reason = _gap_reason(m, gamma, search.best, lb, open_bands, max_tests)
    return MultiloopDiskMargin(alpha_low, alpha_high, skew, to_rad_s(S.form, search.w_best),
                               to_rad_s(S.form, w_top), out, tuple(complex(x) for x in delta), reason)


def _gap_reason(m: int, gamma: float, best: float, lower: float, open_bands: int, max_tests: int) -> str:
    """Why the bracket ``[1/gamma, 1/lower]`` is wider than `BRACKET_TOL` (``best``: the largest
    per-frequency D-scaled bound found)."""
    parts = []
    if open_bands:
        parts.append(f"the branch and bound used its {max_tests} level tests: {open_bands} bands certified by "
                     f"their band norms, level {gamma / best - 1:.2g} above the best D-scaled bound")
    if best > lower * (1.0 + BRACKET_TOL / 2):
        kind = ("with four or more channels the D-scaled bound can exceed mu" if m >= 4
                else "the lower-bound search stopped below it")
        parts.append(f"the largest lower bound of mu found is {best / lower - 1:.2g} below the D-scaled bound ({kind})")
    return "; ".join(parts) or f"bracket {gamma / lower - 1:.2g} wide"


def _inverse(x: float) -> float:
    return 1.0 / x if x > 0 else np.inf


def _top(S: SchurSystem) -> float:
    """The top of the frequency axis in rad/s: ``pi / dt``, or ``inf``."""
    return float(np.pi / S.dt) if S.dt is not None else np.inf


class _MuSearch:
    """The state of one multiloop search on ``M = S + (sigma-1)/2 I``: the per-frequency upper bounds
    computed so far and the best of them (continuous-domain frequencies)."""

    def __init__(self, M: SchurSystem) -> None:
        self.M = M
        w = np.append(start_frequencies(M.form.continuous_poles), np.inf)
        G = M.response(w)
        ub, L = mu_upper(G)
        self.w, self.ub, self.L = w, ub, L
        self.grid_sigma = float(np.max(np.linalg.svd(G, compute_uv=False)[:, 0]))
        self._identity: float | None = None
        self.peaks: list[tuple[float, float, np.ndarray]] = []  # (w, ub, L) of refined maxima
        top = _local_maxima(ub)
        # Lower peaks cannot set the level; one the grid underrates is found by the branch and bound
        # (`critical`), which maximises wherever a bound above the best appears.
        for k in [k for k in top[:_REFINE_PEAKS] if ub[k] >= _REFINE_FRACTION * ub[top[0]]]:
            lo, hi = w[max(k - 1, 0)], w[min(k + 1, w.size - 1)]
            self.peaks.append(self._maximise(lo, hi, w[k], L[k]))
        self.w_best, self.best, self.L_best = max(self.peaks, key=lambda p: p[1])

    def point(self, w: float, L0: np.ndarray) -> tuple[float, np.ndarray]:
        """The accurate D-scaled bound at one frequency, and its scaling."""
        ub, L = mu_upper(self.M.response([w]), L0[None], accurate=True)
        return float(ub[0]), L[0]

    def _maximise(self, lo: float, hi: float, w0: float, L0: np.ndarray) -> tuple[float, float, np.ndarray]:
        """Bounded Brent maximisation of the per-frequency bound on ``[lo, hi]`` (log frequency where
        ``lo > 0``), from ``w0``; returns the best ``(w, ub, L)`` seen, ``w0``'s included."""
        from scipy import optimize  # imported on first use: keeps ``import bench`` light
        best = (w0, *self.point(w0, L0))
        if not (np.isfinite(hi) and hi > lo):
            return best
        seen = [best]

        def neg(t: float) -> float:
            w = float(np.exp(t)) if lo > 0 else float(t)
            seen.append((w, *self.point(w, best[2])))
            return -seen[-1][1]

        if lo > 0:
            optimize.minimize_scalar(neg, bounds=(np.log(lo), np.log(hi)), method="bounded",
                                     options={"xatol": 1e-7})
        else:
            optimize.minimize_scalar(neg, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7 * hi})
        return max(seen, key=lambda p: p[1])

    def critical(self, a: float, b: float, w_test: float) -> tuple[float, np.ndarray]:
        """The most critical known frequency in ``(a, b)`` (largest grid or refined bound; the test point
        ``w_test`` where none is known) and its accurate scaling. A bound above the best so far starts a
        maximisation on ``[a, b]`` and raises the best."""
        inside = np.nonzero((self.w > a) & (self.w < b))[0]
        cands = [(self.w[k], self.ub[k], self.L[k]) for k in inside]
        cands += [p for p in self.peaks if a < p[0] < b]
        if cands:
            w0, _, L0 = max(cands, key=lambda p: p[1])
        else:
            w0, L0 = w_test, self.L_best
        ub, L = self.point(w0, L0)
        if ub > self.best:
            peak = self._maximise(a, b, w0, L)
            self.peaks.append(peak)
            if peak[1] > self.best:
                self.w_best, self.best, self.L_best = peak
            w0, ub, L = peak
        return w0, L

    def certify(self, tol: float, max_tests: int) -> tuple[float, list[tuple[float, float, np.ndarray]], int]:
        """Branch and bound over bands of constant scaling, breadth first; returns the certified level,
        the bands and how many of them were left open by the test budget.

        The level is ``(1 + tol) best``. Where the identity can reach it (the grid's largest
        ``sigma_max`` is at or below it) the unstructured norm is tried first: one scaling for the whole
        axis. When the budget runs out, each open band is certified at its exact band norm under the
        better of its scaling and the identity, and the result is floored at the unstructured norm.
        """
        level = self.best * (1.0 + tol)
        identity = np.zeros(self.M.D.shape[0])
        if self.grid_sigma <= level and self.identity_level() <= level:
            return self.identity_level(), [(0.0, np.inf, identity)], 0
        queue = deque([(0.0, np.inf, self.L_best)])
        bands: list[tuple[float, float, np.ndarray]] = []
        tests, extra, open_bands = 0, 0.0, 0
        while queue:
            lo, hi, L = queue.popleft()
            scaled = self.M.scaled(np.exp(L))
            if tests >= max_tests:
                own = band_hinf_norm(scaled, lo, hi).value
                plain = band_hinf_norm(self.M, lo, hi).value if own > level else np.inf
                if plain < own:
                    own, L = plain, identity
                extra = max(extra, own * (1.0 + 2.0 * HINF_TOL))
                bands.append((lo, hi, L))
                open_bands += 1
                continue
            tests += 1
            level = self.best * (1.0 + tol)
            above = bands_above(scaled, level, lo, hi)
            # A crossing frequency is exact only to rounding, so the passing pieces stop _OVERLAP short of
            # it and the failing intervals, each given a new scaling, reach 2 _OVERLAP beyond it: the
            # bands overlap where the old scaling is still clearly below the level.
            edges = [lo] + [x for a, b, _, _ in above for x in (a, b)] + [hi]
            for i in range(0, len(edges), 2):
                left = edges[i] * (1.0 + _OVERLAP) if i > 0 else edges[i]
                right = edges[i + 1] * (1.0 - _OVERLAP) if i + 2 < len(edges) else edges[i + 1]
                if right > left:
                    bands.append((left, right, L))
            for a, b, w_test, _ in above:
                _, L_new = self.critical(a, b, w_test)
                queue.append((a * (1.0 - 2.0 * _OVERLAP), b * (1.0 + 2.0 * _OVERLAP), L_new))
        gamma = max(self.best * (1.0 + tol), extra)
        if extra > 0 and self.grid_sigma < gamma and self.identity_level() < gamma:
            return self.identity_level(), [(0.0, np.inf, identity)], 0
        return gamma, bands, open_bands

    def identity_level(self) -> float:
        """The certified unstructured level ``(1 + 2 IDENTITY_TOL) ||M||_inf`` (computed once)."""
        if self._identity is None:
            self._identity = hinf_norm_of(self.M, tol=IDENTITY_TOL).value * (1.0 + 2.0 * IDENTITY_TOL)
        return self._identity

    def lower_bound(self) -> tuple[float, float, np.ndarray]:
        """``(w, mu_lower, Delta)``: the largest lower bound of ``mu`` at the refined peaks, and the
        destabilising ``Delta = Q / lambda`` (``lambda`` the largest eigenvalue of ``Q M``)."""
        best_w, best, delta = self.w_best, 0.0, np.zeros(self.M.D.shape[0], dtype=complex)
        for w, _, L in sorted(self.peaks, key=lambda p: -p[1])[:_LOWER_BOUND_PEAKS]:
            G = self.M.response([w])[0]
            value, q = mu_lower(G, L)
            if value > best:
                eig = np.linalg.eigvals(q[:, None] * G)
                best_w, best, delta = w, value, q / eig[np.argmax(np.abs(eig))]
        return best_w, best, delta


def _local_maxima(g: np.ndarray) -> np.ndarray:
    """Indices of the local maxima of a sampled curve, largest first."""
    if g.size == 1:
        return np.array([0])
    inner = (g[1:-1] >= g[:-2]) & (g[1:-1] >= g[2:])
    peaks = np.nonzero(np.concatenate([[g[0] >= g[1]], inner, [g[-1] >= g[-2]]]))[0]
    return peaks[np.argsort(g[peaks])[::-1]]


@dataclass(frozen=True)
class ClassicalMargins:
    """Classical margins of one SISO loop.

    ``gain_low``/``gain_high`` bound the real gains ``k`` (multiplying the loop) that keep it
    stable: ``0 <= gain_low <= 1 <= gain_high``; ``gain_low = 0`` and ``gain_high = inf`` mean no
    limit. ``phase_deg`` is the smallest |phase| change to instability at a gain crossover
    (``inf`` when ``|L| != 1`` everywhere). Frequencies in rad/s (``nan`` where no crossing).
    """

    gain_low: float
    gain_high: float
    phase_deg: float
    freq_gain_low: float
    freq_gain_high: float
    freq_phase: float


def classical_margins_from_sensitivity(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: float,
                                       dt: float | None) -> ClassicalMargins:
    """Gain and phase margins of the SISO loop ``L = 1/S - 1`` given a realisation of ``S``.

    ``S`` here is the sensitivity at one loop-breaking point with every other loop closed, so
    ``L`` is the loop-at-a-time loop transfer there. See `classical_margins`.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    return classical_margins(schur_system(SchurForm(A, dt), B, C, np.asarray(D, dtype=float).reshape(1, 1)))


def classical_margins(S: SchurSystem) -> ClassicalMargins:
    """Gain and phase margins of the SISO loop ``L = 1/S - 1``, ``S`` a stable SISO `SchurSystem`.

    Crossings are found exactly from ``S``'s continuous (bilinear) realisation ``(A, b, c, d)``.
    Since ``L = (1 - S)/S``, ``L(jw)`` is real exactly where ``S(jw)`` is, and ``|L(jw)| = 1``
    exactly where ``|1 - S| = |S|``, i.e. ``Re S(jw) = 1/2``. From
    ``(jw I - A)^-1 = -(A + jw I)(A^2 + w^2 I)^-1`` and ``mu = -w^2``:

    - ``Im S(jw) = w c (mu I - A^2)^-1 b``: phase crossovers are ``w = 0`` and the zeros on the
      negative real axis of ``(A^2, b, c, 0)``;
    - ``Re S(jw) - 1/2 = d - 1/2 + c A (mu I - A^2)^-1 b``: gain crossovers are the zeros on the
      negative real axis of ``(A^2, b, c A, d - 1/2)``;

    each the eigenvalues of one real n-by-n matrix (`_zeros`), where the equivalent imaginary-axis
    zeros of ``S(s) -+ S(-s)`` would need 2n-by-2n ones. A candidate whose ``L`` fails the crossing
    test (squaring costs accuracy at frequencies far below ``||A||``) is refined by Newton steps on
    ``Im S`` or ``Re S - 1/2`` before it is judged.
    """
    Ac, b, c, d_mat = S.continuous
    d = float(d_mat[0, 0])
    A2 = Ac @ Ac
    scale = max(1.0, float(np.max(np.abs(Ac)))) if Ac.size else 1.0
    w_phase = np.concatenate([[0.0], _negative_axis_roots(_zeros(A2, b, c, 0.0), scale)])
    w_gain = _negative_axis_roots(_zeros(A2, b, c @ Ac, d - 0.5), scale)
    L_phase, w_phase = _crossing_values(S, w_phase, _is_phase_crossing, np.imag, 0.0)
    L_gain, w_gain = _crossing_values(S, w_gain, _is_gain_crossing, np.real, 0.5)
    with np.errstate(divide="ignore"):
        DL = 1.0 / d - 1.0

    def to_rad_s(w: float) -> float:
        if S.dt is None:
            return w
        return 2.0 * np.arctan(w) / S.dt if np.isfinite(w) else np.pi / S.dt

    # Phase crossovers where L is real and negative: the loop is unstable for the gain k = -1/L.
    L_phase = np.append(L_phase, DL + 0j)
    w_phase = np.append(w_phase, np.inf)
    neg = _is_phase_crossing(L_phase) & (L_phase.real < 0)
    with np.errstate(divide="ignore"):
        k = -1.0 / L_phase.real
    # |L| -> inf at a pole on the axis (e.g. an integrator) gives k -> 0: no lower limit.
    low = neg & (k >= 1e-12) & (k <= 1.0)
    high = neg & (k > 1.0)
    k_low, w_low = (float(k[low].max()), float(w_phase[low][np.argmax(k[low])])) if low.any() else (0.0, np.nan)
    k_high, w_high = ((float(k[high].min()), float(w_phase[high][np.argmin(k[high])])) if high.any()
                      else (np.inf, np.nan))

    # Gain crossovers: the phase distance from -1 is |angle(-L)|.
    ok = _is_gain_crossing(L_gain)
    pm, w_pm = np.inf, np.nan
    if ok.any():
        dist = np.abs(np.degrees(np.angle(-L_gain[ok])))
        pm, w_pm = float(dist.min()), float(w_gain[ok][np.argmin(dist)])
    return ClassicalMargins(float(k_low), float(k_high), float(pm), float(to_rad_s(w_low)),
                            float(to_rad_s(w_high)), float(to_rad_s(w_pm)) if np.isfinite(w_pm) else np.nan)


def _is_phase_crossing(L: np.ndarray) -> np.ndarray:
    """``L`` finite and real to `PHASE_CROSSING_TOL` relative."""
    return np.isfinite(L) & (np.abs(L.imag) <= PHASE_CROSSING_TOL * np.maximum(1.0, np.abs(L)))


def _is_gain_crossing(L: np.ndarray) -> np.ndarray:
    """``|L| = 1`` to `GAIN_CROSSING_TOL`."""
    return np.isfinite(L) & (np.abs(np.abs(L) - 1.0) < GAIN_CROSSING_TOL)


def _crossing_values(S: SchurSystem, w: np.ndarray, is_crossing: Any, part: Any,
                     level: float) -> tuple[np.ndarray, np.ndarray]:
    """``L = 1/S - 1`` at the candidate frequencies ``w``, with up to three Newton steps on
    ``part(S(jw)) = level`` for the candidates that ``is_crossing`` rejects at first."""
    with np.errstate(divide="ignore", invalid="ignore"):
        L = 1.0 / S.response(w)[:, 0, 0] - 1.0
        bad = np.nonzero(~is_crossing(L) & (w > 0))[0]
        for _ in range(3 if bad.size else 0):
            G, dG = S.response_slope(w[bad])
            step = (part(G[:, 0, 0]) - level) / part(dG[:, 0, 0])
            w[bad] = np.abs(w[bad] - np.where(np.isfinite(step), step, 0.0))
            L[bad] = 1.0 / S.response(w[bad])[:, 0, 0] - 1.0
            bad = bad[~is_crossing(L[bad])]
            if not bad.size:
                break
    return L, w


def _negative_axis_roots(mu: np.ndarray, scale: float) -> np.ndarray:
    """``w = sqrt(-mu)`` for the ``mu`` on the negative real axis: ``mu = s^2`` with ``s = x + jw``
    and ``|x| < 1e-7 max(scale, |s|)`` (the imaginary-axis test applied to ``s``)."""
    r = np.sqrt(np.abs(mu))
    tol = 2e-7 * r * np.maximum(scale, r)
    keep = (np.abs(mu.imag) <= tol) & (mu.real <= tol)
    return np.sqrt(np.maximum(-mu[keep].real, 0.0))


def _zeros(A: np.ndarray, b: np.ndarray, c: np.ndarray, d: float) -> np.ndarray:
    """Finite zeros of the SISO system ``(A, b, c, d)``.

    With ``d != 0`` they are the eigenvalues of ``A - b c / d`` (the poles of the inverse system).
    With ``d = 0`` and ``c b != 0`` (relative degree one) they are the eigenvalues of the zero
    dynamics ``(I - b (c b)^-1 c) A`` other than one eigenvalue at 0, for which ``c`` is a left
    eigenvector (Isidori, Nonlinear Control Systems, 3rd ed. 1995, Sec. 4.3, linear case); callers
    treat 0 as a candidate anyway. When neither division is well conditioned, the generalised
    eigenvalues of the Rosenbrock pencil ``[[A, b], [c, d]] - s diag(I, 0)`` (QZ).
    """
    n = A.shape[0]
    if n == 0:
        return np.zeros(0, dtype=complex)
    size = float(np.linalg.norm(b) * np.linalg.norm(c))
    a_norm = max(float(np.max(np.abs(A))), 1e-300)
    cb = float((c @ b)[0, 0])
    if abs(d) * a_norm > 1e-6 * size:
        return eigenvalues(A - b @ (c / d))
    if abs(cb) > 1e-6 * size:
        return eigenvalues(A - b @ ((c @ A) / cb))
    big = np.block([[A, b], [c, np.array([[d]])]])
    E = np.zeros((n + 1, n + 1))
    E[:n, :n] = np.eye(n)
    zeros = scipy.linalg.eigvals(big, E)
    return zeros[np.isfinite(zeros)]


def disk_margin(L: Any, skew: float = 0.0) -> float:
    """Disk margin ``alpha`` of a SISO loop, computed exactly.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        The loop transfer function (negative-feedback convention), continuous or discrete.
    skew : float
        Disk skew sigma (0: symmetric, 1: ``S``-based, -1: ``T``-based).

    Returns
    -------
    float
        ``alpha = 1/||S + (sigma - 1)/2||_inf`` with ``S = 1/(1 + L)``; 0 if the closed loop is
        unstable. Compare with ``control.disk_margins(L, omega, skew)[0]``, which evaluates the
        same quantity on a frequency grid and so can only be larger.

    Examples
    --------
    >>> import control
    >>> from bench import disk_margin
    >>> round(disk_margin(control.tf([1], [1, 1])), 6)  # S = (s+1)/(s+2), peak |S - 1/2| = 1/2
    2.0
    """
    import control

    sys = control.ss(L)
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ValueError("L: disk_margin takes a SISO loop; got "
                         f"{sys.noutputs}x{sys.ninputs}")
    S = control.feedback(control.ss([], [], [], [[1.0]], sys.dt), sys)
    dt = sys.dt if sys.isdtime(strict=True) else None
    if dt is True:
        dt = 1.0
    A, B, C, D = (np.asarray(m, dtype=float) for m in (S.A, S.B, S.C, S.D))
    if A.size:
        eig = np.linalg.eigvals(A)
        unstable = np.any(np.abs(eig) >= 1.0) if dt is not None else np.any(eig.real >= 0)
        if unstable:
            return 0.0
    return sensitivity_disk_margin(A, B, C, D, dt, skew).alpha
