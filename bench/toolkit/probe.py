"""The loop at the plant input seen by experiment: the input sensitivity, exact and from probe signals.

An experimenter can add a probe signal ``d`` to the plant input, after the controller, and record
the input the plant then receives, ``u = d + K y`` (`bench.kernel.closed_loop`'s convention). The map
``d -> u`` is the input sensitivity ``S_i = (I - K P)^-1`` (``K`` the controller's and ``P`` the
plant's transfer function, feedthrough ``D`` included), and its peak gives the symmetric disk
margin at the plant input, ``alpha = 1 / ||S_i - I/2||_inf`` (Seiler, Packard & Gahinet 2020, "An
introduction to disk margins", Eq. 10; `bench.kernel.margins`). Three answers to "what is ``S_i``?",
each at the level of the environment's other oracles:

* `exact_sensitivity`: ``S_i(e^{j w})`` of parametrised policies at chosen frequencies, and its exact
  derivative ``dS_i = S_i dK P S_i`` (from ``S_i = (I - K P)^-1``) along every policy parameter. It
  is the steady-state response to a sinusoidal probe with no noise, as `PolicyOracle` is the
  exact expected cost.
* `exact_peak`: ``||S_i - I/2||_inf`` and its frequency, the value that iterative closed-loop
  experiments converge to (power iterations on the loop with the probe at the plant input and
  the adjoint run as a time-reversed experiment: B. Wahlberg, M. Barenthin Syberg and
  H. Hjalmarsson, "Non-parametric methods for L2-gain estimation using iterative experiments",
  Automatica 46(8), 2010).
* `probe_sensitivity`: a simulated experiment. A periodic multisine on chosen DFT bins is added to
  one plant input channel at a time, the noisy closed loop runs ``burn_in`` steps and then
  ``periods`` periods, and each period's DFT of the recorded plant input divided by the probe's
  gives one estimate of ``S_i``; the mean over periods and its standard error are returned. With
  the noise fixed by the seed, the estimate is a smooth function of the controller (common random
  numbers), so central differences of it estimate derivatives.

Frequencies are in radians per sample (``w Ts``), in ``[0, pi]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from bench.kernel.controller import Controller
from bench.kernel.errors import InvalidDataError
from bench.kernel.lti import freqresp
from bench.kernel.margins import sensitivity_disk_margin
from bench.kernel.scoring import closed_loop
from bench.toolkit.policies import Parametrisation
from bench.toolkit.rollout import LinearPlant, check_controllers, stack_controllers


@dataclass(frozen=True)
class SensitivityResult:
    """Input sensitivities of a batch of policies at given frequencies (`exact_sensitivity`).

    Attributes
    ----------
    frequencies : numpy.ndarray
        Shape (F,), radians per sample.
    response : numpy.ndarray
        Shape (N, F, m, m), complex: ``S_i(e^{j w_f})`` of each policy; NaN for a policy whose closed
        loop is unstable (it has no steady-state response).
    gradient : numpy.ndarray or None
        Shape (N, F, m, m, n_theta), complex: ``d S_i / d theta``; NaN where unstable.
    stable : numpy.ndarray
        Shape (N,), bool.
    """

    frequencies: np.ndarray
    response: np.ndarray
    gradient: np.ndarray | None
    stable: np.ndarray


@dataclass(frozen=True)
class Peak:
    """``||S_i - I/2||_inf`` of controllers (`exact_peak`): ``inf`` and NaN frequency where unstable.

    Attributes
    ----------
    value : numpy.ndarray
        Shape (N,): the peak gain; ``1 / value`` is the symmetric disk size ``alpha``.
    frequency : numpy.ndarray
        Shape (N,): where it is attained, radians per sample.
    """

    value: np.ndarray
    frequency: np.ndarray


@dataclass(frozen=True)
class ProbeResult:
    """Estimated input sensitivities from simulated probe experiments (`probe_sensitivity`).

    Attributes
    ----------
    frequencies : numpy.ndarray
        Shape (F,): the DFT bins actually probed, ``2 pi n / period``, one per requested frequency
        (the nearest bin in ``1 .. period/2 - 1``).
    response : numpy.ndarray
        Shape (N, F, m, m), complex: the mean over periods of the per-period estimates; NaN for a
        controller whose loop diverged.
    stderr : numpy.ndarray
        Shape (N, F, m, m): standard error of each entry of ``response`` (the standard deviation of
        the per-period estimates over ``sqrt(periods)``; NaN with one period).
    stable : numpy.ndarray
        Shape (N,), bool: False where the simulation overflowed or the recorded input's mean power
        in the last quarter of the record exceeds ``growth`` times that in the second quarter.
    """

    frequencies: np.ndarray
    response: np.ndarray
    stderr: np.ndarray
    stable: np.ndarray


def check_frequencies(frequencies: Any, field: str = "frequencies") -> np.ndarray:
    """``frequencies`` as a non-empty 1-D float array in ``[0, pi]`` (else `InvalidDataError` naming ``field``)."""
    w = np.asarray(frequencies, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise InvalidDataError(field, f"must be a non-empty 1-D sequence of radians per sample, got shape {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0.0) or np.any(w > math.pi):
        raise InvalidDataError(field, "must lie in [0, pi] radians per sample (w Ts)")
    return w


def exact_sensitivity(problem: Any, par: Parametrisation, theta: np.ndarray, frequencies: Any,
                      gradient: bool = True) -> SensitivityResult:
    """``S_i`` and ``d S_i / d theta`` of the policies ``theta`` (N, n_theta) of form ``par`` on ``problem``.

    ``K(z) = CK (zI - AK)^-1 BK`` is affine in ``theta`` entry by entry (`Parametrisation.terms`),
    so with ``R = (zI - AK)^-1`` a parameter entering ``AK[r, c]`` gives ``dK = CK R e_r e_c' R BK``,
    one entering ``BK[r, c]`` gives ``dK = CK R e_r e_c'`` and one entering ``CK[r, c]`` gives
    ``dK = e_r e_c' R BK``; then ``dS_i = S_i dK P S_i``.
    """
    w = check_frequencies(frequencies)
    theta = par.check(theta)
    if theta.ndim != 2:
        raise InvalidDataError("theta", f"a batch must have shape (N, {par.n_theta}), got {theta.shape}")
    N, F, m = theta.shape[0], w.size, problem.n_inputs
    stable = np.array([closed_loop(problem, par.controller(th, problem.Ts)).spectral_radius() < 1.0
                       for th in theta], dtype=bool)
    AK, BK, CK = par.matrices_batch(theta)
    k = AK.shape[1]
    z = np.exp(1j * w)
    P = freqresp(problem.A, problem.B, problem.C, problem.D, z)                 # (F, p, m)
    R = np.linalg.inv(z[None, :, None, None] * np.eye(k) - AK[:, None])          # (N, F, k, k)
    RB = R @ BK[:, None].astype(complex)                                         # (N, F, k, p)
    CR = CK[:, None].astype(complex) @ R                                         # (N, F, m, k)
    K = CK[:, None] @ RB                                                         # (N, F, m, p)
    S = np.linalg.inv(np.eye(m) - K @ P[None])                                   # (N, F, m, m)
    S[~stable] = np.nan
    if not gradient:
        return SensitivityResult(w, S, None, stable)
    dK = np.zeros((N, F, m, problem.n_outputs, par.n_theta), dtype=complex)
    for mat, r, c, i, coef in par.terms:
        if mat == 0:
            dK[..., i] += coef * CR[..., :, r, None] * RB[..., None, c, :]
        elif mat == 1:
            dK[..., :, c, i] += coef * CR[..., :, r]
        else:
            dK[..., r, :, i] += coef * RB[..., c, :]
    PS = P[None] @ S                                                             # (N, F, p, m)
    dS = np.einsum("nfab,nfbci,nfcd->nfadi", S, dK, PS)
    return SensitivityResult(w, S, dS, stable)


def exact_peak(problem: Any, controllers: Sequence[Controller]) -> Peak:
    """``||S_i - I/2||_inf`` of each controller on ``problem`` and its frequency (radians per sample).

    The norm is the scorer's (`bench.kernel.margins.sensitivity_disk_margin` on the closed loop of
    `bench.kernel.scoring.closed_loop`): for one input it is ``1 / alpha`` of the scored disk margin;
    for several it is the unstructured norm, whose inverse is a lower bound on the scorer's
    all-channels-at-once margin.
    """
    value, freq = np.full(len(controllers), math.inf), np.full(len(controllers), math.nan)
    for i, K in enumerate(controllers):
        if not isinstance(K, Controller):
            raise InvalidDataError(f"controllers[{i}]", f"must be a bench.Controller, got {type(K).__name__}")
        cl = closed_loop(problem, K)
        if cl.spectral_radius() >= 1.0:
            continue
        dm = sensitivity_disk_margin(cl.Acl, cl.Bd_cl, cl.Ux, cl.Ud, problem.Ts)
        value[i] = 1.0 / dm.alpha if dm.alpha > 0 else math.inf
        freq[i] = float(dm.frequency) * problem.Ts
    return Peak(value, freq)


def probe_bins(frequencies: Any, period: int) -> np.ndarray:
    """The DFT bin ``n`` (``1 <= n <= period/2 - 1``) nearest to each frequency for a period of ``period`` samples."""
    w = check_frequencies(frequencies)
    if period < 4:
        raise InvalidDataError("period", f"must be at least 4 samples, got {period}")
    return np.clip(np.rint(w * period / (2.0 * math.pi)).astype(int), 1, period // 2 - 1)


def probe_sensitivity(plant: LinearPlant, controllers: Sequence[Controller], frequencies: Any, *, period: int,
                      periods: int, burn_in: int, amplitude: float, seed: int | None,
                      growth: float = 4.0) -> ProbeResult:
    """Estimate ``S_i`` of each controller by multisine probe experiments (module docstring).

    One experiment per plant input channel ``j``: ``d_t = amplitude sum_k cos(2 pi n_k t / period +
    phi_k) e_j`` over the distinct bins ``n_k`` of ``frequencies`` (Schroeder phases ``phi_k``, which
    keep the multisine's peak low), ``burn_in + periods * period`` steps of the noisy closed loop
    from rest. Every controller sees the same noise (common random numbers); the experiments of
    different channels see independent noise.

    Parameters
    ----------
    plant : LinearPlant
    controllers : sequence of Controller
    frequencies : array_like
        Radians per sample; each is probed at its nearest bin (`probe_bins`).
    period : int
        Samples per period of the probe (the frequency resolution is ``2 pi / period``).
    periods : int
        Periods recorded after ``burn_in``; at least 2 for a standard error.
    burn_in : int
        Steps run before recording (the transient from rest).
    amplitude : float
        Amplitude of each sinusoid, in units of the plant input.
    seed : int or None
        Seed of the noise.
    growth : float
        Divergence test: the recorded input's mean power in the last quarter of the record above
        ``growth`` times that in the second quarter marks the loop unstable (as ``rl-rollout``'s
        block test). A slow stable loop still settling from rest grows less; an unstable one grows
        without bound.
    """
    ctrls = list(controllers)
    for name, value, low in (("period", period, 4), ("periods", periods, 1), ("burn_in", burn_in, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise InvalidDataError(name, f"must be an integer >= {low}, got {value!r}")
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise InvalidDataError("amplitude", f"must be a positive number, got {amplitude!r}")
    check_controllers(plant, ctrls)
    m = plant.n_inputs
    bins = probe_bins(frequencies, int(period))
    distinct, where = np.unique(bins, return_inverse=True)
    nk = distinct.size
    phases = -math.pi * np.arange(1, nk + 1) * np.arange(nk) / nk
    T = int(burn_in) + int(periods) * int(period)
    t = np.arange(T)
    signal = amplitude * np.cos(2.0 * math.pi * np.outer(t, distinct) / period + phases).sum(axis=1)  # (T,)
    u_rec = _simulate_probe(plant, ctrls, signal, int(burn_in), seed)  # (Pc, m_exp, T_rec, m), or inf
    Pc = len(ctrls)
    with np.errstate(over="ignore", invalid="ignore"):
        # Divergence: the mean power of the last quarter of the record against the second quarter's.
        power = np.mean(u_rec.reshape(Pc, -1, m) ** 2, axis=2).reshape(Pc, 4, -1).mean(axis=2) \
            if (int(periods) * int(period)) % 4 == 0 else None
        finite = np.all(np.isfinite(u_rec.reshape(Pc, -1)), axis=1)
        stable = finite if power is None else finite & (power[:, 3] <= growth * power[:, 1])
    U = np.fft.fft(np.where(np.isfinite(u_rec), u_rec, 0.0).reshape(Pc, m, int(periods), int(period), m),
                   axis=3)[:, :, :, distinct, :]                                # (Pc, m_exp, periods, K, m)
    # The probe's DFT at its bins over a period that starts at t = burn_in (the record's start).
    Dk = amplitude * period / 2.0 * np.exp(1j * (phases + 2.0 * math.pi * distinct * (int(burn_in) % period) / period))
    est = np.moveaxis(U / Dk[None, None, None, :, None], 1, -1)                  # (Pc, periods, K, m, m_exp)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged loop's numbers are replaced below
        mean = est.mean(axis=1)
        if periods > 1:
            spread = np.sqrt(np.sum(np.abs(est - mean[:, None]) ** 2, axis=1) / (periods - 1) / periods)
        else:
            spread = np.full(mean.shape, np.nan)
    mean[~stable] = np.nan
    spread[~stable] = np.nan
    return ProbeResult(2.0 * math.pi * bins / period, mean[:, where], spread[:, where], stable)


def _simulate_probe(plant: LinearPlant, ctrls: list[Controller], signal: np.ndarray, burn_in: int,
                    seed: int | None) -> np.ndarray:
    """Plant inputs recorded after ``burn_in``: shape (controllers, experiments = m, steps, m); ``inf`` on overflow.

    Experiment ``j`` adds ``signal`` to input channel ``j``. Same timing as `bench.toolkit.rollout`
    (``y_t = C x_t + D u_t + v_t``, then ``w_t``, then the state update).
    """
    rng = np.random.default_rng(seed)
    n, m = plant.n_states, plant.n_inputs
    AK, BK, CK, DK = stack_controllers(ctrls)
    Pc, k = AK.shape[0], AK.shape[1]
    feedthrough = bool(np.any(DK))
    algebraic = feedthrough and not plant.strictly_proper
    if algebraic:  # (I - DK D) u = CK z + DK (C x + v + D d)
        Minv = np.linalg.inv(np.eye(m)[None] - DK @ plant.D[None])              # (Pc, m, m)
    E = np.eye(m)                                                                 # experiment j probes channel j
    x = np.zeros((Pc, m, n))
    z = np.zeros((Pc, m, k))
    T = signal.size
    out = np.empty((Pc, m, T - burn_in, m))
    dead = np.zeros(Pc, dtype=bool)
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(T):
            d = signal[t] * E                                                     # (m_exp, m)
            v = plant.sensor_noise(rng, (m,))                                     # (m_exp, p)
            y0 = plant.observe(x, None, v)                                        # (Pc, m_exp, p)
            u = np.einsum("pek,pik->pei", z, CK)
            if feedthrough:
                u = u + np.einsum("pej,pij->pei", y0, DK)
                if algebraic:
                    u = np.einsum("pij,pej->pei", Minv, u + np.einsum("ej,pij->pei", d @ plant.D.T, DK))
            ua = u + d
            y = plant.observe(x, ua, v) if not plant.strictly_proper else y0
            if t >= burn_in:
                out[:, :, t - burn_in] = ua
            x = plant.step(x, ua, plant.process_noise(rng, (m,), v))
            z = np.einsum("pek,pik->pei", z, AK) + np.einsum("pej,pij->pei", y, BK)
            bad = ~(np.isfinite(x).all(axis=(1, 2)) & np.isfinite(z).all(axis=(1, 2)))
            if bad.any():  # an overflowing loop is marked and restarted at rest, so the others go on
                dead |= bad
                x[bad], z[bad] = 0.0, 0.0
    out[dead] = np.inf
    return out
