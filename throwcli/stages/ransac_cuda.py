"""RANSAC circle detection on the GPU (thesis 3.7): one block of trials per image.

Mirrors :mod:`throwcli.stages.ransac` exactly: trial ``t`` of image ``i`` draws its three
edge points from counters ``3t..3t+2`` of the same counter-based stream (the device twin
of :mod:`throwcli.stages.rng`), computes the same circumcircle and counts the same drawn
pixels on the same dilated edge mask, with the rounding-exact arithmetic of
:mod:`throwcli.stages.cuda_common`. So a seed gives the CPU's per-trial inlier counts,
its winner (most inliers, lowest trial index on ties) and, after the host refinement on
the winner's nearby points (the CPU's ``refine_circle``), its circle.

``k_dilate``
    one thread per pixel gathers the ``(2k+1)^2`` neighbourhood of the edge map: the
    CPU's painted stamp mask as a race-free gather.
``k_ransac``
    grid = images, block = up to 1024 threads, each running trials ``tid, tid + blockDim,
    ...`` (thesis 3.7: one trial per thread when trials <= 1024); every thread keeps its
    best ``(inliers + 1) << 32 | (2**32 - 1 - t)`` and the block picks the overall best with
    one shared-memory ``atomic.max`` (thesis 3.7: the best pick without global memory).

``rng="xoroshiro"`` draws the points with ``numba.cuda.random``'s xoroshiro128+ instead
(one state per thread, seeded from the same seed): statistically equivalent, but the
draws differ from the CPU's, so only the counter-based default is exactly equal.
"""

from __future__ import annotations

import numpy as np
from numba import cuda
from numba.cuda.random import create_xoroshiro128p_states, xoroshiro128p_uniform_float64

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages import ransac as _cpu
from throwcli.stages.circle_draw import draw_code
from throwcli.stages.cuda_common import (
    circumcircle_r_d,
    count_circle_hits_d,
    grid2,
    trial_circle_d,
)
from throwcli.stages.fit import refine_circle
from throwcli.stages.rng import seed_to_u64, stream_key

_LOW32 = 0xFFFFFFFF
_MAX_TPB = 1024
RNGS = ("counter", "xoroshiro")


@cuda.jit
def k_dilate(edges, k, mask):
    """Inlier mask of image z: 1 where an edge pixel lies within ``k`` (Chebyshev)."""
    z = cuda.blockIdx.z
    h = edges.shape[1]
    w = edges.shape[2]
    x, y = cuda.grid(2)
    if x < w and y < h:
        v = 0
        for yy in range(max(y - k, 0), min(y + k, h - 1) + 1):
            for xx in range(max(x - k, 0), min(x + k, w - 1) + 1):
                if edges[z, yy, xx] != 0:
                    v = 1
        mask[z, y, x] = v


@cuda.jit(device=True)
def _score(cx, cy, r, ok, rmin, rmax, method, mask, z):
    if not ok or r < rmin or r > rmax:
        return -1
    return count_circle_hits_d(cx, cy, r, method, mask, z)


@cuda.jit
def k_ransac(points, npts, rmins, rmaxs, status, keys, trials, method, mask, scores, best):
    """Thesis 3.7.1-3.7.4 for image ``z = blockIdx.x``; writes every trial's inliers
    (-1: dropped) and the packed best into ``best[z]``."""
    z = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    sbest = cuda.shared.array(1, dtype=np.int64)
    if tid == 0:
        sbest[0] = -1
    cuda.syncthreads()
    mine = np.int64(-1)
    n = npts[z]
    for t in range(tid, trials, nt):
        s = -1
        if status[z] == 0:
            cx, cy, r, ok = trial_circle_d(points, z, n, keys[z], t)
            s = _score(cx, cy, r, ok, rmins[z], rmaxs[z], method, mask, z)
        scores[z, t] = s
        key = (np.int64(s + 1) << 32) | np.int64(_LOW32 - t)
        if key > mine:
            mine = key
    cuda.atomic.max(sbest, 0, mine)
    cuda.syncthreads()
    if tid == 0:
        best[z] = sbest[0]


