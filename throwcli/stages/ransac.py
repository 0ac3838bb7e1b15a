"""RANSAC circle detection on the CPU (thesis 3.7), the default detector.

Every trial (thesis 3.7: one GPU thread each) draws three edge points, computes the circle
through them in closed form (3.7.2), drops it when the three are collinear or its radius
lies outside the window (3.7.3: the radius test instead of point distances), draws the
circle (trigonometry or Pythagoras, 3.6.3) and counts its pixels that lie on edge pixels
(3.7.4). The trial with most inliers wins; ties go to the lowest trial index.

Determinism and races. The random indices are a pure function of
``(seed, image index, trial index)`` (:mod:`~throwcli.stages.rng`), and each ``prange``
iteration writes only its own slot of the per-trial score array; the winner is then picked
serially. So a seed gives the same circle at any thread count, and a CUDA kernel using the
same helpers draws the same triples.

Inlier test. ``inlier_tol = 0`` counts drawn pixels that are edge pixels (the thesis);
``inlier_tol = k >= 1`` counts drawn pixels with an edge pixel in their
``(2k+1) x (2k+1)`` neighbourhood (``k = floor(inlier_tol)``; 1 -> 3x3), which forgives the
one-pixel jitter of Canny edges. The neighbourhood is not searched per drawn pixel: the edge
points are painted once, dilated, into a per-image mask with a frame stamp (an int32 that
grows every call), so the mask never needs clearing and each drawn pixel costs one load.

Refinement (beyond the thesis, default on): least squares (Kasa, then Gauss-Newton) on the
edge points within ``config.CIRCLE_REFINE_BAND_PX`` of the winning circle, twice, for a
sub-pixel centre and radius. ``score`` stays the winner's inlier count.

The pair kernel runs the left and right image's trials in one ``prange`` region
(``2 * trials`` iterations), so a stereo pair pays for one thread fork/join.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages.circle_draw import (
    DRAW_TRIG,
    clipped_band,
    col_arc_hits,
    count_hits_pythagoras,
    count_hits_trig,
    draw_code,
    row_arc_hits,
)
from throwcli.stages.fit import refine_circle
from throwcli.stages.jit import twin
from throwcli.stages.rng import random_index, seed_to_u64, stream_key
from throwcli.types import (
    CIRCLE_BAD_WINDOW,
    CIRCLE_NO_EDGES,
    CIRCLE_NONE,
    CIRCLE_OK,
    CIRCLE_TOO_FEW,
    CircleFit,
)

#: Status codes in column 4 of the kernels' ``out`` rows, and their words.
STATUS_OK, STATUS_NO_EDGES, STATUS_TOO_FEW, STATUS_NONE, STATUS_BAD_WINDOW = 0, 1, 2, 3, 4
STATUS_WORDS = (CIRCLE_OK, CIRCLE_NO_EDGES, CIRCLE_TOO_FEW, CIRCLE_NONE, CIRCLE_BAD_WINDOW)

_STAMP_MAX = 2**31 - 2
#: Score of a trial whose count stopped once it could no longer beat an earlier trial
#: (:func:`count_hits_bounded`; only with ``RansacWorkspace.prune``).
PRUNED = -2
#: The bounded count visits every PRUNE_PHASES-th line of the circle's arcs per phase.
PRUNE_PHASES = 4


@njit(cache=True)
def circumcircle(x1, y1, x2, y2, x3, y3):
    """The circle through three points in closed form (thesis 3.7.2, eqs. 3.7.3-3.7.5).

    Returns ``cx, cy, r, ok``; ``ok`` is False for collinear (or repeated) points.
    """
    u2 = x2 - x1
    v2 = y2 - y1
    u3 = x3 - x1
    v3 = y3 - y1
    d = 2.0 * (u2 * v3 - v2 * u3)
    if d == 0.0:
        return 0.0, 0.0, 0.0, False
    s2 = u2 * u2 + v2 * v2
    s3 = u3 * u3 + v3 * v3
    ux = (v3 * s2 - v2 * s3) / d
    uy = (u2 * s3 - u3 * s2) / d
    return x1 + ux, y1 + uy, math.sqrt(ux * ux + uy * uy), True


@njit(cache=True)
def trial_circle(points, n, key, t):
    """Trial ``t``'s three random edge points (thesis 3.7.1; counters 3t..3t+2 of the
    image's stream ``key``) and the circle through them: ``cx, cy, r, ok``."""
    c = np.int64(3) * np.int64(t)
    i = random_index(key, c, n)
    j = random_index(key, c + 1, n)
    k = random_index(key, c + 2, n)
    return circumcircle(
        np.float64(points[i, 0]),
        np.float64(points[i, 1]),
        np.float64(points[j, 0]),
        np.float64(points[j, 1]),
        np.float64(points[k, 0]),
        np.float64(points[k, 1]),
    )


