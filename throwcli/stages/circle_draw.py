"""Drawing a digital circle by trigonometry or by Pythagoras (thesis 3.6.3, 3.7.3).

Both Hough voting and RANSAC inlier counting walk the pixels of a circle. The thesis names
the two pitfalls: a uniform angle step draws the same pixel repeatedly on small circles and
skips pixels on large ones (3.6.3.1); iterating one coordinate and solving for the other by
Pythagoras skips pixels wherever the circle is steep (3.6.3.2).

Both are handled here by splitting the circle into its four arcs by slope:

* the left and right arcs, where ``|x - cx| >= |y - cy|``: one pixel per integer row ``y``,
  ``x = round(cx +- h(y - cy))``;
* the top and bottom arcs, where ``|y - cy| > |x - cx|``: one pixel per integer column.

``h(d)`` is the half chord at distance ``d`` from the centre. *Pythagoras*:
``h = sqrt(r^2 - d^2)`` (3.6.6). *Trigonometry*: the angle of the row, ``theta = asin(d/r)``,
then ``h = r cos(theta)`` (3.6.4); ``r sin(theta)`` is the row itself. Stepping the angle by
exactly one row (or column) of the minor coordinate is the thesis's 'finer steps' fix taken
to its limit: no step lands on the pixel of the previous one (no repeated votes) and none
jumps over one (no skipped pixels), since on each arc the slope is at most 1. The pixel is
kept only if it lies in its own arc's slope region (``>=`` versus ``>``), so the arcs are
disjoint: no pixel is drawn twice, also at the 45-degree seams, and the seams join without
gaps. For an integer centre and radius the result is exactly the midpoint (Bresenham)
circle, ``round`` being round-half-up, ``floor(v + 0.5)``; both methods give the same
pixels (the rounding margin, at least ``1 / (8 r)``, dwarfs the float error between the
two formulas).

The kernels are plain scalar loops writing into preallocated arrays, with no allocation and
no Python objects, so a CUDA module can compile the same functions as device functions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from throwcli import config
from throwcli.errors import ParameterError

#: Drawing methods, as the kernels take them (the CUDA twins test ``method == 1`` too).
DRAW_PYTHAGORAS = 0
DRAW_TRIG = 1
#: Kernel code of each name of ``config.CIRCLE_DRAWS`` (the vocabulary's one home, in the
#: order ``pythagoras, trig``; tests/test_hough.py checks the pairing).
DRAW_METHODS = dict(zip(config.CIRCLE_DRAWS, (DRAW_PYTHAGORAS, DRAW_TRIG)))

_SQRT1_2 = 0.7071067811865476


def draw_code(name: str) -> int:
    """The kernel code of a drawing method name.

    Parameters
    ----------
    name : {"pythagoras", "trig"}
        One of ``config.CIRCLE_DRAWS``.

    Raises
    ------
    ParameterError
        ``draw`` is not one of them.
    """
    try:
        return DRAW_METHODS[name]
    except (KeyError, TypeError):
        raise ParameterError("draw", f"must be one of {config.CIRCLE_DRAWS}; got {name!r}") from None


@njit(cache=True)
def round_half_up(v):
    """Round to the nearest integer, halves up (the same on every backend, unlike rint)."""
    return np.int64(math.floor(v + 0.5))


@njit(cache=True)
def half_chord(d, r, method):
    """Half the chord at distance ``d`` from the centre of a circle of radius ``r``
    (thesis 3.6.3.1 / 3.6.3.2); ``-1`` where the line misses the circle."""
    t = r * r - d * d
    if t < 0.0:
        return -1.0
    if method == DRAW_TRIG:
        return r * math.cos(math.asin(d / r))
    return math.sqrt(t)


@njit(cache=True)
def arc_band(c, r):
    """First and last integer line (row or column) that can hold a pixel of the arcs
    centred on ``c``: ``|line - c| <= r / sqrt(2) + 1``, the seam plus rounding."""
    b = r * _SQRT1_2 + 1.0
    if b > r:
        b = r
    return np.int64(math.ceil(c - b)), np.int64(math.floor(c + b))


@njit(cache=True)
def max_circle_pixels(r):
    """An upper bound on the pixel count of a circle of radius ``r`` (for buffer sizes)."""
    return 4 * (2 * np.int64(r * _SQRT1_2 + 1.0) + 2) + 4


@njit(cache=True)
def arc_pair(c, h, ad, strict):
    """The two pixels ``round(c +- h)`` of one line of an arc, each with whether it belongs
    to this arc's slope region: ``|p - c| >= ad`` for the side arcs (``strict`` False),
    ``> ad`` for the top and bottom arcs. The second is dropped when it repeats the first.
    Scalars only, so that it inlines into the hot loops (an array argument would cost a
    reference-count round trip per call)."""
    p = round_half_up(c + h)
    m = round_half_up(c - h)
    if strict:
        okp = abs(p - c) > ad
        okm = m != p and abs(m - c) > ad
    else:
        okp = abs(p - c) >= ad
        okm = m != p and abs(m - c) >= ad
    return p, okp, m, okm


@njit(cache=True)
def draw_circle(cx, cy, r, method, xs, ys):
    """Write the pixels of the circle (centre ``cx, cy``, radius ``r``) into ``xs, ys``
    and return their number (thesis 3.6.3). Order: rows of the side arcs, then columns of
    the top and bottom arcs. ``xs``/``ys`` need ``max_circle_pixels(r)`` slots."""
    n = 0
    cap = xs.shape[0]
    lo, hi = arc_band(cy, r)
    for y in range(lo, hi + 1):
        d = y - cy
        h = half_chord(d, r, method)
        if h < 0.0:
            continue
        p, okp, m, okm = arc_pair(cx, h, abs(d), False)
        if okp and n < cap:
            xs[n] = p
            ys[n] = y
            n += 1
        if okm and n < cap:
            xs[n] = m
            ys[n] = y
            n += 1
    lo, hi = arc_band(cx, r)
    for x in range(lo, hi + 1):
        d = x - cx
        h = half_chord(d, r, method)
        if h < 0.0:
            continue
        p, okp, m, okm = arc_pair(cy, h, abs(d), True)
        if okp and n < cap:
            xs[n] = x
            ys[n] = p
            n += 1
        if okm and n < cap:
            xs[n] = x
            ys[n] = m
            n += 1
    return n


@njit(cache=True)
def clipped_band(c, r, size):
    """:func:`arc_band` clipped to the lines ``0..size-1`` of an image."""
    lo, hi = arc_band(c, r)
    if lo < 0:
        lo = 0
    if hi > size - 1:
        hi = size - 1
    return lo, hi


@njit(cache=True, inline="always")
def row_arc_hits(cx, cy, r2, a, b, step, wid, mask, stamp):
    """Hits of the side arcs' lines ``a, a + step, .. <= b`` (thesis 3.6.3.2, 3.7.4: the
    loop of :func:`count_hits_pythagoras`; ``step`` > 1: every step-th line)."""
    n = 0
    for y in range(a, b + 1, step):
        d = y - cy
        t = r2 - d * d
        if t < 0.0:
            continue
        p, okp, m, okm = arc_pair(cx, math.sqrt(t), abs(d), False)
        if okp and p >= 0 and p < wid and mask[y, p] == stamp:
            n += 1
        if okm and m >= 0 and m < wid and mask[y, m] == stamp:
            n += 1
    return n


@njit(cache=True, inline="always")
def col_arc_hits(cx, cy, r2, a, b, step, hgt, mask, stamp):
    """Hits of the top and bottom arcs' columns ``a, a + step, .. <= b`` (thesis 3.6.3.2)."""
    n = 0
    for x in range(a, b + 1, step):
        d = x - cx
        t = r2 - d * d
        if t < 0.0:
            continue
        p, okp, m, okm = arc_pair(cy, math.sqrt(t), abs(d), True)
        if okp and p >= 0 and p < hgt and mask[p, x] == stamp:
            n += 1
        if okm and m >= 0 and m < hgt and mask[m, x] == stamp:
            n += 1
    return n


