"""Deterministic per-pixel randomness for the Numba kernels.

Counter-based hashing (a SplitMix64 finaliser over the pixel's coordinates and a stream key)
instead of a stateful generator: every pixel's value depends only on its own indices, so a
``prange`` kernel gives the same bytes at any thread count.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# The finaliser is rng.mix64, the package's one SplitMix64 body (the CUDA backend compiles
# that same body; only the independent test references in tests/naive_*.py repeat it).
from throwcli.stages.rng import GOLDEN
from throwcli.stages.rng import mix64 as _finalise

_P1 = np.uint64(0xD6E8FEB86659FD93)
_P2 = np.uint64(0xA0761D6478BD642F)
_P3 = np.uint64(0xE7037ED1A0B428DB)
_INV53 = 1.0 / 9007199254740992.0  # 2**-53


@njit(cache=True)
def mix64(x):
    """One SplitMix64 step: add the golden gamma, then the finaliser (bijective avalanche)."""
    return _finalise(x + GOLDEN)


@njit(cache=True)
def hash4(key, a, b, c):
    """Hash a stream key and three integer coordinates to one 64-bit word.

    The coordinates are spread by odd multipliers (a Weyl-style combination) and two
    avalanche rounds decorrelate neighbouring lattice points.
    """
    x = (np.uint64(a & 0xFFFFFFFF) * _P1) ^ (np.uint64(b & 0xFFFFFFFF) * _P2) ^ (np.uint64(c & 0xFFFFFFFF) * _P3)
    return mix64(mix64(np.uint64(key) ^ x) + x)


@njit(cache=True)
def uniform4(key, a, b, c):
    """Uniform [0, 1) from (key, a, b, c)."""
    return float(hash4(key, a, b, c) >> np.uint64(11)) * _INV53


@njit(cache=True)
def gauss4(key, a, b, c):
    """Standard normal from (key, a, b, c) by Box-Muller on two hashed uniforms."""
    h = hash4(key, a, b, c)
    u1 = (float(h >> np.uint64(11)) + 0.5) * _INV53
    u2 = float(mix64(h) >> np.uint64(11)) * _INV53
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


@njit(cache=True)
def _smooth(t):
    return t * t * (3.0 - 2.0 * t)


@njit(cache=True)
def value_noise2(key, x, y):
    """Smooth 2-D value noise in [0, 1) (lattice spacing 1)."""
    xf = np.floor(x)
    yf = np.floor(y)
    ix = int(xf)
    iy = int(yf)
    tx = _smooth(x - xf)
    ty = _smooth(y - yf)
    v00 = uniform4(key, ix, iy, 0)
    v10 = uniform4(key, ix + 1, iy, 0)
    v01 = uniform4(key, ix, iy + 1, 0)
    v11 = uniform4(key, ix + 1, iy + 1, 0)
    a = v00 + (v10 - v00) * tx
    b = v01 + (v11 - v01) * tx
    return a + (b - a) * ty


@njit(cache=True)
def value_noise3(key, x, y, z):
    """Smooth 3-D value noise in [0, 1) (lattice spacing 1)."""
    xf = np.floor(x)
    yf = np.floor(y)
    zf = np.floor(z)
    ix = int(xf)
    iy = int(yf)
    iz = int(zf)
    tx = _smooth(x - xf)
    ty = _smooth(y - yf)
    tz = _smooth(z - zf)
    c000 = uniform4(key, ix, iy, iz)
    c100 = uniform4(key, ix + 1, iy, iz)
    c010 = uniform4(key, ix, iy + 1, iz)
    c110 = uniform4(key, ix + 1, iy + 1, iz)
    c001 = uniform4(key, ix, iy, iz + 1)
    c101 = uniform4(key, ix + 1, iy, iz + 1)
    c011 = uniform4(key, ix, iy + 1, iz + 1)
    c111 = uniform4(key, ix + 1, iy + 1, iz + 1)
    a0 = c000 + (c100 - c000) * tx
    b0 = c010 + (c110 - c010) * tx
    a1 = c001 + (c101 - c001) * tx
    b1 = c011 + (c111 - c011) * tx
    p0 = a0 + (b0 - a0) * ty
    p1 = a1 + (b1 - a1) * ty
    return p0 + (p1 - p0) * tz
