"""Least-squares circle refinement: sub-pixel centre and radius from the edge points.

Beyond the thesis: Hough (3.6) gives an integer centre and radius, RANSAC (3.7) the circle
through three edge pixels. Both are refined on the edge points near the detected circle
(``| |p - c| - r | <= band``): first the algebraic fit of Kasa (1976), which minimises
``sum (|p - c|^2 - r^2)^2`` and is linear in ``(-2cx, -2cy, cx^2 + cy^2 - r^2)``, then a few
Gauss-Newton steps on the geometric residual ``|p - c| - r``, which removes Kasa's small
bias towards smaller circles on short or noisy arcs. Coordinates are taken relative to the
initial centre so the 3x3 normal equations stay well conditioned at any image position.
Selecting the points again around the refined circle and refitting (``passes``) lets points
just outside the first band join once the circle has moved.

Scalar loops over the point list, 3x3 solves by Cramer's rule: no allocation, CUDA-compilable.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from throwcli import config
from throwcli.errors import ParameterError


@njit(cache=True)
def solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """Solve the symmetric 3x3 system ``A x = b`` by Cramer's rule; ``ok`` False if singular."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    scale = abs(a00) + abs(a11) + abs(a22)
    if not (abs(det) > 1e-12 * scale * scale * scale) or scale == 0.0:
        return 0.0, 0.0, 0.0, False
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    x0 = (c00 * b0 + c01 * b1 + c02 * b2) / det
    x1 = (c01 * b0 + c11 * b1 + c12 * b2) / det
    x2 = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return x0, x1, x2, True


@njit(cache=True)
def _near(px, py, sx, sy, sr, band):
    """Whether point ``p`` lies within ``band`` of the selection circle ``(sx, sy, sr)``."""
    dx = px - sx
    dy = py - sy
    return abs(math.sqrt(dx * dx + dy * dy) - sr) <= band


@njit(cache=True)
def kasa_fit(points, n, sx, sy, sr, band):
    """Kasa's algebraic circle fit to the points within ``band`` of circle ``(sx, sy, sr)``.

    Returns ``cx, cy, r, m, ok`` with ``m`` the number of points used.
    """
    suu = 0.0
    suv = 0.0
    svv = 0.0
    su = 0.0
    sv = 0.0
    suz = 0.0
    svz = 0.0
    sz = 0.0
    m = 0
    for i in range(n):
        px = np.float64(points[i, 0])
        py = np.float64(points[i, 1])
        if not _near(px, py, sx, sy, sr, band):
            continue
        u = px - sx
        v = py - sy
        z = u * u + v * v
        suu += u * u
        suv += u * v
        svv += v * v
        su += u
        sv += v
        suz += u * z
        svz += v * z
        sz += z
        m += 1
    if m < 3:
        return sx, sy, sr, m, False
    # u^2 + v^2 + D u + E v + F = 0 in the least-squares sense
    d, e, f, ok = solve3(suu, suv, su, svv, sv, np.float64(m), -suz, -svz, -sz)
    if not ok:
        return sx, sy, sr, m, False
    a = -0.5 * d
    b = -0.5 * e
    rr = a * a + b * b - f
    if not rr > 0.0:
        return sx, sy, sr, m, False
    return sx + a, sy + b, math.sqrt(rr), m, True


@njit(cache=True)
def gauss_newton_fit(points, n, sx, sy, sr, band, cx, cy, r, iters):
    """Gauss-Newton on the geometric residuals ``|p - c| - r`` of the points within
    ``band`` of the selection circle ``(sx, sy, sr)``, starting from ``(cx, cy, r)``.

    Returns ``cx, cy, r, ok``.
    """
    a = cx - sx
    b = cy - sy
    rho = r
    for _ in range(iters):
        j00 = 0.0
        j01 = 0.0
        j02 = 0.0
        j11 = 0.0
        j12 = 0.0
        j22 = 0.0
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        m = 0
        for i in range(n):
            px = np.float64(points[i, 0])
            py = np.float64(points[i, 1])
            if not _near(px, py, sx, sy, sr, band):
                continue
            du = px - sx - a
            dv = py - sy - b
            d = math.sqrt(du * du + dv * dv)
            if d < 1e-12:
                continue
            ju = -du / d
            jv = -dv / d
            res = d - rho
            # J = (ju, jv, -1)
            j00 += ju * ju
            j01 += ju * jv
            j02 -= ju
            j11 += jv * jv
            j12 -= jv
            j22 += 1.0
            g0 += ju * res
            g1 += jv * res
            g2 -= res
            m += 1
        if m < 3:
            return cx, cy, r, False
        da, db, dr, ok = solve3(j00, j01, j02, j11, j12, j22, -g0, -g1, -g2)
        if not ok:
            return cx, cy, r, False
        a += da
        b += db
        rho += dr
        if abs(da) + abs(db) + abs(dr) < 1e-10:
            break
    if not (rho > 0.0 and math.isfinite(a) and math.isfinite(b) and math.isfinite(rho)):
        return cx, cy, r, False
    return sx + a, sy + b, rho, True


@njit(cache=True)
def refine_circle(points, n, cx, cy, r, band, passes, iters, max_shift):
    """Refine a detected circle on its nearby edge points (beyond thesis 3.6/3.7).

    Each pass selects the points within ``band`` px of the current circle, fits Kasa then
    ``iters`` Gauss-Newton steps. A fit that moves the centre or the radius by more than
    ``max_shift`` px from the detection, or fails, is rejected and the detection kept.

    Returns ``cx, cy, r, ok`` (``ok`` False: the unrefined circle is returned).
    """
    x0 = cx
    y0 = cy
    r0 = r
    refined = False
    for _ in range(passes):
        kx, ky, kr, m, ok = kasa_fit(points, n, cx, cy, r, band)
        if not ok:
            break
        gx, gy, gr, ok = gauss_newton_fit(points, n, cx, cy, r, band, kx, ky, kr, iters)
        if not ok:
            # the algebraic fit alone is still a least-squares estimate
            gx, gy, gr = kx, ky, kr
        if abs(gx - x0) > max_shift or abs(gy - y0) > max_shift or abs(gr - r0) > max_shift:
            break
        cx, cy, r = gx, gy, gr
        refined = True
    if not refined:
        return x0, y0, r0, False
    return cx, cy, r, True


def fit_circle(points: np.ndarray, iters: int = config.RANSAC_REFINE_ITERS) -> tuple[float, float, float]:
    """Least-squares circle through all ``points`` (Kasa, then Gauss-Newton).

    Parameters
    ----------
    points : (n, 2) array_like
        ``[x, y]`` per point, n >= 3, not all collinear.
    iters : int
        Gauss-Newton iterations after the algebraic fit.

    Returns
    -------
    (x, y, r) : tuple of float
        Centre and radius.

    Raises
    ------
    ParameterError
        ``points``: fewer than three or a degenerate (collinear) set.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
        raise ParameterError("points", "must be an (n, 2) array with n >= 3")
    n = pts.shape[0]
    sx, sy = pts.mean(axis=0)
    inf = np.inf
    kx, ky, kr, _, ok = kasa_fit(pts, n, sx, sy, 0.0, inf)
    if not ok:
        raise ParameterError("points", "are collinear or degenerate")
    gx, gy, gr, ok = gauss_newton_fit(pts, n, sx, sy, 0.0, inf, kx, ky, kr, int(iters))
    if not ok:
        return float(kx), float(ky), float(kr)
    return float(gx), float(gy), float(gr)