@cuda.jit
def k_ransac_xoroshiro(points, npts, rmins, rmaxs, status, states, trials, method, mask, scores, best, circ):
    """As :func:`k_ransac` with per-thread xoroshiro128+ states (thesis 3.7.1's cuRAND
    with one state per thread); the winning thread also writes its circle to ``circ[z]``."""
    z = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    gid = z * nt + tid
    sbest = cuda.shared.array(1, dtype=np.int64)
    if tid == 0:
        sbest[0] = -1
    cuda.syncthreads()
    mine = np.int64(-1)
    bx = 0.0
    by = 0.0
    br = 0.0
    n = npts[z]
    for t in range(tid, trials, nt):
        s = -1
        cx = 0.0
        cy = 0.0
        r = 0.0
        if status[z] == 0:
            i = min(n - 1, np.int64(xoroshiro128p_uniform_float64(states, gid) * n))
            j = min(n - 1, np.int64(xoroshiro128p_uniform_float64(states, gid) * n))
            k = min(n - 1, np.int64(xoroshiro128p_uniform_float64(states, gid) * n))
            cx, cy, r, ok = circumcircle_r_d(
                np.float64(points[z, i, 0]), np.float64(points[z, i, 1]),
                np.float64(points[z, j, 0]), np.float64(points[z, j, 1]),
                np.float64(points[z, k, 0]), np.float64(points[z, k, 1]),
            )
            s = _score(cx, cy, r, ok, rmins[z], rmaxs[z], method, mask, z)
        scores[z, t] = s
        key = (np.int64(s + 1) << 32) | np.int64(_LOW32 - t)
        if key > mine:
            mine = key
            bx = cx
            by = cy
            br = r
    cuda.atomic.max(sbest, 0, mine)
    cuda.syncthreads()
    if tid == 0:
        best[z] = sbest[0]
    if mine == sbest[0]:
        circ[z, 0] = bx
        circ[z, 1] = by
        circ[z, 2] = br


class CudaRansacWorkspace:
    """Device mask, scores and results for RANSAC on ``images`` images of one size."""

    def __init__(self, shape, trials: int = config.RANSAC_TRIALS, images: int = 2, stream=None):
        self.shape = (int(shape[0]), int(shape[1]))
        self.images = int(images)
        self.trials = max(1, int(trials))
        self.stream = stream if stream is not None else cuda.stream()
        s = self.stream
        self.d_mask = cuda.device_array((self.images, *self.shape), np.uint8, stream=s)
        self.d_scores = cuda.device_array((self.images, self.trials), np.int32, stream=s)
        self.d_best = cuda.device_array(self.images, np.int64, stream=s)
        self.h_best = cuda.pinned_array(self.images, np.int64)
        self.h_small = cuda.pinned_array((4, self.images), np.float64)
        self.h_keys = cuda.pinned_array(self.images, np.uint64)
        self.d_small = cuda.device_array((4, self.images), np.float64, stream=s)
        self.d_keys = cuda.device_array(self.images, np.uint64, stream=s)
        self.d_circ = cuda.device_array((self.images, 3), np.float64, stream=s)

    def ensure(self, shape, trials, images):
        if tuple(shape) != self.shape or images > self.images or trials > self.trials:
            self.__init__(shape, max(trials, self.trials), max(images, self.images), self.stream)

    def xoroshiro_states(self, seed, nthreads):
        """Fresh per-thread states for ``seed`` (a seed replays the same draws)."""
        return create_xoroshiro128p_states(nthreads, seed=int(seed) & 0x7FFFFFFFFFFFFFFF, stream=self.stream)


