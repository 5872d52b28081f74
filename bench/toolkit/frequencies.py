"""Frequency sets for semi-infinite H-infinity constraints imposed on a grid and refined at the peaks.

The frontier methods impose ``||S_i - I/2||_inf <= 1/alpha`` on finitely many normalised
frequencies ``w Ts`` in ``[0, pi]`` and add the exact peak (and the local maxima of a dense scan)
of each solution until its exact norm meets the bound.
"""

from __future__ import annotations

import numpy as np

#: Relative offsets (log frequency) of the points added around each new peak frequency: the peak
#: moves a little when the problem is re-solved with it imposed.
CLUSTER = np.array([-0.04, -0.02, -0.01, -0.005, 0.005, 0.01, 0.02, 0.04])


def frequency_grid(n: int) -> np.ndarray:
    """Coarse grid of normalised frequencies ``w Ts`` in ``(0, pi]``: half linear, half logarithmic."""
    lin = np.linspace(0.0, np.pi, n // 2 + 1)[1:]
    log = np.logspace(-3, np.log10(np.pi), n - n // 2)
    return np.unique(np.concatenate([lin, log]))


def add_peaks(freqs: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """``freqs`` with each finite peak not already in it (to 1e-9), and the `CLUSTER` around it, added."""
    new = [freqs]
    for w in np.atleast_1d(np.asarray(peaks, dtype=float)):
        if np.isfinite(w) and np.min(np.abs(freqs - w)) >= 1e-9:
            new += [[w], np.clip(w * np.exp(CLUSTER), 1e-6, np.pi)]
    return np.unique(np.concatenate(new))


def local_maxima(w: np.ndarray, gain: np.ndarray, bound: float) -> np.ndarray:
    """The frequencies of ``w`` (sorted) where ``gain`` has a local maximum above ``bound``."""
    g = np.asarray(gain, dtype=float)
    left = np.concatenate([[-np.inf], g[:-1]])
    right = np.concatenate([g[1:], [-np.inf]])
    return np.asarray(w)[(g >= left) & (g >= right) & (g > bound)]