@njit(cache=True)
def paint_edges(points, n, mask, stamp, k):
    """Stamp the ``(2k+1)^2`` neighbourhood of every edge point into ``mask``: the edge map
    dilated by the inlier tolerance, so that thesis 3.7.4's 'does the drawn point lie on an
    edge point' is one load per drawn pixel."""
    h = mask.shape[0]
    w = mask.shape[1]
    for i in range(n):
        px = points[i, 0]
        py = points[i, 1]
        for y in range(max(py - k, 0), min(py + k, h - 1) + 1):
            for x in range(max(px - k, 0), min(px + k, w - 1) + 1):
                mask[y, x] = stamp


@njit(cache=True)
def count_hits_bounded(cx, cy, r, mask, stamp, best):
    """:func:`~throwcli.stages.circle_draw.count_hits_pythagoras` (thesis 3.7.4), or
    :data:`PRUNED` as soon as the count provably cannot exceed ``best``.

    The same lines of the same arcs are visited, in :data:`PRUNE_PHASES` interleaved
    passes (every 4th line, then the ones after them, ...), so that a trial off the ball
    shows its misses early; after each pass the hits so far plus two per line not yet
    visited (each line holds at most two pixels) bound the final count. A trial whose bound
    is ``<= best`` cannot win (ties go to the earlier trial), so RANSAC's winner is the
    same. ``best < 0``: the plain count.
    """
    if best < 0:
        return count_hits_pythagoras(cx, cy, r, mask, stamp)
    hgt = mask.shape[0]
    wid = mask.shape[1]
    r2 = r * r
    lo1, hi1 = clipped_band(cy, r, hgt)
    lo2, hi2 = clipped_band(cx, r, wid)
    left = 2 * (max(hi1 - lo1 + 1, 0) + max(hi2 - lo2 + 1, 0))
    n = 0
    for ph in range(PRUNE_PHASES):
        a1 = lo1 + ph
        a2 = lo2 + ph
        n += row_arc_hits(cx, cy, r2, a1, hi1, PRUNE_PHASES, wid, mask, stamp)
        n += col_arc_hits(cx, cy, r2, a2, hi2, PRUNE_PHASES, hgt, mask, stamp)
        if hi1 >= a1:
            left -= 2 * ((hi1 - a1) // PRUNE_PHASES + 1)
        if hi2 >= a2:
            left -= 2 * ((hi2 - a2) // PRUNE_PHASES + 1)
        if n + left <= best:
            return PRUNED
    return n


@njit(cache=True)
def window_status(n, rmin, rmax, h, w):
    """Status code of one image before any trial, and the usable ``rmax``: a window must
    start at >= 1 px, not be empty, and hold a circle that fits the image."""
    limit = (min(h, w) - 1) / 2.0
    if not (rmin >= 1.0 and rmin <= rmax and rmin <= limit):
        return STATUS_BAD_WINDOW, rmax
    if n == 0:
        return STATUS_NO_EDGES, rmax
    if n < 3:
        return STATUS_TOO_FEW, rmax
    return STATUS_OK, min(rmax, limit)


@njit(cache=True, inline="always")
def _setup_image(i, points, n_points, rmins, rmaxs, tol_k, mask, stamp, out):
    """Status and usable rmax of image ``i`` in ``out[i]``; its edges painted when ok."""
    h = mask.shape[1]
    w = mask.shape[2]
    st, rmax_i = window_status(n_points[i], rmins[i], rmaxs[i], h, w)
    out[i, 0] = np.nan
    out[i, 1] = np.nan
    out[i, 2] = rmax_i  # the usable rmax until the result overwrites it
    out[i, 3] = 0.0
    out[i, 4] = st
    if st == STATUS_OK:
        paint_edges(points[i], n_points[i], mask[i], stamp, tol_k)


@njit(cache=True, inline="always")
def _trial_score(i, t, points, n_points, rmins, keys, method, mask, stamp, out, best):
    """Inlier count of trial ``t`` of image ``i`` (thesis 3.7.2-3.7.4); -1 when dropped;
    :data:`PRUNED` when (Pythagoras drawing, ``best >= 0``) it cannot exceed ``best``.
    Inlined into the trial loops (Numba IR inlining: no call, no reference counting),
    so the method branch stays next to the Pythagoras loop, which LLVM then keeps tight
    (measured ~2x faster than calling count_circle_hits)."""
    if out[i, 4] != STATUS_OK:
        return np.int32(-1)
    cx, cy, r, ok = trial_circle(points[i], n_points[i], keys[i], t)
    if not ok or r < rmins[i] or r > out[i, 2]:
        return np.int32(-1)
    if method == DRAW_TRIG:
        return np.int32(count_hits_trig(cx, cy, r, mask[i], stamp))
    return np.int32(count_hits_bounded(cx, cy, r, mask[i], stamp, best))


@njit(cache=True, inline="always")
def _finish_image(i, points, n_points, keys, trials, refine, band, passes, iters, max_shift,
                  min_support, scores, out):
    """The winner of image ``i`` (most inliers, ties to the lowest trial), refined."""
    if out[i, 4] != STATUS_OK:
        out[i, 2] = np.nan
        return
    best = -1
    bt = -1
    for t in range(trials):
        s = scores[i * trials + t]
        if s > best:
            best = s
            bt = t
    if best < min_support:
        out[i, 2] = np.nan
        out[i, 4] = STATUS_NONE
        return
    cx, cy, r, ok = trial_circle(points[i], n_points[i], keys[i], bt)
    if refine:
        cx, cy, r, ok = refine_circle(points[i], n_points[i], cx, cy, r, band, passes, iters, max_shift)
    out[i, 0] = cx
    out[i, 1] = cy
    out[i, 2] = r
    out[i, 3] = best


def _ransac_kernel(
    points, n_points, rmins, rmaxs, keys, trials, tol_k, method, refine,
    band, passes, iters, max_shift, min_support, mask, stamp, scores, out, per_image=False,
    prune=False,
):
    """RANSAC for ``m`` images at once (thesis 3.7; m = 2: a stereo pair).

    ``points (m, N, 2)`` int32 ``[x, y]``, ``n_points (m,)`` valid rows, ``rmins/rmaxs (m,)``,
    ``keys (m,)`` uint64 stream keys, ``mask (m, h, w)`` int32 stamp masks, ``scores
    (m * trials,)`` int32 (trial inliers, -1 dropped), ``out (m, 5)`` float64 rows
    ``x, y, r, score, status code``.

    ``per_image``: one parallel iteration per image doing its painting, trials, winner and
    refinement (when there are no more threads than images: the serial set-up and
    refinement then run in parallel too); otherwise one iteration per trial. Each trial's
    score is the same either way, so is the result.

    ``prune`` (per image only, where each image's trials run in order): a trial stops
    counting once it cannot beat the best earlier trial (:func:`count_hits_bounded`) and
    scores :data:`PRUNED`; the winner is the same, the other scores are complete again
    after :func:`complete_scores`.
    """
    m = points.shape[0]
    if per_image:
        for i in prange(m):
            _setup_image(i, points, n_points, rmins, rmaxs, tol_k, mask, stamp, out)
            best = -1
            for t in range(trials):
                s = _trial_score(i, t, points, n_points, rmins, keys, method, mask, stamp, out,
                                 best if prune else -1)
                scores[i * trials + t] = s
                best = max(best, s)
            _finish_image(i, points, n_points, keys, trials, refine, band, passes, iters, max_shift,
                          min_support, scores, out)
        return
    for i in range(m):
        _setup_image(i, points, n_points, rmins, rmaxs, tol_k, mask, stamp, out)
    for it in prange(m * trials):
        i = it // trials
        t = it - i * trials
        scores[it] = _trial_score(i, t, points, n_points, rmins, keys, method, mask, stamp, out, -1)
    for i in range(m):
        _finish_image(i, points, n_points, keys, trials, refine, band, passes, iters, max_shift,
                      min_support, scores, out)


#: the kernel on the calling thread alone, and in one parallel region (stages/jit.py)
ransac_kernel_serial = twin(_ransac_kernel, "ransac_kernel_serial", False)
ransac_kernel = twin(_ransac_kernel, "ransac_kernel", True)


def inlier_radius(inlier_tol: float) -> int:
    """The neighbourhood half-width ``k = floor(inlier_tol)`` of an inlier tolerance."""
    tol = float(inlier_tol)
    if not (tol >= 0 and math.isfinite(tol)):
        raise ParameterError("inlier_tol", f"must be a finite number >= 0; got {inlier_tol!r}")
    return int(math.floor(tol + 1e-9))


class RansacWorkspace:
    """Buffers for RANSAC on ``images`` images of one size, made once per flight.

    The stamp masks are never cleared: each call paints with a new stamp.

    ``prune`` (default False): trials that cannot beat an earlier one stop counting
    (:func:`count_hits_bounded`), the same winners in less time; their ``scores`` are
    :data:`PRUNED` until :func:`complete_scores` (which :func:`ransac_candidates` calls)
    counts them. The per-frame pipeline sets it; with it False every score is complete.
    """

    prune: bool = False

    def __init__(self, shape: tuple[int, int], trials: int = config.RANSAC_TRIALS, images: int = 2):
        self.shape = (int(shape[0]), int(shape[1]))
        self.images = int(images)
        self.mask = np.zeros((self.images, *self.shape), np.int32)
        self.scores = np.empty(self.images * max(1, int(trials)), np.int32)
        self.keys = np.zeros(self.images, np.uint64)
        self.stamp = 0

    def ensure(self, shape: tuple[int, int], trials: int, images: int) -> None:
        """Make the buffers fit (grow only; a new shape reallocates)."""
        if tuple(shape) != self.shape or images > self.images:
            self.__init__(shape, max(trials, self.scores.size // max(self.images, 1)), max(images, self.images))
        if self.scores.size < images * trials:
            self.scores = np.empty(images * trials, np.int32)

    def next_stamp(self) -> int:
        self.stamp += 1
        if self.stamp > _STAMP_MAX:
            self.mask[...] = 0
            self.stamp = 1
        return self.stamp


def check_trials(trials) -> int:
    """The number of trials as an int (shared with the CUDA twin).

    Raises
    ------
    ParameterError
        ``trials`` is below 1.
    """
    t = int(trials)
    if t < 1:
        raise ParameterError("trials", f"must be >= 1; got {trials!r}")
    return t


def _run(points, n_points, shape, rmins, rmaxs, trials, seed, inlier_tol, draw, refine, streams, out, workspace,
         seeds=None):
    m = points.shape[0]
    trials = check_trials(trials)
    k = inlier_radius(inlier_tol)
    method = draw_code(draw)
    ws = workspace if workspace is not None else RansacWorkspace(shape, trials, m)
    ws.ensure(shape, trials, m)
    keys = ws.keys[:m]
    if seeds is not None:
        _fill_pair_keys(seeds, keys)  # frame s: its seed's streams 0 and 1
    elif streams is None:
        _fill_keys(seed_to_u64(seed), keys)  # streams 0..m-1
    else:
        s = seed_to_u64(seed)
        keys[:] = [stream_key(s, np.uint64(st)) for st in streams]
    # a stereo pair's 2 x 1,024 trials finish before a parallel region's threads wake up (and
    # a region stalls for milliseconds when other processes hold the cores): serial below
    # RANSAC_PARALLEL_MIN_TRIALS; every trial scores the same either way, so does the result
    par = numba.get_num_threads() > 1 and m * trials >= config.RANSAC_PARALLEL_MIN_TRIALS
    (ransac_kernel if par else ransac_kernel_serial)(
        points, n_points, rmins, rmaxs, keys, trials, k, method, bool(refine),
        float(config.CIRCLE_REFINE_BAND_PX), int(config.CIRCLE_REFINE_PASSES),
        int(config.RANSAC_REFINE_ITERS), float(config.CIRCLE_REFINE_MAX_SHIFT_PX),
        int(config.CIRCLE_MIN_SUPPORT), ws.mask[:m], np.int32(ws.next_stamp()), ws.scores, out,
        numba.get_num_threads() <= m, bool(ws.prune),
    )
    return out


@njit(cache=True)
def _fill_keys(seed, keys):
    """The stream keys of streams ``0 .. len(keys) - 1``."""
    for i in range(keys.shape[0]):
        keys[i] = stream_key(seed, np.uint64(i))


@njit(cache=True)
def _fill_pair_keys(seeds, keys):
    """Stereo frame ``s``'s stream keys: streams 0 and 1 of ``seeds[s]`` (uint64)."""
    for i in range(keys.shape[0]):
        keys[i] = stream_key(seeds[i // 2], np.uint64(i % 2))


def fits_from_out(out: np.ndarray) -> list[CircleFit]:
    """The kernels' ``(m, 5)`` result rows as :class:`CircleFit` objects."""
    fits = []
    for row in np.asarray(out):
        code = int(row[4])
        if code == STATUS_OK:
            fits.append(CircleFit(float(row[0]), float(row[1]), float(row[2]), float(row[3]), CIRCLE_OK))
        else:
            fits.append(CircleFit.failed(STATUS_WORDS[code]))
    return fits


def check_circle_inputs(points, edges) -> tuple[np.ndarray, int, int]:
    """Validate :func:`ransac_circle`'s points and edge map (shared with the CUDA twin).

    Returns
    -------
    points : (n, 2) int32, C-contiguous
    h, w : int
        The image size.

    Raises
    ------
    ParameterError
        ``edges`` not 2-D; ``points`` not (n, 2) or outside the image.
    """
    e = np.asarray(edges)
    if e.ndim != 2:
        raise ParameterError("edges", f"must be a 2-D image; got shape {e.shape}")
    h, w = e.shape
    p = np.ascontiguousarray(points, dtype=np.int32)
    if p.size == 0:
        return p.reshape(0, 2), h, w
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError("points", f"must be an (n, 2) array of [x, y]; got shape {p.shape}")
    if p[:, 0].min() < 0 or p[:, 1].min() < 0 or p[:, 0].max() >= w or p[:, 1].max() >= h:
        raise ParameterError("points", "must lie inside the edge image")
    return p, h, w


def ransac_circle(
    points: np.ndarray,
    edges: np.ndarray,
    rmin: float,
    rmax: float,
    *,
    trials: int = config.RANSAC_TRIALS,
    seed: int = config.RANSAC_SEED,
    inlier_tol: float = config.RANSAC_INLIER_TOL_PX,
    draw: str = config.CIRCLE_DRAW,
    refine: bool = True,
    image_index: int = 0,
    workspace: RansacWorkspace | None = None,
) -> CircleFit:
    """Find the circle with a radius in ``[rmin, rmax]`` best supported by the edge points.

    Parameters
    ----------
    points : (n, 2) int32
        Edge points ``[x, y]`` (x column, y row), the non-zero pixels of ``edges`` (raster
        order from the Canny stage; any order works).
    edges : (h, w) array
        The edge map; gives the image size (the inlier test uses ``points``).
    rmin, rmax : float
        Radius window in px; ``rmax`` is clipped to ``(min(h, w) - 1) / 2``.
    trials : int
        Number of random triples (thesis: 1024).
    seed : int
        Seed of the counter-based generator; a seed gives the same result at any thread count.
    inlier_tol : float
        0: a drawn pixel is an inlier when it is an edge pixel; k >= 1: when an edge pixel
        lies in its ``(2k+1)^2`` neighbourhood (1 -> 3x3).
    draw : {"pythagoras", "trig"}
        How the trial circles are drawn (thesis 3.6.3).
    refine : bool
        Least-squares refinement on the winner's nearby edge points (sub-pixel result).
    image_index : int
        Random stream: 0 draws the triples of the left image of :func:`ransac_pair`, 1 the right.
    workspace : RansacWorkspace, optional
        Reused buffers (``images >= 1``); ``workspace.scores[:trials]`` holds the trials'
        inlier counts afterwards (-1: dropped).

    Returns
    -------
    CircleFit
        ``score`` = the winner's inlier count; or failed with ``bad_radius_window``,
        ``no_edges``, ``too_few_edges`` or ``no_circle`` (no trial kept, e.g. only
        collinear triples, or fewer than ``config.CIRCLE_MIN_SUPPORT`` inliers).
    """
    p, h, w = check_circle_inputs(points, edges)
    n = p.shape[0]
    pts = p.reshape(1, n, 2) if n else np.zeros((1, 1, 2), np.int32)
    out = np.empty((1, 5), np.float64)
    _run(
        pts, np.array([n], np.int64), (h, w), np.array([float(rmin)]), np.array([float(rmax)]),
        trials, seed, inlier_tol, draw, refine, (int(image_index),), out, workspace,
    )
    return fits_from_out(out)[0]


def check_pair_inputs(points, n_points, edges, rmins, rmaxs, out):
    """Validate and coerce :func:`ransac_pair`'s inputs (shared with the CUDA twin).

    Returns
    -------
    (points (m, N>=1, 2) int32, n_points (m,) int64, edges, rmins, rmaxs, out)

    Raises
    ------
    ParameterError
        Names the first bad argument.
    """
    pts = np.asarray(points)
    if pts.ndim != 3 or pts.shape[2] != 2:
        raise ParameterError("points", f"must be (m, N, 2); got shape {pts.shape}")
    if pts.dtype != np.int32 or not pts.flags.c_contiguous:
        pts = np.ascontiguousarray(pts, dtype=np.int32)
    m = pts.shape[0]
    e = np.asarray(edges)
    if e.ndim != 3 or e.shape[0] != m:
        raise ParameterError("edges", f"must be ({m}, h, w); got shape {e.shape}")
    npts = np.asarray(n_points, dtype=np.int64).reshape(m)
    if (npts < 0).any() or (npts > pts.shape[1]).any():
        raise ParameterError("n_points", "must lie in [0, N]")
    if pts.shape[1] == 0:
        pts = np.zeros((m, 1, 2), np.int32)
    lo = np.asarray(rmins, dtype=np.float64).reshape(m)
    hi = np.asarray(rmaxs, dtype=np.float64).reshape(m)
    if out is None:
        out = np.empty((m, 5), np.float64)
    elif out.shape != (m, 5) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ParameterError("out", f"must be a C-contiguous ({m}, 5) float64 array")
    return pts, npts, e, lo, hi, out


def ransac_pair(
    points: np.ndarray,
    n_points: np.ndarray,
    edges: np.ndarray,
    rmins: np.ndarray,
    rmaxs: np.ndarray,
    trials: int = config.RANSAC_TRIALS,
    seed: int = config.RANSAC_SEED,
    inlier_tol: float = config.RANSAC_INLIER_TOL_PX,
    draw: str = config.CIRCLE_DRAW,
    refine: bool = True,
    out: np.ndarray | None = None,
    workspace: RansacWorkspace | None = None,
) -> np.ndarray:
    """RANSAC on a stereo pair in one parallel region (the pipeline's entry point).

    Parameters
    ----------
    points : (2, N, 2) int32
        Left and right edge points ``[x, y]``; rows ``>= n_points[i]`` are ignored.
    n_points : (2,) int
        Valid edge points per image.
    edges : (2, h, w) array
        Edge maps (give the image size).
    rmins, rmaxs : (2,) float
        Radius window per image.
    trials, seed, inlier_tol, draw, refine
        As :func:`ransac_circle`; image ``i`` draws from random stream ``i``, so
        ``ransac_pair(...)[i]`` equals ``ransac_circle(..., image_index=i)``.
    out : (2, 5) float64, optional
        Result rows ``x, y, r, score, status code`` (``STATUS_WORDS[code]``; x, y, r NaN
        unless ok), filled in place and returned; see :func:`fits_from_out`.
    workspace : RansacWorkspace, optional
        Reused buffers (make one per flight).

    Returns
    -------
    out : (2, 5) float64
    """
    pts, npts, e, lo, hi, out = check_pair_inputs(points, n_points, edges, rmins, rmaxs, out)
    _run(pts, npts, e.shape[1:], lo, hi, trials, seed, inlier_tol, draw, refine, None, out, workspace)
    return out


def ransac_pair_prepared(points, n_points, shape, rmins, rmaxs, trials, seed, inlier_tol, draw, refine, out, workspace):
    """:func:`ransac_pair` without its input checks, for the per-frame pipeline.

    ``points (2, N, 2)`` C-contiguous int32 inside ``shape``, ``n_points (2,)`` int64 in
    ``[0, N]``, ``rmins/rmaxs (2,)`` float64 and ``out (2, 5)`` C-contiguous float64 as
    the Canny stage and :class:`~throwcli.detect.cpu.CpuImpl` make them; the result is
    exactly :func:`ransac_pair`'s.
    """
    return _run(points, n_points, shape, rmins, rmaxs, trials, seed, inlier_tol, draw, refine, None, out, workspace)


def ransac_frames_prepared(points, n_points, shape, rmins, rmaxs, trials, seeds, inlier_tol, draw, refine, out, workspace):
    """:func:`ransac_pair_prepared` for many stereo frames in one kernel call (the throughput
    mode): images ``2 s, 2 s + 1`` are frame ``s``'s, drawn from the streams of
    ``seeds[s]`` ((n,) uint64, :func:`~throwcli.stages.rng.seed_to_u64` of each frame's
    seed), so each frame's rows of ``out`` are exactly :func:`ransac_pair`'s with its seed.
    ``points (2 n, N, 2)``, ``n_points``, ``rmins``, ``rmaxs`` (2 n,) and ``out (2 n, 5)``
    as :func:`ransac_pair_prepared` takes them."""
    return _run(points, n_points, shape, rmins, rmaxs, trials, 0, inlier_tol, draw, refine, None, out, workspace,
                seeds=seeds)


# --- candidates for stereo-consistent acquisition (beyond the thesis) -----------------------


@njit(cache=True)
def _top_candidates(points, n, key, scores, rmin, rmax, kmax, min_sep_frac, band, passes, iters, max_shift, out):
    """The ``kmax`` best distinct trial circles of one image, refined: rows x, y, r, score.

    A trial is distinct when its centre lies farther than ``min_sep_frac * r`` from every
    circle already taken; ties keep the lower trial index (argsort is stable).
    """
    order = np.argsort(-scores.astype(np.int64), kind="mergesort")
    k = 0
    for oi in range(order.size):
        t = order[oi]
        s = scores[t]
        if s <= 0 or k >= kmax:
            break
        cx, cy, r, ok = trial_circle(points, n, key, t)
        if not ok or r < rmin or r > rmax:
            continue
        far = True
        for j in range(k):
            dx = cx - out[j, 0]
            dy = cy - out[j, 1]
            lim = min_sep_frac * max(r, out[j, 2])
            if dx * dx + dy * dy < lim * lim:
                far = False
                break
        if not far:
            continue
        rx, ry, rr, rok = refine_circle(points, n, cx, cy, r, band, passes, iters, max_shift)
        out[k, 0] = rx
        out[k, 1] = ry
        out[k, 2] = rr
        out[k, 3] = s
        k += 1
    return k


@njit(cache=True)
def _complete(points, n, key, scores, mask, stamp):
    """Count the :data:`PRUNED` trials of one image to the end (thesis 3.7.4; Pythagoras
    drawing: the only one that prunes); returns how many were."""
    k = 0
    for t in range(scores.shape[0]):
        if scores[t] == PRUNED:
            cx, cy, r, _ = trial_circle(points, n, key, t)
            scores[t] = count_hits_pythagoras(cx, cy, r, mask, stamp)
            k += 1
    return k


def complete_scores(points, n_points, key_of, scores, trials: int, mask, stamp: int) -> None:
    """Make every score of a pruned RANSAC call (``RansacWorkspace.prune``) complete, in
    place: each :data:`PRUNED` trial counted to the end, as an unpruned call scores it.

    Parameters
    ----------
    points, n_points
        As passed to that call; image ``i``'s scores are ``scores[i * trials:(i + 1) * trials]``.
    key_of : callable
        ``key_of(i)``: image ``i``'s stream key (uint64).
    mask : (m, h, w) int32, stamp : int
        The call's stamp masks and stamp (the workspace's, before its next call).
    """
    for i in range(points.shape[0]):
        sc = scores[i * trials: (i + 1) * trials]
        if n_points[i] >= 3 and (sc == PRUNED).any():
            _complete(points[i], int(n_points[i]), np.uint64(key_of(i)), sc, mask[i], np.int32(stamp))


def ransac_candidates(points, n_points, rmins, rmaxs, seed, workspace: RansacWorkspace, trials: int, kmax: int = 6) -> list[np.ndarray]:
    """Distinct candidate circles of each image from the trials of the last :func:`ransac_pair`.

    Parameters
    ----------
    points, n_points, rmins, rmaxs, seed, trials
        Exactly as passed to the :func:`ransac_pair` call whose ``workspace`` this is.
    kmax : int
        Candidates per image at most.

    Returns
    -------
    list of (k_i, 4) float64 arrays ``x, y, r, score``, best first.

    A pruned call's scores (``workspace.prune``) are completed first
    (:func:`complete_scores`, with ``workspace.mask`` and ``workspace.stamp``).
    """
    s = seed_to_u64(seed)
    if getattr(workspace, "prune", False):
        complete_scores(points, n_points, lambda i: stream_key(s, np.uint64(i)), workspace.scores, trials,
                        workspace.mask, workspace.stamp)
    res = []
    for i in range(points.shape[0]):
        out = np.zeros((kmax, 4))
        n = int(n_points[i])
        if n < 3:
            res.append(out[:0])
            continue
        key = np.array([stream_key(s, np.uint64(i))], dtype=np.uint64)[0]
        k = _top_candidates(
            points[i], n, key, workspace.scores[i * trials : (i + 1) * trials], float(rmins[i]), float(rmaxs[i]),
            int(kmax), 0.5, float(config.CIRCLE_REFINE_BAND_PX), int(config.CIRCLE_REFINE_PASSES),
            int(config.RANSAC_REFINE_ITERS), float(config.CIRCLE_REFINE_MAX_SHIFT_PX), out,
        )
        res.append(out[:k])
    return res