def _threads(trials: int) -> int:
    return min(_MAX_TPB, max(32, ((trials + 31) // 32) * 32))


def launch_device(ws, d_edges, d_points, npts, rmins, rmaxs, trials, seed, inlier_tol, draw, streams, d_npts, rng="counter"):
    """Queue dilation and trials for ``m`` images already on the device.

    ``npts``/``rmins``/``rmaxs`` are host values; returns the host status codes and usable
    rmax per image (``ransac.window_status``). Nothing is synchronised.
    """
    if rng not in RNGS:
        raise ParameterError("rng", f"must be one of {RNGS}; got {rng!r}")
    m = len(npts)
    h, w = ws.shape
    k = _cpu.inlier_radius(inlier_tol)
    method = draw_code(draw)
    s = ws.stream
    st = np.empty(m, np.int64)
    rmx = np.empty(m, np.float64)
    for i in range(m):
        st[i], rmx[i] = _cpu.window_status(int(npts[i]), float(rmins[i]), float(rmaxs[i]), h, w)
    key0 = seed_to_u64(seed)
    for i in range(m):
        ws.h_keys[i] = stream_key(key0, np.uint64(streams[i]))
    ws.h_small[0, :m] = rmins[:m]
    ws.h_small[1, :m] = rmx
    ws.h_small[2, :m] = st
    ws.d_small.copy_to_device(ws.h_small, stream=s)
    ws.d_keys.copy_to_device(ws.h_keys, stream=s)
    grid, block = grid2(h, w, m)
    k_dilate[grid, block, s](d_edges, k, ws.d_mask)
    nt = _threads(trials)
    d_st = ws.d_small[2]
    if rng == "counter":
        k_ransac[m, nt, s](d_points, d_npts, ws.d_small[0], ws.d_small[1], d_st, ws.d_keys, trials, method,
                           ws.d_mask, ws.d_scores, ws.d_best)
    else:
        states = ws.xoroshiro_states(seed, m * nt)
        k_ransac_xoroshiro[m, nt, s](d_points, d_npts, ws.d_small[0], ws.d_small[1], d_st, states, trials, method,
                                     ws.d_mask, ws.d_scores, ws.d_best, ws.d_circ)
    return st, rmx


def fetch_best(ws, m):
    """Synchronise; ``(score, trial)`` of each image's winner (score -1: none kept)."""
    ws.d_best.copy_to_host(ws.h_best, stream=ws.stream)
    ws.stream.synchronize()
    out = []
    for i in range(m):
        key = int(ws.h_best[i])
        out.append(((key >> 32) - 1, _LOW32 - (key & _LOW32)))
    return out


def finish(points_host, n, status, best, trial, key, refine, out_row, rng="counter", cx=None):
    """Fill one ``(x, y, r, score, status)`` row like the CPU kernel's epilogue."""
    out_row[:] = (np.nan, np.nan, np.nan, 0.0, status)
    if status != _cpu.STATUS_OK:
        return
    if best < config.CIRCLE_MIN_SUPPORT:
        out_row[4] = _cpu.STATUS_NONE
        return
    if rng == "counter":
        x, y, r, _ = _cpu.trial_circle(points_host, n, key, trial)
    else:
        x, y, r = cx
    if refine:
        x, y, r, _ = refine_circle(
            points_host, n, x, y, r, float(config.CIRCLE_REFINE_BAND_PX), int(config.CIRCLE_REFINE_PASSES),
            int(config.RANSAC_REFINE_ITERS), float(config.CIRCLE_REFINE_MAX_SHIFT_PX),
        )
    out_row[:4] = (x, y, r, best)


def _run(points, n_points, shape, rmins, rmaxs, trials, seed, inlier_tol, draw, refine, streams, out, workspace, rng):
    m = points.shape[0]
    trials = _cpu.check_trials(trials)
    ws = workspace if workspace is not None else CudaRansacWorkspace(shape, trials, m)
    ws.ensure(shape, trials, m)
    s = ws.stream
    h, w = shape
    e = np.zeros((m, h, w), np.uint8)
    for i in range(m):
        p = points[i, : n_points[i]]
        e[i, p[:, 1], p[:, 0]] = 1
    d_e = cuda.to_device(e, stream=s)
    d_p = cuda.to_device(points, stream=s)
    d_n = cuda.to_device(np.asarray(n_points, np.int64), stream=s)
    st, _ = launch_device(ws, d_e, d_p, n_points, rmins, rmaxs, trials, seed, inlier_tol, draw, streams, d_n, rng)
    res = fetch_best(ws, m)
    keys = np.array(ws.h_keys[:m])
    circ = ws.d_circ.copy_to_host() if rng != "counter" else None
    for i in range(m):
        score, t = res[i]
        finish(points[i], int(n_points[i]), int(st[i]), score, t, keys[i], refine, out[i], rng,
               None if circ is None else tuple(circ[i]))
    return out


def ransac_circle(
    points,
    edges,
    rmin,
    rmax,
    *,
    trials=config.RANSAC_TRIALS,
    seed=config.RANSAC_SEED,
    inlier_tol=config.RANSAC_INLIER_TOL_PX,
    draw=config.CIRCLE_DRAW,
    refine=True,
    image_index=0,
    workspace=None,
    rng="counter",
):
    """Find the circle with a radius in ``[rmin, rmax]`` best supported by the edge points,
    on the GPU.

    Parameters and result as :func:`throwcli.stages.ransac.ransac_circle` (with the default
    ``rng="counter"``: the same trials, inlier counts, winner and circle for a seed);
    ``workspace`` is a :class:`CudaRansacWorkspace` (``workspace.d_scores`` holds the
    trials' inlier counts afterwards). ``rng="xoroshiro"`` uses numba.cuda.random instead.
    """
    p, h, w = _cpu.check_circle_inputs(points, edges)
    n = p.shape[0]
    pts = p.reshape(1, n, 2) if n else np.zeros((1, 1, 2), np.int32)
    out = np.empty((1, 5), np.float64)
    _run(pts, np.array([n], np.int64), (h, w), np.array([float(rmin)]), np.array([float(rmax)]), trials, seed,
         inlier_tol, draw, refine, (int(image_index),), out, workspace, rng)
    return _cpu.fits_from_out(out)[0]


def ransac_pair(points, n_points, edges, rmins, rmaxs, trials=config.RANSAC_TRIALS, seed=config.RANSAC_SEED,
                inlier_tol=config.RANSAC_INLIER_TOL_PX, draw=config.CIRCLE_DRAW, refine=True, out=None,
                workspace=None, rng="counter"):
    """RANSAC on a stereo pair (both images in one launch); as
    :func:`throwcli.stages.ransac.ransac_pair` with host inputs and an ``(m, 5)`` result."""
    pts, npts, e, lo, hi, out = _cpu.check_pair_inputs(points, n_points, edges, rmins, rmaxs, out)
    m = pts.shape[0]
    _run(pts, npts, e.shape[1:], lo, hi, trials, seed, inlier_tol, draw, refine, tuple(range(m)), out, workspace, rng)
    return out
