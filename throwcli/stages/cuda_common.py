"""Shared pieces of the CUDA backend (numba-cuda): device twins of the CPU helpers, the
rounding-exact arithmetic they need, launch geometry, packed page-locked buffers and the
registry of every kernel with its launch bound and signatures (:data:`KERNELS`).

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

import ast
import inspect
import math
import textwrap
import types
from dataclasses import dataclass

import numba
import numpy as np
from numba import config as _nbconfig
from numba import cuda
from numba import types as nbt
from numba.core.dispatcher import Dispatcher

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

#: Shared memory one block may use without the per-kernel opt-in (every CUDA GPU since sm_20).
SMEM_PER_BLOCK: int = 48 * 1024
#: Registers of one block (every compute capability from 5.0 to 12.x).
REGS_PER_BLOCK: int = 65536

# The on-disk kernel cache (``cache=True``) keys a kernel by its own source file and argument
# types, not by the module constants it folds in: with a tile or block size overridden from
# the environment the cached code would be for the wrong geometry, so the cache is used only
# at the default geometry.
CACHE: bool = (TILE, TPB) == (16, 256) and not SIM


# ----------------------------------------------------------------------------------------
# the kernel registry: every kernel, its launch bound and the signatures it is launched with
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KernelSpec:
    """One ``@cuda.jit`` kernel of the package as the pipeline launches it.

    ``threads`` is the most threads per block of any of its launches and is also its
    ``launch_bounds`` (so the compiler keeps the registers within ``REGS_PER_BLOCK /
    threads``, and a launch with more threads fails at once); ``signatures`` are the argument types of every launch in the code (checked
    against the real launches by ``tests/test_cuda_sim.py`` and compiled for sm_90/sm_80 by
    ``tests/test_cuda_resources.py``); ``dynamic_smem`` is the most dynamic shared memory
    of a launch, in bytes.
    """

    name: str
    py_func: object
    dispatcher: object
    threads: int
    signatures: tuple
    dynamic_smem: int = 0


#: Every kernel of the CUDA backend, by ``module.function`` name.
KERNELS: dict[str, KernelSpec] = {}


def arr(dtype, ndim: int = 1):
    """The Numba type of a C-contiguous device array (for kernel signatures)."""
    return nbt.Array(numba.from_dtype(np.dtype(dtype)), ndim, "C")


I64 = nbt.int64
F64 = nbt.float64
B1 = nbt.boolean


def kernel(threads: int, signatures, dynamic_smem: int = 0):
    """``@cuda.jit`` with ``launch_bounds=threads`` and the on-disk cache, registered in
    :data:`KERNELS` with its launch signatures (see :class:`KernelSpec`).

    The simulator takes no launch bounds; everything else is the same there.
    """
    threads = int(threads)

    def deco(fn):
        opts = {"cache": CACHE}
        if not SIM:
            # (max threads, min blocks per SM = 1): with the block size alone ptxas aims at a
            # higher occupancy and may spill (k_knn on sm_80: 48 registers, 24 B spilled)
            opts["launch_bounds"] = (threads, 1)
        disp = cuda.jit(**opts)(fn)
        name = f"{fn.__module__}.{fn.__name__}"
        KERNELS[name] = KernelSpec(name, fn, disp, threads, tuple(tuple(s) for s in signatures), int(dynamic_smem))
        return disp

    return deco


def precompile(dispatchers=None) -> int:
    """Compile (or load from the cache) every registered signature of the given kernels
    (all when None) for the current device, so the first frame does not compile; returns
    how many were compiled. A no-op in the simulator."""
    if SIM:
        return 0
    want = None if dispatchers is None else {id(d) for d in dispatchers}
    n = 0
    for spec in KERNELS.values():
        if want is not None and id(spec.dispatcher) not in want:
            continue
        for sig in spec.signatures:
            spec.dispatcher.compile(sig)
            n += 1
    return n


#: Workspaces of the standalone calls (``canny``, ``edges_pair``, ``hough_circle``,
#: ``ransac_circle``, ... called without one), by kind and size: made on the first call of
#: a size and reused, so a standalone call allocates and pins nothing after its first.
_STANDALONE: dict = {}
#: Sizes kept per kind (the oldest is dropped beyond this; a flight uses one size).
STANDALONE_SIZES = 8


def standalone_workspace(kind: str, key: tuple, make):
    """The cached workspace of ``kind`` for ``key``, made by ``make()`` on first use."""
    store = _STANDALONE.setdefault(kind, {})
    ws = store.get(key)
    if ws is None:
        if len(store) >= STANDALONE_SIZES:
            store.pop(next(iter(store)))
        ws = store[key] = make()
    return ws


def grid2(h: int, w: int, nz: int = 1) -> tuple[tuple[int, int, int], tuple[int, int]]:
    """Grid and block of a tiled 2-D kernel over ``nz`` images of ``h x w``."""
    return ((w + TILE - 1) // TILE, (h + TILE - 1) // TILE, nz), (TILE, TILE)


def blocks1(n: int, tpb: int = TPB) -> int:
    """Blocks of ``tpb`` threads covering ``n`` items (at least one)."""
    return max(1, (int(n) + tpb - 1) // tpb)


class Packed:
    """Several small arrays laid out in one page-locked host buffer and one device buffer of
    the same layout, so that they travel in one copy (thesis 3.5.1's page-locked memory;
    one transfer instead of one per array, each of which costs a driver call).

    Parameters
    ----------
    fields : sequence of (name, shape, dtype)
        In layout order; each field starts on a 16-byte boundary. A copy of a prefix of the
        layout (:meth:`upload`/:meth:`download` up to the end of a field) moves every field
        before it too, so put the always-needed fields first.
    stream : numba stream
        The stream the copies are queued on.

    Attributes
    ----------
    h, d : dict
        The host and device views of each field by name.
    """

    def __init__(self, fields, stream):
        self.stream = stream
        self._at = {}
        off = 0
        for name, shape, dtype in fields:
            dt = np.dtype(dtype)
            shape = tuple(int(v) for v in (shape if isinstance(shape, (tuple, list)) else (shape,)))
            size = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            self._at[name] = (off, shape, dt)
            off += -(-max(size, 1) // 16) * 16
        self.nbytes = off
        self.h_raw = cuda.pinned_array(self.nbytes, dtype=np.uint8)
        self.h_raw[:] = 0
        self.d_raw = cuda.to_device(self.h_raw, stream=stream)
        self.h = {n: self.host_view(n) for n in self._at}
        self.d = {n: self.device_view(n) for n in self._at}

    def start(self, name: str) -> int:
        """Byte offset of field ``name``."""
        return self._at[name][0]

    def end(self, name: str, shape=None) -> int:
        """Byte offset just past field ``name`` (or its first ``shape`` elements)."""
        off, full, dt = self._at[name]
        shape = full if shape is None else shape
        return off + int(np.prod(shape, dtype=np.int64)) * dt.itemsize

    def host_view(self, name: str, shape=None) -> np.ndarray:
        """Host view of field ``name``, or of its first elements as ``shape`` (C order)."""
        off, full, dt = self._at[name]
        shape = full if shape is None else tuple(shape)
        return self.h_raw[off: self.end(name, shape)].view(dt).reshape(shape)

    def device_view(self, name: str, shape=None):
        """Device view of field ``name``, or of its first elements as ``shape`` (C order)."""
        off, full, dt = self._at[name]
        shape = full if shape is None else tuple(shape)
        return self.d_raw[off: self.end(name, shape)].view(dt).reshape(shape)

    def upload(self, upto: int, start: int = 0) -> None:
        """Queue one host-to-device copy of bytes ``[start, upto)``."""
        if upto > start:
            self.d_raw[start:upto].copy_to_device(self.h_raw[start:upto], stream=self.stream)

    def download(self, upto: int, start: int = 0) -> None:
        """Queue one device-to-host copy of bytes ``[start, upto)`` (synchronise before reading)."""
        if upto > start:
            self.d_raw[start:upto].copy_to_host(self.h_raw[start:upto], stream=self.stream)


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
# device twins compiled from the CPU kernels' own bodies
# ----------------------------------------------------------------------------------------
class _RoundProducts(ast.NodeTransformer):
    """Every product ``a * b`` as ``mul_rn(a, b)`` and ``x ** 2`` as ``mul_rn(x, x)``: a
    product that is a call is never contracted into a fused multiply-add, so each sum sees
    the correctly rounded product, as on the CPU. ``mul_rn`` computes in doubles, so a twin
    body must not multiply integers (an index ``2 * c`` is written ``c + c``)."""

    def visit_BinOp(self, node):
        self.generic_visit(node)
        if isinstance(node.op, ast.Mult):
            call = ast.Call(func=ast.Name("mul_rn", ast.Load()), args=[node.left, node.right], keywords=[])
            return ast.copy_location(call, node)
        if isinstance(node.op, ast.Pow) and isinstance(node.right, ast.Constant) and node.right.value == 2:
            call = ast.Call(func=ast.Name("mul_rn", ast.Load()), args=[node.left, node.left], keywords=[])
            return ast.copy_location(call, node)
        return node

    def visit_AugAssign(self, node):
        self.generic_visit(node)
        if isinstance(node.op, ast.Mult):
            raise NotImplementedError("x *= y in a twin body: write x = x * y")
        return node


def _rounded_function(py, namespace: dict):
    """``py`` rebuilt from its source with rounded products (:class:`_RoundProducts`),
    defined in ``namespace`` (which must hold, or is given, ``mul_rn``)."""
    lines, first = inspect.getsourcelines(py)
    tree = ast.parse(textwrap.dedent("".join(lines)))
    tree.body[0].decorator_list = []
    tree = ast.fix_missing_locations(_RoundProducts().visit(tree))
    ast.increment_lineno(tree, first - 1)
    namespace.setdefault("mul_rn", mul_rn)
    exec(compile(tree, inspect.getsourcefile(py) or "<twin>", "exec"), namespace)  # noqa: S102 - our own source
    return namespace[py.__name__]


def _numpy_for_devices() -> types.ModuleType:
    """``np`` as the compiled CPU bodies see it on the device: numba-cuda types numpy's
    scalar casts and constants but has no device loop for its ufuncs on scalars
    (``np.sqrt`` fails to lower), so those names are the ``math`` functions numba-cuda
    compiles to libdevice (the same IEEE results on scalars)."""
    mod = types.ModuleType("numpy_device")
    for name in ("float64", "float32", "int64", "int32", "int8", "uint8", "uint32", "uint64", "nan", "inf", "pi"):
        setattr(mod, name, getattr(np, name))
    for name, fn in (("sqrt", math.sqrt), ("arctan", math.atan), ("tan", math.tan), ("sin", math.sin),
                     ("cos", math.cos), ("arcsin", math.asin), ("arccos", math.acos), ("arctan2", math.atan2),
                     ("exp", math.exp), ("log", math.log), ("isfinite", math.isfinite), ("isnan", math.isnan),
                     ("floor", math.floor), ("ceil", math.ceil), ("hypot", math.hypot)):
        setattr(mod, name, fn)
    return mod


# in the simulator the bodies run as Python on numpy scalars, exactly as written
_NP_DEVICE = np if SIM else _numpy_for_devices()


def device_twin(disp, overrides=None):
    """A CPU kernel's own Python body compiled as a numba-cuda device function, with its
    products rounded (:class:`_RoundProducts`), so it computes what the CPU kernel computes
    (divisions and square roots are IEEE on both; libdevice's transcendental functions may
    differ from the host's libm in the last bit).

    Every CPU kernel (a numba dispatcher) the body names as a global is replaced by its own
    device twin, made the same way (device code cannot call CPU dispatchers); ``overrides``
    maps a global name to a ready device function instead (for a callee whose CPU body
    cannot run on the device).
    """
    overrides = dict(overrides or {})
    py = disp.py_func
    ns = dict(py.__globals__)
    if ns.get("np") is np:
        ns["np"] = _NP_DEVICE
    for name in py.__code__.co_names:
        if name in overrides:
            ns[name] = overrides[name]
        elif isinstance(ns.get(name), Dispatcher):
            ns[name] = device_twin(ns[name], overrides)
    ns["mul_rn"] = mul_rn
    return cuda.jit(device=True)(_rounded_function(py, ns))


def rounded_device(fn):
    """``cuda.jit(device=True)`` of a twin written for the device, with its products rounded
    as :func:`device_twin` rounds the CPU's (defined in its own module's namespace, so it
    may call functions defined after it)."""
    return cuda.jit(device=True)(_rounded_function(fn, fn.__globals__))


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
        # mul_rn: the product feeds the caller's ``c + h``, which would contract into an FMA
        return mul_rn(r, math.cos(math.asin(d / r)))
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


@kernel(TPB, [(arr(np.int64), I64)])
def k_fill_i64(a, v):
    """Fill a 1-D int64 array (grid-stride)."""
    i = cuda.grid(1)
    s = cuda.gridsize(1)
    while i < a.shape[0]:
        a[i] = v
        i += s


@kernel(TPB, [(arr(np.int32), I64)])
def k_fill_i32(a, v):
    """Fill a 1-D int32 array (grid-stride)."""
    i = cuda.grid(1)
    s = cuda.gridsize(1)
    while i < a.shape[0]:
        a[i] = v
        i += s