@njit(cache=True)
def count_hits_pythagoras(cx, cy, r, mask, stamp):
    """:func:`count_circle_hits` for the Pythagoras drawing (thesis 3.6.3.2, eq. 3.6.6)."""
    hgt = mask.shape[0]
    wid = mask.shape[1]
    r2 = r * r
    lo, hi = clipped_band(cy, r, hgt)
    n = row_arc_hits(cx, cy, r2, lo, hi, 1, wid, mask, stamp)
    lo, hi = clipped_band(cx, r, wid)
    return n + col_arc_hits(cx, cy, r2, lo, hi, 1, hgt, mask, stamp)


@njit(cache=True)
def count_hits_trig(cx, cy, r, mask, stamp):
    """:func:`count_circle_hits` for the trigonometric drawing (thesis 3.6.3.1, eqs. 3.6.4/5)."""
    hgt = mask.shape[0]
    wid = mask.shape[1]
    n = 0
    lo, hi = clipped_band(cy, r, hgt)
    for y in range(lo, hi + 1):
        d = y - cy
        if abs(d) > r:
            continue
        p, okp, m, okm = arc_pair(cx, r * math.cos(math.asin(d / r)), abs(d), False)
        if okp and p >= 0 and p < wid and mask[y, p] == stamp:
            n += 1
        if okm and m >= 0 and m < wid and mask[y, m] == stamp:
            n += 1
    lo, hi = clipped_band(cx, r, wid)
    for x in range(lo, hi + 1):
        d = x - cx
        if abs(d) > r:
            continue
        p, okp, m, okm = arc_pair(cy, r * math.cos(math.asin(d / r)), abs(d), True)
        if okp and p >= 0 and p < hgt and mask[p, x] == stamp:
            n += 1
        if okm and m >= 0 and m < hgt and mask[m, x] == stamp:
            n += 1
    return n


