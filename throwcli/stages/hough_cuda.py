"""Hough circle transform on the GPU (thesis 3.6): three voting strategies, two maximum
searches.

The Hough space, its radius planes and the voting pattern are the CPU's
(:mod:`throwcli.stages.hough`): the circle offsets of every integer radius are drawn on
the host by the same ``circle_draw`` code and uploaded once per window, so votes are
bit-identical. Cells are int32 (atomics need 32 bits; the CPU keeps uint16).

``straightforward`` (3.6.1, eq. 3.6.1)
    one thread per (pixel, radius plane): an edge pixel votes around itself with integer
    ``atomic.add``; the others return at once.
``edge-queue`` (3.6.1, eq. 3.6.2)
    one thread per (queued edge point, radius plane), the queue being the Canny stage's
    raster-ordered point list.
``inverse`` (3.6.2)
    one thread per cell counts the edge pixels on its own circle and writes only its own
    cell: no atomics.

Maximum (3.6.4), ties to the first cell in C order ``(plane, row, column)`` like the CPU:

``global``
    the cells' keys ``votes << 32 | (2**32 - 1 - index)`` are folded per thread
    (grid-stride) and per block (shared memory), then into one int64 with one ``atomic.max``
    per block; the packed index makes the thesis's second pass (find the cell equal to the
    maximum) unnecessary and the tie-break deterministic.
``shared``
    a tree reduction of the same packed keys in shared memory per block, then again over
    the block results until one block remains (thesis 3.6.4.2).
"""

from __future__ import annotations

import numpy as np
from numba import cuda

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages.circle_draw import max_circle_pixels
from throwcli.stages.cuda_common import (
    B1,
    I64,
    TILE,
    TPB,
    Packed,
    arr,
    blocks1,
    grid2,
    k_fill_i32,
    k_fill_i64,
    kernel,
    standalone_workspace,
)
from throwcli.stages.hough import (
    build_offsets,
    check_hough_inputs,
    check_radius_window,
    finish_fit,
    integer_radius_window,
)
from throwcli.types import CIRCLE_BAD_WINDOW, CIRCLE_NO_EDGES, CIRCLE_TOO_FEW, CircleFit

MAX_SEARCHES = ("global", "shared")
_LOW32 = 0xFFFFFFFF
_RED_TPB = 256
#: Most blocks of the global maximum search (each folds a grid-stride share of the cells).
_GLOBAL_MAX_BLOCKS = 1024
_U8_3, _I32_1, _I32_2, _I32_3 = arr(np.uint8, 3), arr(np.int32, 1), arr(np.int32, 2), arr(np.int32, 3)
_I64_1 = arr(np.int64, 1)
_VOTE_SIG = (_U8_3, I64, I64, _I32_2, _I32_2, _I64_1, _I32_3)


@kernel(TILE * TILE, [_VOTE_SIG])
def k_vote_straightforward(edges, z, nr, dx, dy, counts, acc):
    """Thesis 3.6.1: thread per (pixel, plane); edge pixels vote with integer atomics."""
    h = edges.shape[1]
    w = edges.shape[2]
    x, y = cuda.grid(2)
    k = cuda.blockIdx.z
    if x < w and y < h and k < nr and edges[z, y, x] != 0:
        for j in range(counts[k]):
            cy = y - dy[k, j]
            cx = x - dx[k, j]
            if cy >= 0 and cy < h and cx >= 0 and cx < w:
                cuda.atomic.add(acc, (k, cy, cx), 1)


@kernel(TPB, [(_I32_3, I64, I64, I64, I64, I64, _I32_2, _I32_2, _I64_1, _I32_3)])
def k_vote_queue(points, z, n, h, w, nr, dx, dy, counts, acc):
    """Thesis 3.6.1, eq. 3.6.2: thread per (queued edge point, plane), integer atomics."""
    i = cuda.grid(1)
    k = cuda.blockIdx.y
    if i < n and k < nr:
        px = points[z, i, 0]
        py = points[z, i, 1]
        for j in range(counts[k]):
            cy = py - dy[k, j]
            cx = px - dx[k, j]
            if cy >= 0 and cy < h and cx >= 0 and cx < w:
                cuda.atomic.add(acc, (k, cy, cx), 1)


