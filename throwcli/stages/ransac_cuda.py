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
from numba.cuda.random import (
    create_xoroshiro128p_states,
    xoroshiro128p_dtype,
    xoroshiro128p_uniform_float64,
)

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages import ransac as _cpu
from throwcli.stages.circle_draw import draw_code
from throwcli.stages.cuda_common import (
    I64,
    TILE,
    Packed,
    arr,
    circumcircle_r_d,
    count_circle_hits_d,
    grid2,
    kernel,
    standalone_workspace,
    trial_circle_d,
)
from throwcli.stages.fit import refine_circle
from throwcli.stages.rng import seed_to_u64, stream_key

_LOW32 = 0xFFFFFFFF
#: Most threads of a trial block (thesis 3.7: one trial per thread up to 1,024 trials); the
#: kernels are compiled with this launch bound, so their registers fit a block of it.
_MAX_TPB = 1024
RNGS = ("counter", "xoroshiro")
_U8_3, _I32_3, _F64_1, _I64_1 = arr(np.uint8, 3), arr(np.int32, 3), arr(np.float64, 1), arr(np.int64, 1)
_TRIAL_IN = (_I32_3, _I64_1, arr(np.float64, 2))
_TRIAL_OUT = (I64, I64, _U8_3, arr(np.int32, 2), _I64_1)


@kernel(TILE * TILE, [(_U8_3, I64, _U8_3)])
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


#: ``ransac.window_status``'s own Python body as a device function (one rule for both).
_window_status_d = cuda.jit(device=True)(_cpu.window_status.py_func)


@cuda.jit(device=True)
def _image_setup(npts, rwin, z, mask):
    """Status (``ransac.window_status``) and usable rmax of image ``z``, on the device."""
    return _window_status_d(npts[z], rwin[0, z], rwin[1, z], mask.shape[1], mask.shape[2])


@cuda.jit(device=True)
def _score(cx, cy, r, ok, rmin, rmax, method, mask, z):
    if not ok or r < rmin or r > rmax:
        return -1
    return count_circle_hits_d(cx, cy, r, method, mask, z)


@kernel(_MAX_TPB, [_TRIAL_IN + (arr(np.uint64, 1),) + _TRIAL_OUT])
def k_ransac(points, npts, rwin, keys, trials, method, mask, scores, best):
    """Thesis 3.7.1-3.7.4 for image ``z = blockIdx.x``; writes every trial's inliers
    (-1: dropped) and the packed best into ``best[z]``. ``rwin[0, z]``/``rwin[1, z]``:
    the radius window; the status comes from the count as on the CPU."""
    z = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    sbest = cuda.shared.array(1, dtype=np.int64)
    if tid == 0:
        sbest[0] = -1
    cuda.syncthreads()
    mine = np.int64(-1)
    n = npts[z]
    status, rmax = _image_setup(npts, rwin, z, mask)
    for t in range(tid, trials, nt):
        s = -1
        if status == 0:
            cx, cy, r, ok = trial_circle_d(points, z, n, keys[z], t)
            s = _score(cx, cy, r, ok, rwin[0, z], rmax, method, mask, z)
        scores[z, t] = s
        key = (np.int64(s + 1) << 32) | np.int64(_LOW32 - t)
        if key > mine:
            mine = key
    cuda.atomic.max(sbest, 0, mine)
    cuda.syncthreads()
    if tid == 0:
        best[z] = sbest[0]


