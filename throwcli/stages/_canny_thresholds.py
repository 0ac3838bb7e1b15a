"""Canny's threshold kernels, private to :mod:`throwcli.stages.canny`.

OpenCV's squared L2 threshold and the automatic-threshold rule on the integer-|G|
histogram (see :mod:`throwcli.stages.canny`'s docstring for the rule and its terms).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: |G| <= sqrt(2) * 4 * 255 = 1442.5 for 8-bit input, so integer |G| fits 1443 bins.
N_BINS = 1444
#: OpenCV clamps thresholds to 32767 before squaring.
T_MAX = 32767.0


@njit(cache=True, nogil=True)
def sq_threshold(t):
    """OpenCV's L2 threshold: |G| > t  <=>  |G|^2 > floor(t^2) (t clamped to 32767)."""
    if t <= 0.0:
        return np.int64(0)
    t = min(t, T_MAX)
    return np.int64(math.floor(t * t))


@njit(cache=True, nogil=True)
def hist_quantile(hist, start, frac):
    """Smallest bin v >= start with count(start..v) >= ceil(frac * n), n = count(start..)."""
    n = 0
    for v in range(start, hist.shape[0]):
        n += hist[v]
    if n == 0:
        return 0.0
    need = max(1, np.int64(math.ceil(frac * n)))
    acc = 0
    for v in range(start, hist.shape[0]):
        acc += hist[v]
        if acc >= need:
            return np.float64(v)
    return np.float64(hist.shape[0] - 1)


@njit(cache=True, nogil=True)
def auto_from_hist(hist, percentile, factor, ratio, floor, noise_factor):
    """Automatic (low, high) from the integer-|G| histogram (see module docstring)."""
    high = max(
        floor,
        factor * hist_quantile(hist, 1, percentile / 100.0),
        noise_factor * hist_quantile(hist, 0, 0.5),
    )
    return ratio * high, high


@njit(cache=True, nogil=True)
def hist_values(values, hist):
    hist[:] = 0
    top = hist.shape[0] - 1
    for i in range(values.shape[0]):
        v = values[i]
        if v >= 1.0:
            hist[min(np.int64(v), top)] += 1
        else:
            hist[0] += 1