@kernel(TILE * TILE, [_VOTE_SIG])
def k_vote_inverse(edges, z, nr, dx, dy, counts, acc):
    """Thesis 3.6.2: thread per cell counts the edge pixels on its circle (no atomics)."""
    h = edges.shape[1]
    w = edges.shape[2]
    x, y = cuda.grid(2)
    k = cuda.blockIdx.z
    if x < w and y < h and k < nr:
        c = 0
        for j in range(counts[k]):
            ey = y + dy[k, j]
            ex = x + dx[k, j]
            if ey >= 0 and ey < h and ex >= 0 and ex < w and edges[z, ey, ex] != 0:
                c += 1
        acc[k, y, x] = c


@cuda.jit(device=True)
def _key(v, i):
    return (np.int64(v) << 32) | np.int64(_LOW32 - i)


@kernel(_RED_TPB, [(_I32_1, I64, _I64_1)])
def k_max_global(flat, n, best):
    """Thesis 3.6.4.1 with a packed (votes, index) key: each thread folds the cells
    ``i, i + gridsize, ...`` in a register, the block reduces its threads' keys in shared
    memory, and one atomic max per block (not per cell, all on one address) folds the
    blocks into ``best[0]``."""
    sm = cuda.shared.array(_RED_TPB, dtype=np.int64)
    tid = cuda.threadIdx.x
    i = cuda.grid(1)
    step = cuda.gridsize(1)
    mine = np.int64(-1)
    while i < n:
        k = _key(flat[i], i)
        if k > mine:
            mine = k
        i += step
    sm[tid] = mine
    cuda.syncthreads()
    s = _RED_TPB // 2
    while s > 0:
        if tid < s and sm[tid + s] > sm[tid]:
            sm[tid] = sm[tid + s]
        cuda.syncthreads()
        s //= 2
    if tid == 0 and sm[0] >= 0:
        cuda.atomic.max(best, 0, sm[0])


@kernel(_RED_TPB, [(_I32_1, I64, B1, _I64_1), (_I64_1, I64, B1, _I64_1)])
def k_max_shared(vals, n, is_keys, out):
    """Thesis 3.6.4.2: per-block maximum by a shared-memory tree reduction of packed keys
    (cells of the Hough space, or the previous level's block keys)."""
    sm = cuda.shared.array(_RED_TPB, dtype=np.int64)
    tid = cuda.threadIdx.x
    i = cuda.blockIdx.x * _RED_TPB + tid
    best = np.int64(-1)
    if i < n:
        best = vals[i] if is_keys else _key(vals[i], i)
    sm[tid] = best
    cuda.syncthreads()
    s = _RED_TPB // 2
    while s > 0:
        if tid < s and sm[tid + s] > sm[tid]:
            sm[tid] = sm[tid + s]
        cuda.syncthreads()
        s //= 2
    if tid == 0:
        out[cuda.blockIdx.x] = sm[0]


