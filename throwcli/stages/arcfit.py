"""Circle centre with a known radius (beyond the thesis): the stereo refit of a partly hidden rim.

A ball whose rim has no contrast over part of its circumference (camouflage against the
background, a highlight, the crop's border) leaves an arc, and a free circle fit to an arc
plus the texture inside it (thesis 3.7's RANSAC, then :mod:`throwcli.stages.fit`) comes out
too small and shifted towards the visible side: a few px, which triangulation turns into
centimetres along the viewing ray while the stereo residual stays small. The other camera,
and the ball's known size, say how large the circle must be: ``f R / Z`` at the triangulated
depth. With the radius fixed, the centre is a 2-parameter fit that an arc of a quarter of
the circumference already determines.

The fit minimises ``sum w_i (|p_i - c| - r)^2`` over the edge pixels ``p_i`` of the map by
Gauss-Newton, with Tukey's biweight ``w = (1 - (e / b)^2)^2`` on a band ``b`` that starts
wide enough to hold the rim when the initial circle is off by a few px and narrows each
iteration (iteratively reweighted least squares with a shrinking scale), so clutter beside
the rim loses its weight as the centre converges. It reports how well the arc constrains the
centre (the smaller eigenvalue of the normal matrix per unit weight: 0.5 for a full circle,
near 0 for a short arc, whose centre slides along it).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from throwcli.errors import ParameterError

#: out[...] of :func:`arc_centre_kernel`: x, y, weight sum, points in the final band, conditioning
ARC_OUT = 5


@njit(cache=True, nogil=True)
def arc_centre_kernel(edges, cx, cy, r, band0, band_min, iters, out):
    """Centre of the circle of radius ``r`` that best fits the edge pixels near ``(cx, cy)``.

    Section: beyond the thesis (a fixed-radius refinement of 3.7.4's circle). Scalar loops
    over the bounding box of the widest band; no allocation.

    Returns True when the fit converged on a well-conditioned set (``out`` filled:
    :data:`ARC_OUT`), False otherwise (``out`` holds the last iterate).
    """
    h, w = edges.shape
    x = cx
    y = cy
    band = band0
    reach = r + band0 + 1.0
    x_lo = max(0, int(math.floor(cx - reach)))
    x_hi = min(w - 1, int(math.ceil(cx + reach)))
    y_lo = max(0, int(math.floor(cy - reach)))
    y_hi = min(h - 1, int(math.ceil(cy + reach)))
    ok = False
    sw = 0.0
    n = 0
    cond = 0.0
    for it in range(iters):
        a11 = 0.0
        a12 = 0.0
        a22 = 0.0
        b1 = 0.0
        b2 = 0.0
        sw = 0.0
        n = 0
        for yy in range(y_lo, y_hi + 1):
            dy = yy - y
            for xx in range(x_lo, x_hi + 1):
                if edges[yy, xx] == 0:
                    continue
                dx = xx - x
                d = math.sqrt(dx * dx + dy * dy)
                if d < 1e-9:
                    continue
                e = d - r
                if abs(e) >= band:
                    continue
                t = e / band
                wt = (1.0 - t * t) * (1.0 - t * t)
                nx = dx / d
                ny = dy / d
                a11 += wt * nx * nx
                a12 += wt * nx * ny
                a22 += wt * ny * ny
                b1 += wt * e * nx
                b2 += wt * e * ny
                sw += wt
                n += 1
        det = a11 * a22 - a12 * a12
        if n < 3 or not (det > 1e-12 * (a11 + a22) * (a11 + a22)):
            ok = False
            break
        # Gauss-Newton on e_i(c) = |p_i - c| - r: de/dc = -n_i, so (sum w n n^T) dc = sum w e n
        ddx = (a22 * b1 - a12 * b2) / det
        ddy = (a11 * b2 - a12 * b1) / det
        x += ddx
        y += ddy
        tr = a11 + a22
        cond = (0.5 * tr - math.sqrt(max(0.0, 0.25 * (a11 - a22) * (a11 - a22) + a12 * a12))) / sw
        ok = True
        if band <= band_min and ddx * ddx + ddy * ddy < 1e-6:
            break
        band = max(band_min, 0.6 * band)
    out[0] = x
    out[1] = y
    out[2] = sw
    out[3] = n
    out[4] = cond
    return ok and band <= band_min


def arc_centre(edges, cx: float, cy: float, r: float, band0: float = 4.0, band_min: float = 1.5,
               iters: int = 12) -> tuple[float, float, float] | None:
    """Centre of a circle of known radius fitted to an edge map's pixels near ``(cx, cy)``.

    Parameters
    ----------
    edges : (h, w) uint8
        Edge map (non-zero: edge pixel), subimage px; pixel ``(x, y)`` is at column x, row y.
    cx, cy : float
        Initial centre, px.
    r : float
        The radius, px (> 0), held fixed.
    band0 : float
        Initial half-width (px) of the band ``| |p - c| - r |`` that holds points; it must
        hold the rim from the initial centre (a few px beyond the initial centre's error).
    band_min : float
        Final half-width (px), reached by shrinking ``band0`` by 0.6 per iteration.
    iters : int
        Most Gauss-Newton iterations.

    Returns
    -------
    (x, y, conditioning) or None
        The centre and how well the points constrain it (0.5 for a full circle's worth of
        points, smaller for a short arc); None when too few points lie in the band or the
        iterations did not settle on ``band_min``.

    Raises
    ------
    ParameterError
        ``edges`` not 2-D uint8; ``r``, ``band0``, ``band_min`` not finite and positive or
        ``band_min > band0``; ``iters`` < 1.
    """
    e = np.asarray(edges)
    if e.ndim != 2 or e.dtype != np.uint8:
        raise ParameterError("edges", f"must be a 2-D uint8 array; got {e.ndim}-D {e.dtype}")
    for name, v in (("r", r), ("band0", band0), ("band_min", band_min)):
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(name, f"must be a finite number > 0; got {v!r}")
    if band_min > band0:
        raise ParameterError("band_min", f"must not exceed band0 ({band0:g}); got {band_min:g}")
    if int(iters) < 1:
        raise ParameterError("iters", f"must be >= 1; got {iters!r}")
    out = np.empty(ARC_OUT)
    if not arc_centre_kernel(e, float(cx), float(cy), float(r), float(band0), float(band_min), int(iters), out):
        return None
    return float(out[0]), float(out[1]), float(out[4])