@kernel(_MAX_TPB, [_TRIAL_IN + (arr(xoroshiro128p_dtype, 1),) + _TRIAL_OUT + (arr(np.float64, 2),)])
def k_ransac_xoroshiro(points, npts, rwin, states, trials, method, mask, scores, best, circ):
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
    status, rmax = _image_setup(npts, rwin, z, mask)
    for t in range(tid, trials, nt):
        s = -1
        cx = 0.0
        cy = 0.0
        r = 0.0
        if status == 0:
            i = min(n - 1, np.int64(xoroshiro128p_uniform_float64(states, gid) * n))
            j = min(n - 1, np.int64(xoroshiro128p_uniform_float64(states, gid) * n))
            k = min(n - 1, np.int64(xoroshiro128p_uniform_float64(states, gid) * n))
            cx, cy, r, ok = circumcircle_r_d(
                np.float64(points[z, i, 0]), np.float64(points[z, i, 1]),
                np.float64(points[z, j, 0]), np.float64(points[z, j, 1]),
                np.float64(points[z, k, 0]), np.float64(points[z, k, 1]),
            )
            s = _score(cx, cy, r, ok, rwin[0, z], rmax, method, mask, z)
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
    """Device mask, scores and results for RANSAC on ``images`` images of one size, and the
    input pack of the standalone calls (radius windows, keys, counts, edges, points: one
    copy). ``best``: optional (host, device) views of at least ``images`` int64 to hold the
    packed winners (a caller's pack, fetched with its other results)."""

    def __init__(self, shape, trials: int = config.RANSAC_TRIALS, images: int = 2, stream=None, best=None):
        self._best_views = best
        self.shape = (int(shape[0]), int(shape[1]))
        self.images = m = int(images)
        self.trials = max(1, int(trials))
        self.stream = stream if stream is not None else cuda.stream()
        s = self.stream
        h, w = self.shape
        self.d_mask = cuda.device_array((m, h, w), np.uint8, stream=s)
        self.d_scores = cuda.device_array((m, self.trials), np.int32, stream=s)
        if best is not None and best[0].shape[0] >= m:
            # a caller's packed buffers (e.g. CudaCannyWorkspace.pout), so the winners come
            # back in the same copy as the edge maps
            self.h_best, self.d_best = best
        else:
            self.d_best = cuda.device_array(m, np.int64, stream=s)
            self.h_best = cuda.pinned_array(m, np.int64)
        self.d_circ = cuda.device_array((m, 3), np.float64, stream=s)
        self._pack = None  # the standalone calls' input pack, made on first use

    @property
    def pack(self) -> Packed:
        if self._pack is None:
            h, w = self.shape
            m = self.images
            self._pack = Packed([("rwin", (2, m), np.float64), ("keys", m, np.uint64), ("npts", m, np.int64),
                                 ("edges", (m, h, w), np.uint8), ("points", m * h * w * 2, np.int32)], self.stream)
        return self._pack

    def ensure(self, shape, trials, images):
        if tuple(shape) != self.shape or images > self.images or trials > self.trials:
            self.__init__(shape, max(trials, self.trials), max(images, self.images), self.stream, self._best_views)

    def xoroshiro_states(self, seed, nthreads):
        """Fresh per-thread states for ``seed`` (a seed replays the same draws)."""
        return create_xoroshiro128p_states(nthreads, seed=int(seed) & 0x7FFFFFFFFFFFFFFF, stream=self.stream)