@njit(cache=True)
def count_circle_hits(cx, cy, r, method, mask, stamp):
    """Count the pixels of the circle that :func:`draw_circle` draws which lie inside
    ``mask`` (2-D) and hold ``stamp`` there: RANSAC's inlier count (thesis 3.7.4) without
    storing the drawn circle. Same pixels as :func:`draw_circle` (kept in step by a test).
    One loop per method: a trigonometric branch inside the loop, even untaken, slows the
    Pythagoras loop about twofold. Hot callers (the RANSAC trials) branch on ``method``
    themselves and call :func:`count_hits_pythagoras` / :func:`count_hits_trig`: with the
    branch in this callee LLVM compiled the trial loop about 2x slower.
    """
    if method == DRAW_TRIG:
        return count_hits_trig(cx, cy, r, mask, stamp)
    return count_hits_pythagoras(cx, cy, r, mask, stamp)


@njit(cache=True)
def circle_offsets(radius, method, dx, dy):
    """Offsets of the integer-radius circle around the origin (Hough's voting pattern,
    thesis 3.6.3), written into ``dx, dy``; returns their number."""
    return draw_circle(0.0, 0.0, np.float64(radius), method, dx, dy)


def circle_pixels(cx: float, cy: float, r: float, draw: str = "pythagoras") -> np.ndarray:
    """The pixels of a circle as an ``(n, 2)`` int64 array of ``[x, y]`` (for tests and plots).

    Parameters
    ----------
    cx, cy : float
        Centre, ``x`` the column and ``y`` the row.
    r : float
        Radius in pixels (> 0).
    draw : {"pythagoras", "trig"}
        Drawing method (thesis 3.6.3.1, 3.6.3.2).
    """
    if not r > 0:
        raise ParameterError("r", f"must be positive; got {r!r}")
    cap = int(max_circle_pixels(float(r)))
    xs = np.empty(cap, np.int64)
    ys = np.empty(cap, np.int64)
    n = draw_circle(float(cx), float(cy), float(r), draw_code(draw), xs, ys)
    return np.stack([xs[:n], ys[:n]], axis=1)