class CudaHoughWorkspace:
    """Device Hough space, offset tables and reduction buffers for one image size."""

    def __init__(self, shape, max_radii: int = 11, max_radius: int | None = None, stream=None):
        self.shape = (int(shape[0]), int(shape[1]))
        self.stream = stream if stream is not None else cuda.stream()
        self.max_radius = int(max_radius) if max_radius is not None else max(1, (min(self.shape) - 1) // 2)
        self._alloc(max(1, int(max_radii)))
        self._pattern = None  # (lo, nr, method) of the uploaded offsets
        self.h_best = cuda.pinned_array(1, np.int64)
        self._pack = None  # the standalone calls' edge map and points (see _upload)

    def _alloc(self, nr):
        h, w = self.shape
        cap = int(max_circle_pixels(float(self.max_radius)))
        self.nr_cap = nr
        self.acc = cuda.device_array((nr, h, w), np.int32, stream=self.stream)
        self.dx = np.empty((nr, cap), np.int32)
        self.dy = np.empty((nr, cap), np.int32)
        self.counts = np.empty(nr, np.int64)
        self.d_dx = cuda.device_array((nr, cap), np.int32, stream=self.stream)
        self.d_dy = cuda.device_array((nr, cap), np.int32, stream=self.stream)
        self.d_counts = cuda.device_array(nr, np.int64, stream=self.stream)
        ncell = nr * h * w
        self.d_red = (
            cuda.device_array(blocks1(ncell, _RED_TPB), np.int64, stream=self.stream),
            cuda.device_array(blocks1(blocks1(ncell, _RED_TPB), _RED_TPB), np.int64, stream=self.stream),
        )
        self.d_best = cuda.device_array(1, np.int64, stream=self.stream)
        self._pattern = None

    def ensure(self, shape, nr, rmax):
        if tuple(shape) != self.shape:
            self.__init__(shape, max(nr, self.nr_cap), None, self.stream)
        if rmax > self.max_radius:
            self.max_radius = rmax
            self._alloc(max(nr, self.nr_cap))
        elif nr > self.nr_cap:
            self._alloc(nr)

    def pattern(self, lo, nr, method):
        """Upload the voting offsets of planes lo..lo+nr-1 (host-drawn, as the CPU's)."""
        key = (lo, nr, method)
        if self._pattern != key:
            build_offsets(lo, nr, method, self.dx, self.dy, self.counts)
            s = self.stream
            self.d_dx.copy_to_device(self.dx, stream=s)
            self.d_dy.copy_to_device(self.dy, stream=s)
            self.d_counts.copy_to_device(self.counts, stream=s)
            self._pattern = key


def vote_device(ws, d_edges, z, d_points, n, lo, hi, strategy, method):
    """Queue the voting of image ``z`` of the device edge maps into ``ws.acc[:nr]``."""
    h, w = ws.shape
    nr = hi - lo + 1
    s = ws.stream
    ws.pattern(lo, nr, method)
    if strategy == "inverse":
        grid, block = grid2(h, w, nr)
        k_vote_inverse[grid, block, s](d_edges, z, nr, ws.d_dx, ws.d_dy, ws.d_counts, ws.acc)
        return
    flat = ws.acc[:nr].reshape(nr * h * w)
    k_fill_i32[blocks1(flat.shape[0]), TPB, s](flat, 0)
    if strategy == "straightforward":
        grid, block = grid2(h, w, nr)
        k_vote_straightforward[grid, block, s](d_edges, z, nr, ws.d_dx, ws.d_dy, ws.d_counts, ws.acc)
    else:
        if n:
            k_vote_queue[(blocks1(n), nr), TPB, s](d_points, z, n, h, w, nr, ws.d_dx, ws.d_dy, ws.d_counts, ws.acc)


def max_device(ws, nr, search="global") -> tuple[int, int, int, int]:
    """Maximum of the first ``nr`` planes: ``(votes, plane, row, col)`` (synchronises)."""
    h, w = ws.shape
    s = ws.stream
    ncell = nr * h * w
    flat = ws.acc[:nr].reshape(ncell)
    if search == "global":
        k_fill_i64[1, 32, s](ws.d_best, -1)
        k_max_global[min(blocks1(ncell, _RED_TPB), _GLOBAL_MAX_BLOCKS), _RED_TPB, s](flat, ncell, ws.d_best)
        res = ws.d_best
    else:
        nb = blocks1(ncell, _RED_TPB)
        k_max_shared[nb, _RED_TPB, s](flat, ncell, False, ws.d_red[0])
        level = 0
        while nb > 1:
            nxt = blocks1(nb, _RED_TPB)
            src, dst = ws.d_red[level % 2], ws.d_red[(level + 1) % 2]
            k_max_shared[nxt, _RED_TPB, s](src, nb, True, dst)
            nb = nxt
            level += 1
        res = ws.d_red[level % 2]
    res[:1].copy_to_host(ws.h_best, stream=s)
    s.synchronize()
    key = int(ws.h_best[0])
    votes = key >> 32
    idx = _LOW32 - (key & _LOW32)
    k, rem = divmod(idx, h * w)
    y, x = divmod(rem, w)
    return votes, k, y, x


def points_of(edges: np.ndarray) -> np.ndarray:
    """The non-zero pixels of an edge map as ``[x, y]`` int32 rows in raster order (the
    CPU's edge queue)."""
    ys, xs = np.nonzero(edges)
    return np.ascontiguousarray(np.stack([xs, ys], axis=1).astype(np.int32))


def _prepare(edges, points, strategy, draw, search):
    """The CPU stage's checks (:func:`~throwcli.stages.hough.check_hough_inputs`), the
    maximum search's name, and the edge points (from the map when not given)."""
    if search not in MAX_SEARCHES:
        raise ParameterError("max_search", f"must be one of {MAX_SEARCHES}; got {search!r}")
    e, pts, method = check_hough_inputs(edges, strategy, draw, points)
    return method, e, points_of(e) if pts is None else pts


def _upload(ws, e, pts):
    """One copy of an edge map and its points into the workspace's input pack; their
    device views ``(1, h, w)`` and ``(1, n, 2)``."""
    h, w = e.shape
    if ws._pack is None:
        ws._pack = Packed([("edges", (1, h, w), np.uint8), ("points", h * w * 2, np.int32)], ws.stream)
    pk = ws._pack
    n = max(1, pts.shape[0])
    pk.h["edges"][0] = e
    hp = pk.host_view("points", (1, n, 2))
    hp[0, : pts.shape[0]] = pts
    pk.upload(pk.end("points", (1, n, 2)))
    return pk.d["edges"], pk.device_view("points", (1, n, 2))


def hough_votes(edges, rmin, rmax, *, strategy="edge-queue", draw="pythagoras", points=None) -> np.ndarray:
    """The Hough space ``(nr, h, w)`` int32 computed on the GPU (as
    :func:`throwcli.stages.hough.hough_votes`, for tests and plots)."""
    method, e, pts = _prepare(edges, points, strategy, draw, "global")
    h, w = e.shape
    win = check_radius_window(rmin, rmax, h, w)
    nr = win[1] - win[0] + 1
    ws = CudaHoughWorkspace((h, w), nr, win[1])
    d_e, d_p = _upload(ws, e, pts)
    vote_device(ws, d_e, 0, d_p, pts.shape[0], win[0], win[1], strategy, method)
    out = ws.acc[:nr].copy_to_host(stream=ws.stream)
    ws.stream.synchronize()
    return out


def hough_circle(
    edges,
    rmin,
    rmax,
    *,
    strategy=config.HOUGH_STRATEGY,
    draw=config.CIRCLE_DRAW,
    points=None,
    refine=True,
    workspace=None,
    max_search="global",
) -> CircleFit:
    """Find the strongest circle with a radius in ``[rmin, rmax]`` by the Hough transform
    on the GPU.

    Parameters and result as :func:`throwcli.stages.hough.hough_circle` (the same votes,
    maximum, tie-break and statuses); ``workspace`` is a :class:`CudaHoughWorkspace`;
    ``max_search`` picks the global-memory (atomic) or shared-memory (reduction) maximum
    search of thesis 3.6.4. The refinement runs on the host on the edge points.
    """
    method, e, pts = _prepare(edges, points, strategy, draw, max_search)
    h, w = e.shape
    win = integer_radius_window(float(rmin), float(rmax), h, w)
    if win is None:
        return CircleFit.failed(CIRCLE_BAD_WINDOW)
    lo, hi = win
    nr = hi - lo + 1
    n = pts.shape[0]
    if n == 0:
        return CircleFit.failed(CIRCLE_NO_EDGES)
    if n < 3:
        return CircleFit.failed(CIRCLE_TOO_FEW)
    ws = workspace if workspace is not None else standalone_workspace(
        "hough", (h, w), lambda: CudaHoughWorkspace((h, w), nr, hi))
    ws.ensure((h, w), nr, hi)
    d_e, d_p = _upload(ws, e, pts)
    vote_device(ws, d_e, 0, d_p, n, lo, hi, strategy, method)
    votes, k, y, x = max_device(ws, nr, max_search)
    return finish_fit(votes, k, y, x, lo, pts, refine)