def threads_for(trials: int) -> int:
    """Threads of a trial block: one per trial in whole warps, at most the kernels' launch
    bound ``_MAX_TPB`` (more trials loop)."""
    return min(_MAX_TPB, max(32, ((trials + 31) // 32) * 32))


def fill_inputs(rwin, keys, rmins, rmaxs, seed, streams) -> None:
    """Host inputs of a launch, known before any image is processed: the radius windows
    (``rwin[0]`` rmin, ``rwin[1]`` rmax) and each image's counter-based stream key."""
    m = len(streams)
    rwin[0, :m] = rmins[:m]
    rwin[1, :m] = rmaxs[:m]
    key0 = seed_to_u64(seed)
    for i in range(m):
        keys[i] = stream_key(key0, np.uint64(streams[i]))


def statuses(npts, rmins, rmaxs, shape) -> np.ndarray:
    """The per-image status codes the kernels computed (``ransac.window_status``), on the host."""
    h, w = shape
    return np.array([_cpu.window_status(int(npts[i]), float(rmins[i]), float(rmaxs[i]), h, w)[0]
                     for i in range(len(npts))], np.int64)


def launch_device(ws, d_edges, d_points, d_npts, d_rwin, d_keys, m, trials, seed, inlier_tol, draw, rng="counter"):
    """Queue dilation and trials for ``m`` images already on the device (edges, points,
    counts, radius windows and keys as filled by :func:`fill_inputs`); ``seed`` only
    seeds the xoroshiro states. Nothing is synchronised."""
    if rng not in RNGS:
        raise ParameterError("rng", f"must be one of {RNGS}; got {rng!r}")
    h, w = ws.shape
    k = _cpu.inlier_radius(inlier_tol)
    method = draw_code(draw)
    s = ws.stream
    grid, block = grid2(h, w, m)
    k_dilate[grid, block, s](d_edges, k, ws.d_mask)
    nt = threads_for(trials)
    if rng == "counter":
        k_ransac[m, nt, s](d_points, d_npts, d_rwin, d_keys, trials, method, ws.d_mask, ws.d_scores, ws.d_best)
    else:
        states = ws.xoroshiro_states(seed, m * nt)
        k_ransac_xoroshiro[m, nt, s](d_points, d_npts, d_rwin, states, trials, method, ws.d_mask, ws.d_scores,
                                     ws.d_best, ws.d_circ)


def fetch_best(ws, m, circles: bool = False):
    """Synchronise; ``(score, trial)`` of each image's winner (score -1: none kept), and
    with ``circles`` the winners' circles of the xoroshiro kernel (else None)."""
    ws.d_best.copy_to_host(ws.h_best, stream=ws.stream)
    circ = ws.d_circ.copy_to_host(stream=ws.stream) if circles else None
    ws.stream.synchronize()
    return decode_best(ws, m), circ


def decode_best(ws, m):
    """``(score, trial)`` of each image's winner from the host copy ``ws.h_best`` (already
    fetched, e.g. with a caller's other results)."""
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


def finish_all(points, n_points, st, best, keys, refine, out, rng, circ) -> None:
    """Every image's result row from the fetched winners (host refinement, as the CPU)."""
    for i in range(len(best)):
        score, t = best[i]
        finish(points[i], int(n_points[i]), int(st[i]), score, t, keys[i], refine, out[i], rng,
               None if circ is None else tuple(circ[i]))


def _run(points, n_points, shape, rmins, rmaxs, trials, seed, inlier_tol, draw, refine, streams, out, workspace, rng):
    m = points.shape[0]
    trials = _cpu.check_trials(trials)
    ws = workspace if workspace is not None else standalone_workspace(
        "ransac", tuple(shape), lambda: CudaRansacWorkspace(shape, trials, m))
    ws.ensure(shape, trials, m)
    pk = ws.pack
    nmax = max(1, int(np.max(n_points[:m])))
    fill_inputs(pk.h["rwin"], pk.h["keys"], rmins, rmaxs, seed, streams)
    pk.h["npts"][:m] = n_points[:m]
    e = pk.h["edges"]
    e[:m] = 0
    hp = pk.host_view("points", (m, nmax, 2))
    for i in range(m):
        p = points[i, : n_points[i]]
        e[i, p[:, 1], p[:, 0]] = 1
        hp[i, : n_points[i]] = p
    pk.upload(pk.end("points", (m, nmax, 2)))  # one copy: windows, keys, counts, edges, points
    d_e = pk.d["edges"] if m == ws.images else pk.d["edges"][:m]
    launch_device(ws, d_e, pk.device_view("points", (m, nmax, 2)), pk.d["npts"], pk.d["rwin"], pk.d["keys"], m, trials,
                  seed, inlier_tol, draw, rng)
    best, circ = fetch_best(ws, m, rng != "counter")
    st = statuses(n_points, rmins, rmaxs, shape)
    finish_all(points, n_points, st, best, np.array(pk.h["keys"][:m]), refine, out, rng, circ)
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
