"""Hough circle transform on the CPU (thesis 3.6), three voting strategies.

The Hough space has one plane per integer radius of the window ``rmin..rmax`` and one cell
per pixel (thesis eq. 3.6.1). Cell ``(r, y, x)`` holds the number of edge pixels on the
circle of radius ``r`` around ``(x, y)`` as :mod:`~throwcli.stages.circle_draw` draws it.

Strategies (thesis 3.6.1, 3.6.2):

``straightforward``
    one task per pixel: every pixel checks whether it is an edge and, if so, votes around
    itself in every radius plane.
``edge-queue``
    the edge points are first put in a queue (raster order; the Canny stage's ``points``
    when given), then every (edge point, radius) votes: work ~ edge points, not pixels.
``inverse``
    inverse checking: every cell counts the edge pixels on its own circle; no cell is
    written by two tasks, at the price of walking every cell's circle.

Races. On the GPU the thesis needs atomic increments for the straightforward voting. Here
the work is partitioned by radius plane instead: ``prange`` runs over planes and the
iteration that owns plane ``k`` is the only writer of ``acc[k]`` (a plane of a 300x300
image is 180 kB of uint16 and stays in the core's L2 while it is voted). Per-thread
accumulators would cost a full Hough space per thread plus a reduction; a window of ~10
radii already gives two cores five planes each. The inverse strategy needs no partition
argument (each cell is its own writer) and runs over (plane, row) pairs for balance.

Maximum (thesis 3.6.4): each plane's maximum is found by the iteration that owns it, while
the plane is still in cache (the thesis's per-block maxima), then one serial pass over the
planes picks the overall maximum. Ties go to the lowest radius, then row, then column:
the first maximum in C order of ``acc[r - rmin, y, x]``, whatever the thread count.

Refinement (beyond the thesis, default on): the integer centre and radius are refined by
:func:`~throwcli.stages.fit.refine_circle` on the edge points within
``config.CIRCLE_REFINE_BAND_PX`` of the Hough circle, so Hough results are sub-pixel too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages.circle_draw import circle_offsets, draw_code, max_circle_pixels
from throwcli.stages.fit import refine_circle
from throwcli.types import (
    CIRCLE_BAD_WINDOW,
    CIRCLE_NO_EDGES,
    CIRCLE_NONE,
    CIRCLE_OK,
    CIRCLE_TOO_FEW,
    CircleFit,
)

#: The voting strategies (``config.HOUGH_STRATEGIES``, the vocabulary's one home).
STRATEGIES = config.HOUGH_STRATEGIES


def integer_radius_window(rmin: float, rmax: float, h: int, w: int) -> tuple[int, int] | None:
    """The integer radii ``ceil(rmin)..floor(rmax)`` a Hough search can use in an ``h x w``
    image, ``rmax`` clipped to the largest circle that fits (``(min(h, w) - 1) // 2``);
    ``None`` when the window is empty, starts below 1 or above that limit.
    """
    if not (math.isfinite(rmin) and math.isfinite(rmax)):
        return None
    lo = int(math.ceil(rmin - 1e-9))
    hi = int(math.floor(rmax + 1e-9))
    limit = (min(h, w) - 1) // 2
    if rmin < 1 or lo > hi or lo > limit:
        return None
    return lo, min(hi, limit)


class HoughWorkspace:
    """Buffers for one image size, allocated once per flight and reused every frame.

    Parameters
    ----------
    shape : (h, w)
        Subimage size.
    max_radii : int
        Most radius planes a window will need (``rmax - rmin + 1``); a larger window grows
        the workspace once.
    max_radius : int, optional
        Largest radius (sizes the offset tables); default the largest that fits the image.
    """

    def __init__(self, shape: tuple[int, int], max_radii: int = 11, max_radius: int | None = None):
        h, w = int(shape[0]), int(shape[1])
        self.shape = (h, w)
        self.max_radius = int(max_radius) if max_radius is not None else max(1, (min(h, w) - 1) // 2)
        self._alloc(max(1, int(max_radii)))
        self.queue = np.empty((h * w, 2), np.int32)

    def _alloc(self, nr: int) -> None:
        h, w = self.shape
        cap = int(max_circle_pixels(float(self.max_radius)))
        # votes per cell never exceed the pixels of one circle (< 2**16 for r < 10000)
        self.acc = np.zeros((nr, h, w), np.uint16)
        self.dx = np.empty((nr, cap), np.int32)
        self.dy = np.empty((nr, cap), np.int32)
        self.counts = np.empty(nr, np.int64)
        self.plane_best = np.empty((nr, 3), np.int64)

    def ensure(self, shape: tuple[int, int], nr: int, rmax: int) -> None:
        """Make the buffers fit ``shape``, ``nr`` planes and radius ``rmax`` (grow only)."""
        if tuple(shape) != self.shape:
            self.__init__(shape, max(nr, self.acc.shape[0]), None)
        if rmax > self.max_radius:
            self.max_radius = rmax
            self._alloc(max(nr, self.acc.shape[0]))
        elif nr > self.acc.shape[0]:
            self._alloc(nr)


@njit(cache=True)
def build_offsets(rmin, nr, method, dx, dy, counts):
    """The voting pattern of every radius plane (thesis 3.6.3): circle offsets per radius.

    Shared with the CUDA twin, which draws the pattern on the host and uploads it, so the
    votes are bit-identical.

    Parameters
    ----------
    rmin : int
        Radius of plane 0.
    nr : int
        Number of planes.
    method : int
        ``circle_draw`` kernel code (``draw_code(draw)``).
    dx, dy : (>= nr, cap) int32
        Offsets of plane ``k`` in ``dx[k, :counts[k]]``, ``dy[k, :counts[k]]``.
    counts : (>= nr,) int64
    """
    for k in range(nr):
        counts[k] = circle_offsets(rmin + k, method, dx[k], dy[k])


@njit(cache=True)
def _queue_edges(edges, queue):
    """The edge-point queue (thesis 3.6.1, 3.7.1) in raster order; returns its length."""
    n = 0
    for y in range(edges.shape[0]):
        for x in range(edges.shape[1]):
            if edges[y, x] != 0:
                queue[n, 0] = x
                queue[n, 1] = y
                n += 1
    return n


@njit(cache=True)
def _plane_argmax(acc, k, best):
    """Maximum of plane ``k`` and its first position in raster order (thesis 3.6.4).

    Each row's maximum is a branch-free reduction the compiler vectorises; only a row that
    beats the best so far is searched for the column."""
    h = acc.shape[1]
    w = acc.shape[2]
    bv = np.int64(-1)
    by = 0
    bx = 0
    for y in range(h):
        row = acc[k, y]
        m = row[0]
        for x in range(1, w):
            v = row[x]
            m = v if v > m else m
        if np.int64(m) > bv:
            bv = np.int64(m)
            by = y
            for x in range(w):
                if row[x] == m:
                    bx = x
                    break
    best[k, 0] = bv
    best[k, 1] = by
    best[k, 2] = bx


@njit(cache=True, parallel=True)
def _vote_straightforward(edges, nr, dx, dy, counts, acc, best):
    """Straightforward strategy (thesis 3.6.1): every pixel tests itself and, if it is an
    edge, votes around itself. One prange iteration per radius plane: no two iterations
    write the same cell."""
    h = edges.shape[0]
    w = edges.shape[1]
    for k in prange(nr):
        acc[k, :, :] = 0
        m = counts[k]
        for y in range(h):
            for x in range(w):
                if edges[y, x] == 0:
                    continue
                for j in range(m):
                    cy = y - dy[k, j]
                    cx = x - dx[k, j]
                    if cy >= 0 and cy < h and cx >= 0 and cx < w:
                        acc[k, cy, cx] += 1
        _plane_argmax(acc, k, best)


@njit(cache=True, parallel=True)
def _vote_edge_queue(queue, n, h, w, nr, dx, dy, counts, acc, best):
    """Edge-queue strategy (thesis 3.6.1, eq. 3.6.2): every queued edge point votes in
    every radius plane. One prange iteration per plane (the race-free partition)."""
    for k in prange(nr):
        acc[k, :, :] = 0
        m = counts[k]
        for i in range(n):
            px = queue[i, 0]
            py = queue[i, 1]
            for j in range(m):
                cy = py - dy[k, j]
                cx = px - dx[k, j]
                if cy >= 0 and cy < h and cx >= 0 and cx < w:
                    acc[k, cy, cx] += 1
        _plane_argmax(acc, k, best)


@njit(cache=True, parallel=True)
def _vote_inverse(edges, nr, dx, dy, counts, acc):
    """Inverse-checking strategy (thesis 3.6.2): every cell counts the edge pixels on its
    own circle; each cell is written by its own task only."""
    h = edges.shape[0]
    w = edges.shape[1]
    for idx in prange(nr * h):
        k = idx // h
        y = idx - k * h
        m = counts[k]
        for x in range(w):
            c = 0
            for j in range(m):
                ey = y + dy[k, j]
                ex = x + dx[k, j]
                if ey >= 0 and ey < h and ex >= 0 and ex < w and edges[ey, ex] != 0:
                    c += 1
            acc[k, y, x] = c


@njit(cache=True, parallel=True)
def _plane_maxima(acc, nr, best):
    """Per-plane maxima (thesis 3.6.4), one prange iteration per plane."""
    for k in prange(nr):
        _plane_argmax(acc, k, best)


@njit(cache=True)
def _pick_best(best, nr):
    """Overall maximum over the planes; ties go to the lowest radius (plane order), within
    a plane to the lowest row then column (already resolved by :func:`_plane_argmax`)."""
    bk = 0
    for k in range(1, nr):
        if best[k, 0] > best[bk, 0]:
            bk = k
    return bk


def check_hough_inputs(edges, strategy: str, draw: str, points=None):
    """Validate a Hough search's inputs (shared with :mod:`throwcli.stages.hough_cuda`).

    Parameters
    ----------
    edges : (h, w) array
        Edge map; a non-uint8 map becomes 0/255 uint8 (any non-zero is an edge).
    strategy : str
        One of :data:`STRATEGIES`.
    draw : str
        One of ``config.CIRCLE_DRAWS``.
    points : (n, 2) int, optional
        Edge points ``[x, y]`` inside the image.

    Returns
    -------
    edges : (h, w) uint8, C-contiguous
    points : (n, 2) int32 or None
    method : int
        The drawing method's kernel code.

    Raises
    ------
    ParameterError
        ``edges`` not 2-D, ``strategy`` or ``draw`` not a known name, ``points`` of the
        wrong shape or outside the image.
    """
    if strategy not in STRATEGIES:
        raise ParameterError("strategy", f"must be one of {STRATEGIES}; got {strategy!r}")
    method = draw_code(draw)
    e = np.asarray(edges)
    if e.ndim != 2:
        raise ParameterError("edges", f"must be a 2-D image; got shape {e.shape}")
    if e.dtype != np.uint8:
        e = (e != 0).astype(np.uint8) * np.uint8(255)
    e = np.ascontiguousarray(e)
    h, w = e.shape
    pts = None if points is None else _coerce_points(points, h, w)
    return e, pts, method


def _coerce_points(points, h: int, w: int) -> np.ndarray:
    p = np.ascontiguousarray(points, dtype=np.int32)
    if p.ndim != 2 or (p.size and p.shape[1] != 2):
        raise ParameterError("points", f"must be an (n, 2) array of [x, y]; got shape {p.shape}")
    if p.size == 0:
        return p.reshape(0, 2)
    if p[:, 0].min() < 0 or p[:, 1].min() < 0 or p[:, 0].max() >= w or p[:, 1].max() >= h:
        raise ParameterError("points", "must lie inside the edge image")
    return p


def check_radius_window(rmin: float, rmax: float, h: int, w: int) -> tuple[int, int]:
    """:func:`integer_radius_window`, raising where the search cannot run.

    Raises
    ------
    ParameterError
        ``rmin``: the window ``rmin..rmax`` is empty, starts below 1 or does not fit.
    """
    win = integer_radius_window(float(rmin), float(rmax), h, w)
    if win is None:
        raise ParameterError("rmin", f"..rmax window {rmin}..{rmax} is empty, starts below 1 "
                             f"or does not fit a {h}x{w} image")
    return win


def _run_votes(e, lo, hi, strategy, method, queue, ws):
    """Fill ``ws.acc[:nr]`` and ``ws.plane_best[:nr]`` (``ws`` already fits)."""
    h, w = e.shape
    nr = hi - lo + 1
    build_offsets(lo, nr, method, ws.dx, ws.dy, ws.counts)
    if strategy == "straightforward":
        _vote_straightforward(e, nr, ws.dx, ws.dy, ws.counts, ws.acc, ws.plane_best)
    elif strategy == "edge-queue":
        _vote_edge_queue(queue, queue.shape[0], h, w, nr, ws.dx, ws.dy, ws.counts, ws.acc, ws.plane_best)
    else:
        _vote_inverse(e, nr, ws.dx, ws.dy, ws.counts, ws.acc)
        _plane_maxima(ws.acc, nr, ws.plane_best)


def _edge_queue(e, pts, ws, needed: bool):
    """The edge points: the caller's, or the queue built into the workspace when a step
    needs it; otherwise only their number. Returns ``(queue or None, n)``."""
    if pts is not None:
        return pts, pts.shape[0]
    if needed:
        n = int(_queue_edges(e, ws.queue))
        return ws.queue[:n], n
    return None, int(np.count_nonzero(e))


def hough_votes(
    edges: np.ndarray,
    rmin: float,
    rmax: float,
    *,
    strategy: str = "edge-queue",
    draw: str = "pythagoras",
    points: np.ndarray | None = None,
) -> np.ndarray:
    """The Hough space itself, ``(rmax - rmin + 1, h, w)`` int32 (a copy; for tests and
    plots). Plane ``k`` is radius ``ceil(rmin) + k``.

    Raises
    ------
    ParameterError
        Bad inputs (:func:`check_hough_inputs`) or radius window (:func:`check_radius_window`).
    """
    e, pts, method = check_hough_inputs(edges, strategy, draw, points)
    h, w = e.shape
    win = check_radius_window(rmin, rmax, h, w)
    ws = HoughWorkspace((h, w), win[1] - win[0] + 1, win[1])
    queue, _ = _edge_queue(e, pts, ws, strategy == "edge-queue")
    _run_votes(e, win[0], win[1], strategy, method, queue, ws)
    return ws.acc[: win[1] - win[0] + 1].astype(np.int32)


def hough_circle(
    edges: np.ndarray,
    rmin: float,
    rmax: float,
    *,
    strategy: str = config.HOUGH_STRATEGY,
    draw: str = config.CIRCLE_DRAW,
    points: np.ndarray | None = None,
    refine: bool = True,
    workspace: HoughWorkspace | None = None,
) -> CircleFit:
    """Find the strongest circle with a radius in ``[rmin, rmax]`` by the Hough transform.

    Parameters
    ----------
    edges : (h, w) uint8
        Canny edge map, 0 or 255 (any non-zero counts as an edge).
    rmin, rmax : float
        Radius window in px; the integer radii ``ceil(rmin)..floor(rmax)`` are searched,
        ``rmax`` clipped to ``(min(h, w) - 1) // 2``.
    strategy : {"straightforward", "edge-queue", "inverse"}
        Voting strategy (thesis 3.6.1, 3.6.2); all give the same Hough space.
    draw : {"pythagoras", "trig"}
        How the voting circles are drawn (thesis 3.6.3); both give the same pixels.
    points : (n, 2) int32, optional
        The edge points ``[x, y]`` in raster order (the Canny stage's queue); built from
        ``edges`` when omitted. Used by ``edge-queue`` voting and by the refinement.
    refine : bool
        Refine centre and radius by least squares on the edge points within
        ``config.CIRCLE_REFINE_BAND_PX`` of the Hough circle (sub-pixel result).
    workspace : HoughWorkspace, optional
        Preallocated buffers, reused across frames; one is made per call when omitted.

    Returns
    -------
    CircleFit
        ``x, y, r`` in subimage px, ``score`` the votes of the winning cell; or a failed
        fit: ``no_edges`` (empty map), ``too_few_edges`` (< 3 edge points), ``no_circle``
        (fewer than ``config.CIRCLE_MIN_SUPPORT`` votes), ``bad_radius_window``.

    Raises
    ------
    ParameterError
        Bad inputs (:func:`check_hough_inputs`).
    """
    e, pts, method = check_hough_inputs(edges, strategy, draw, points)
    h, w = e.shape
    win = integer_radius_window(float(rmin), float(rmax), h, w)
    if win is None:
        return CircleFit.failed(CIRCLE_BAD_WINDOW)
    lo, hi = win
    nr = hi - lo + 1
    ws = workspace if workspace is not None else HoughWorkspace((h, w), nr, hi)
    ws.ensure((h, w), nr, hi)
    queue, n = _edge_queue(e, pts, ws, refine or strategy == "edge-queue")
    if n == 0:
        return CircleFit.failed(CIRCLE_NO_EDGES)
    if n < 3:
        return CircleFit.failed(CIRCLE_TOO_FEW)
    _run_votes(e, lo, hi, strategy, method, queue, ws)
    k = int(_pick_best(ws.plane_best, nr))
    votes, cy, cx = (int(v) for v in ws.plane_best[k])
    return finish_fit(votes, k, cy, cx, lo, queue, refine)


def finish_fit(votes: int, k: int, y: int, x: int, lo: int, points: np.ndarray, refine: bool) -> CircleFit:
    """The result of a Hough maximum (shared with the CUDA twin).

    Parameters
    ----------
    votes, k, y, x : int
        The winning cell's votes, plane, row and column.
    lo : int
        Radius of plane 0.
    points : (n, 2) int32
        The edge points, for the refinement.
    refine : bool
        Refine by least squares on the points near the circle (thesis 3.6 + beyond).

    Returns
    -------
    CircleFit
        ``no_circle`` below ``config.CIRCLE_MIN_SUPPORT`` votes, else ``ok``.
    """
    if votes < config.CIRCLE_MIN_SUPPORT:
        return CircleFit.failed(CIRCLE_NONE)
    cx, cy, r = float(x), float(y), float(lo + k)
    if refine:
        cx, cy, r, _ = refine_circle(
            points, points.shape[0], cx, cy, r, config.CIRCLE_REFINE_BAND_PX,
            config.CIRCLE_REFINE_PASSES, config.RANSAC_REFINE_ITERS,
            config.CIRCLE_REFINE_MAX_SHIFT_PX,
        )
    return CircleFit(float(cx), float(cy), float(r), float(votes), CIRCLE_OK)
