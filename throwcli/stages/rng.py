"""Counter-based random numbers for the RANSAC trials (thesis 3.7.1).

The thesis seeds cuRAND once and keeps one generator state per thread. A stateful generator
makes the draw of trial ``t`` depend on which thread ran the trials before it, so a CPU run
with another thread count, or a CUDA kernel, would pick other triples. Here every number is a
pure function of ``(seed, stream, counter)``: SplitMix64's output function applied to a
Weyl sequence whose starting point is itself a SplitMix64 hash of the seed and the stream.
Trial ``t`` of image ``i`` reads counters ``3t, 3t+1, 3t+2`` of stream ``i``; nothing is
shared, so the same seed gives the same triples on any number of CPU threads or GPU threads.

Only 64-bit unsigned integer arithmetic (wrapping multiply, xor, shift) is used, which
Numba compiles identically for the CPU and for CUDA device code. All constants are
``np.uint64`` so that Numba never promotes a mixed signed/unsigned expression to float.

:func:`mix64` is the project's one SplitMix64 finaliser: the CPU kernels call it, the
simulator's noise (:mod:`throwcli.simulate.noise`) builds on it, and the CUDA backend
compiles this same Python body as a device function (``throwcli.stages.cuda_common``).
The plain-Python reference the tests check it against lives in ``tests/naive_circles.py``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_MASK64 = (1 << 64) - 1

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
#: The shift and the one of the index and counter arithmetic (uint64, shared with the CUDA twins).
S32 = np.uint64(32)
_S11 = np.uint64(11)
ONE = np.uint64(1)
_TWO_M53 = 1.0 / 9007199254740992.0  # 2**-53


def seed_to_u64(seed: int) -> np.uint64:
    """Any Python int (negative included) as the uint64 the kernels take."""
    return np.uint64(int(seed) & _MASK64)


@njit(cache=True)
def mix64(z):
    """SplitMix64's finaliser (Steele, Lea, Flood 2014): a bijective 64-bit avalanche."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True)
def stream_key(seed, stream):
    """The key of one stream (RANSAC: one image of the pair) for a uint64 seed."""
    return mix64(np.uint64(seed) + GOLDEN * (np.uint64(stream) + ONE))


@njit(cache=True)
def random_u64(key, counter):
    """Element ``counter`` (>= 0) of the SplitMix64 sequence started at ``key``."""
    return mix64(np.uint64(key) + GOLDEN * (np.uint64(counter) + ONE))


@njit(cache=True)
def random_index(key, counter, n):
    """A uniform integer in ``[0, n)`` for ``0 < n < 2**32`` (multiply-shift, no modulo bias
    beyond ``n / 2**32``), thesis 3.7.1's 'random number between 0 and the queue's highest index'.
    """
    hi = random_u64(key, counter) >> S32
    return np.int64((hi * np.uint64(n)) >> S32)


@njit(cache=True)
def random_uniform(key, counter):
    """A uniform float64 in ``[0, 1)`` from the top 53 bits."""
    return np.float64(random_u64(key, counter) >> _S11) * _TWO_M53

