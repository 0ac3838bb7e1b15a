"""Shared pieces of the CUDA backend (numba-cuda): device twins of the CPU helpers, the
rounding-exact arithmetic they need, launch geometry and pinned host buffers.

Importing this module imports ``numba.cuda``; throwcli only imports it when the CUDA
backend is asked for (the CUDA detector imports the ``*_cuda`` stages lazily after
``throwcli.backends.resolve_backend`` has checked ``cuda_available()``), so importing
throwcli costs nothing on a machine without CUDA.
``NUMBA_ENABLE_CUDASIM=1`` must be set before the first import of ``numba.cuda`` to run
everything in Numba's CUDA simulator.

Exact equality with the CPU stages
----------------------------------
The CPU kernels are compiled by LLVM for x86 without fast-math, so ``a * b + c`` is two
correctly rounded operations. libNVVM contracts the same expression into one fused
multiply-add (``-fma=1`` is its default even without ``fastmath``), which changes the last
bit of e.g. a circle's radius and, once in a while, which pixel a rounded circle visits.
The device twins below therefore spell every product that feeds a sum with
``libdevice.dmul_rn`` / ``dadd_rn`` (never contracted); divisions and square roots are
IEEE correctly rounded on both targets (no ``fastmath``). In the simulator the twins are
plain Python arithmetic on doubles, which is what the CPU kernels compute.

The counter-based generator of :mod:`throwcli.stages.rng` is pure 64-bit integer
arithmetic; its finaliser ``mix64`` is compiled here from rng's own Python body (one
SplitMix64 in the package), and ``random_index_d`` composes it as ``rng.random_index`` does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import config as _nbconfig
from numba import cuda

from throwcli import config
from throwcli.stages import rng as _rng

#: True when Numba's CUDA simulator is active (NUMBA_ENABLE_CUDASIM=1 at first import).
SIM: bool = bool(_nbconfig.ENABLE_CUDASIM)

#: Square tile edge of the 2-D image kernels (threads per block = TILE * TILE).
TILE: int = max(4, min(32, int(config.CUDA_TILE)))
#: Threads per block of the 1-D kernels (queues, trials, shifts); a multiple of 32.
TPB: int = max(32, min(1024, (int(config.CUDA_THREADS_PER_BLOCK) // 32) * 32))

_MASK64 = (1 << 64) - 1
_SQRT1_2 = 0.7071067811865476


def grid2(h: int, w: int, nz: int = 1) -> tuple[tuple[int, int, int], tuple[int, int]]:
    """Grid and block of a tiled 2-D kernel over ``nz`` images of ``h x w``."""
    return ((w + TILE - 1) // TILE, (h + TILE - 1) // TILE, nz), (TILE, TILE)


def blocks1(n: int, tpb: int = TPB) -> int:
    """Blocks of ``tpb`` threads covering ``n`` items (at least one)."""
    return max(1, (int(n) + tpb - 1) // tpb)


def pinned(shape, dtype) -> np.ndarray:
    """A page-locked host array (thesis 3.5.1's page-locked memory) for async copies."""
    return cuda.pinned_array(shape, dtype=dtype)


# ----------------------------------------------------------------------------------------
# rounding-exact double arithmetic
# ----------------------------------------------------------------------------------------
if SIM:

    @cuda.jit(device=True)
    def mul_rn(a, b):
        return a * b

    @cuda.jit(device=True)
    def add_rn(a, b):
        return a + b

    @cuda.jit(device=True)
    def sub_rn(a, b):
        return a - b

    @cuda.jit(device=True)
    def f64_bits(x):
        """The IEEE-754 bits of a double as int64 (monotonic in x for x >= 0)."""
        return int(np.array([x], np.float64).view(np.int64)[0])

else:  # pragma: no cover - needs a GPU
    from numba.cuda import libdevice

    @cuda.jit(device=True, inline=True)
    def mul_rn(a, b):
        return libdevice.dmul_rn(a, b)

    @cuda.jit(device=True, inline=True)
    def add_rn(a, b):
        return libdevice.dadd_rn(a, b)

    @cuda.jit(device=True, inline=True)
    def sub_rn(a, b):
        return libdevice.dadd_rn(a, -b)

    @cuda.jit(device=True, inline=True)
    def f64_bits(x):
        """The IEEE-754 bits of a double as int64 (monotonic in x for x >= 0)."""
        return libdevice.double_as_longlong(x)


# ----------------------------------------------------------------------------------------
# counter-based generator (throwcli.stages.rng on the device)
# ----------------------------------------------------------------------------------------
# The SplitMix64 finaliser is rng.mix64's own Python body, compiled as a device function:
# numba-cuda cannot call a CPU ``@njit`` dispatcher from a kernel, but it compiles the
# plain Python function behind it (``py_func``), with the same uint64 constants. In the
# simulator that body runs on numpy uint64 scalars, which wrap as the device does but warn
# on the intended overflow, hence the errstate. ``random_index_d`` stays a twin of
# ``rng.random_index``: that body calls ``random_u64`` -> ``mix64`` as CPU dispatchers,
# which device code cannot call.
if SIM:
    _G = int(_rng.GOLDEN)

    def _mix64_sim(z):
        with np.errstate(over="ignore"):
            return int(_rng.mix64.py_func(np.uint64(int(z) & _MASK64)))

    mix64_d = cuda.jit(device=True)(_mix64_sim)

    @cuda.jit(device=True)
    def random_index_d(key, counter, n):
        """Twin of :func:`throwcli.stages.rng.random_index`."""
        u = mix64_d((int(key) + _G * (int(counter) + 1)) & _MASK64)
        return ((u >> 32) * int(n)) >> 32

else:  # pragma: no cover - needs a GPU
    _GOLDEN = _rng.GOLDEN
    _S32 = _rng.S32
    _ONE = _rng.ONE

    mix64_d = cuda.jit(device=True)(_rng.mix64.py_func)

    @cuda.jit(device=True)
    def random_index_d(key, counter, n):
        """Twin of :func:`throwcli.stages.rng.random_index` (the same uint64 arithmetic)."""
        u = mix64_d(np.uint64(key) + _GOLDEN * (np.uint64(counter) + _ONE))
        hi = u >> _S32
        return np.int64((hi * np.uint64(n)) >> _S32)


# ----------------------------------------------------------------------------------------
# circle geometry (twins of throwcli.stages.circle_draw / ransac.circumcircle)
# ----------------------------------------------------------------------------------------
@cuda.jit(device=True)
def round_half_up_d(v):
    return np.int64(math.floor(v + 0.5))


@cuda.jit(device=True)
def half_chord_d(d, r, method):
    """Twin of ``circle_draw.half_chord`` (method 1: trigonometry, else Pythagoras)."""
    t = sub_rn(mul_rn(r, r), mul_rn(d, d))
    if t < 0.0:
        return -1.0
    if method == 1:
        return r * math.cos(math.asin(d / r))
    return math.sqrt(t)


@cuda.jit(device=True)
def arc_lo_d(c, r):
    b = add_rn(mul_rn(r, _SQRT1_2), 1.0)
    if b > r:
        b = r
    return np.int64(math.ceil(c - b))


@cuda.jit(device=True)
def arc_hi_d(c, r):
    b = add_rn(mul_rn(r, _SQRT1_2), 1.0)
    if b > r:
        b = r
    return np.int64(math.floor(c + b))


@cuda.jit(device=True)
def count_circle_hits_d(cx, cy, r, method, mask, z):
    """Twin of ``circle_draw.count_circle_hits`` on ``mask[z]`` (uint8, 1 = inlier pixel):
    the pixels of the drawn circle (thesis 3.6.3, 3.7.4) that lie on the dilated edges."""
    hgt = mask.shape[1]
    wid = mask.shape[2]
    n = 0
    lo = arc_lo_d(cy, r)
    hi = arc_hi_d(cy, r)
    if lo < 0:
        lo = 0
    if hi > hgt - 1:
        hi = hgt - 1
    for y in range(lo, hi + 1):
        d = y - cy
        h = half_chord_d(d, r, method)
        if h < 0.0:
            continue
        ad = abs(d)
        xp = round_half_up_d(cx + h)
        if abs(xp - cx) >= ad and xp >= 0 and xp < wid and mask[z, y, xp] == 1:
            n += 1
        xm = round_half_up_d(cx - h)
        if xm != xp and abs(xm - cx) >= ad and xm >= 0 and xm < wid and mask[z, y, xm] == 1:
            n += 1
    lo = arc_lo_d(cx, r)
    hi = arc_hi_d(cx, r)
    if lo < 0:
        lo = 0
    if hi > wid - 1:
        hi = wid - 1
    for x in range(lo, hi + 1):
        d = x - cx
        h = half_chord_d(d, r, method)
        if h < 0.0:
            continue
        ad = abs(d)
        yp = round_half_up_d(cy + h)
        if abs(yp - cy) > ad and yp >= 0 and yp < hgt and mask[z, yp, x] == 1:
            n += 1
        ym = round_half_up_d(cy - h)
        if ym != yp and abs(ym - cy) > ad and ym >= 0 and ym < hgt and mask[z, ym, x] == 1:
            n += 1
    return n


@cuda.jit(device=True)
def circumcircle_r_d(x1, y1, x2, y2, x3, y3):
    """Twin of ``ransac.circumcircle`` (thesis 3.7.2): returns cx, cy, r, ok."""
    u2 = x2 - x1
    v2 = y2 - y1
    u3 = x3 - x1
    v3 = y3 - y1
    d = 2.0 * sub_rn(mul_rn(u2, v3), mul_rn(v2, u3))
    if d == 0.0:
        return 0.0, 0.0, 0.0, False
    s2 = add_rn(mul_rn(u2, u2), mul_rn(v2, v2))
    s3 = add_rn(mul_rn(u3, u3), mul_rn(v3, v3))
    ux = sub_rn(mul_rn(v3, s2), mul_rn(v2, s3)) / d
    uy = sub_rn(mul_rn(u2, s3), mul_rn(u3, s2)) / d
    return x1 + ux, y1 + uy, math.sqrt(add_rn(mul_rn(ux, ux), mul_rn(uy, uy))), True


@cuda.jit(device=True)
def trial_circle_d(points, z, n, key, t):
    """Twin of ``ransac.trial_circle``: trial ``t`` reads counters 3t..3t+2 of ``key``."""
    c = np.int64(3) * np.int64(t)
    i = random_index_d(key, c, n)
    j = random_index_d(key, c + 1, n)
    k = random_index_d(key, c + 2, n)
    return circumcircle_r_d(
        np.float64(points[z, i, 0]), np.float64(points[z, i, 1]),
        np.float64(points[z, j, 0]), np.float64(points[z, j, 1]),
        np.float64(points[z, k, 0]), np.float64(points[z, k, 1]),
    )


@cuda.jit
def k_fill_i64(a, v):
    """Fill a 1-D int64 array (grid-stride)."""
    i = cuda.grid(1)
    s = cuda.gridsize(1)
    while i < a.shape[0]:
        a[i] = v
        i += s


@cuda.jit
def k_fill_i32(a, v):
    """Fill a 1-D int32 array (grid-stride)."""
    i = cuda.grid(1)
    s = cuda.gridsize(1)
    while i < a.shape[0]:
        a[i] = v
        i += s
