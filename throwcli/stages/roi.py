"""Track gating (beyond the thesis): keep only the edge points that can belong to the ball.

Once a few 3D positions are known, the pipeline predicts where the ball's centre will be in
each subimage and how large it will look. An edge point of the ball must then lie in the
annulus ``rmin - g <= |p - c_pred| <= rmax + g`` around the predicted centre, where ``g``
is the centre's uncertainty. Dropping every other point before the circle search removes
most clutter edges without background subtraction, for Hough and RANSAC alike; the thesis
relied on background subtraction alone for this.

:func:`annulus_filter` is also run by the fused Canny pass of :mod:`throwcli.stages.canny`
(inside its parallel region), which limits its hysteresis to :func:`annulus_box` in
automatic-threshold mode, and :func:`check_gates` validates the gates for both.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from throwcli.camera import project_point
from throwcli.errors import ParameterError


@njit(cache=True, nogil=True)
def annulus_filter(points, n, edges, cx, cy, rin, rout):
    """Compact ``points[:n]`` to those in the annulus (raster order kept); clear the rest."""
    rin2 = rin * rin if rin > 0.0 else 0.0
    rout2 = rout * rout
    k = 0
    for i in range(n):
        x = points[i, 0]
        y = points[i, 1]
        dx = x - cx
        dy = y - cy
        d2 = dx * dx + dy * dy
        if d2 >= rin2 and d2 <= rout2:
            points[k, 0] = x
            points[k, 1] = y
            k += 1
        else:
            edges[y, x] = 0
    return k


@njit(cache=True, nogil=True)
def annulus_box(gate, h, w):
    """The pixel box ``r0, r1, c0, c1`` (rows ``[r0, r1)``, columns ``[c0, c1)`` of an
    ``h x w`` image, possibly empty) outside which :func:`annulus_filter` with ``gate``
    (``cx, cy, r_in, r_out``) keeps no point; -1s when it may keep points anywhere
    (``r_out`` not positive, or a term not finite: then the filter keeps all or none
    whatever the pixel), and also for gates far larger than the image (no box to gain,
    and integer bounds that would overflow). One pixel of margin on each side covers the
    rounding of the filter's squared distances."""
    cx = gate[0]
    cy = gate[1]
    ro = gate[3]
    span = 2.0 * (h + w)
    if not (ro > 0.0 and ro < span and abs(cx) < span and abs(cy) < span):
        return -1, -1, -1, -1  # NaN fails every comparison
    r0 = min(max(np.int64(np.floor(cy - ro)) - 1, 0), h)
    r1 = min(max(np.int64(np.ceil(cy + ro)) + 2, 0), h)
    c0 = min(max(np.int64(np.floor(cx - ro)) - 1, 0), w)
    c1 = min(max(np.int64(np.ceil(cx + ro)) + 2, 0), w)
    return r0, max(r1, r0), c0, max(c1, c0)


@njit(cache=True, nogil=True)
def _annulus_pair(points, n_points, edges, gates):
    for i in range(points.shape[0]):
        if gates[i, 3] > 0.0:
            n_points[i] = annulus_filter(points[i], n_points[i], edges[i], gates[i, 0], gates[i, 1], gates[i, 2], gates[i, 3])


@njit(cache=True)
def track_predict(hf, hX, n, frame, npoints, max_gap, out):
    """Where the ball should be at ``frame``: a least-squares line through the track's last
    good positions (beyond the thesis; gravity bends the path by < 1 mm over a frame, while a
    quadratic through few far, noisy-depth points extrapolates noise by centimetres).

    ``hf[:n]`` (int64) are the track's frames, ``hX[:n]`` (float64, (., 3)) its positions, in
    the order they were added (possibly backwards in time: gaps are distances). Of the last
    ``npoints``, those within ``2 * npoints`` frames of the newest are used. Writes the
    prediction into ``out[0:3]`` and returns ``(gap, used)``: the frames since the newest
    position and the positions used; ``used = 0`` (nothing written) without a prediction
    (no position, the newest farther than ``max_gap`` frames, or fewer than two usable).
    """
    if n == 0:
        return 0, 0
    s = max(0, n - npoints)
    last = hf[n - 1]
    if abs(frame - last) > max_gap:
        return 0, 0
    cnt = 0
    fs = 0.0
    for i in range(s, n):
        if abs(last - hf[i]) < 2 * npoints:
            cnt += 1
            fs += np.float64(hf[i])
    if cnt < 2:
        return 0, 0
    tm = fs / cnt
    xm = np.zeros(3)
    for i in range(s, n):
        if abs(last - hf[i]) < 2 * npoints:
            for j in range(3):
                xm[j] += hX[i, j]
    for j in range(3):
        xm[j] /= cnt
    den = 0.0
    num = np.zeros(3)
    for i in range(s, n):
        if abs(last - hf[i]) < 2 * npoints:
            dt = np.float64(hf[i]) - tm
            den += dt * dt
            for j in range(3):
                num[j] += dt * (hX[i, j] - xm[j])
    for j in range(3):
        out[j] = xm[j] + num[j] / den * (frame - tm)
    return abs(frame - last), cnt


@njit(cache=True)
def views_kernel(X0, X1, X2, K1, d1, t1, K2, d2, t2, R, T, ball_radius, unc, gap, centre_px, centre_frac,
                 gap_px, out):
    """The ball's expected view in the left and right image from its position ``X`` (left
    camera frame): ``out[c] = u, v, r, g`` (distorted full-frame centre, radius ``f R / Z``,
    centre uncertainty px). ``g = unc`` when ``unc >= 0``, else
    ``centre_px + centre_frac * r + gap_px * (gap - 1)``. Returns False (``out`` partly
    written) when the ball is not in front of a camera."""
    for c in range(2):
        if c == 0:
            a, b, z = X0, X1, X2
            K, d, tl = K1, d1, t1
        else:
            a = R[0, 0] * X0 + R[0, 1] * X1 + R[0, 2] * X2 + T[0]
            b = R[1, 0] * X0 + R[1, 1] * X1 + R[1, 2] * X2 + T[1]
            z = R[2, 0] * X0 + R[2, 1] * X1 + R[2, 2] * X2 + T[2]
            K, d, tl = K2, d2, t2
        if z <= ball_radius:
            return False
        u, v = project_point(a, b, z, K, d, tl)
        r = 0.5 * (K[0, 0] + K[1, 1]) * ball_radius / z
        out[c, 0] = u
        out[c, 1] = v
        out[c, 2] = r
        out[c, 3] = unc if unc >= 0.0 else centre_px + centre_frac * r + gap_px * (gap - 1)
    return True


def check_gates(gates, m: int) -> np.ndarray:
    """Validate ``m`` annulus gates: a C-contiguous ``(m, 4)`` float64 copy (or view).

    Raises
    ------
    ParameterError
        ``gates`` does not have shape ``(m, 4)``.
    """
    g = np.ascontiguousarray(gates, dtype=np.float64)
    if g.shape != (m, 4):
        raise ParameterError("gates", f"must have shape ({m}, 4); got {g.shape}")
    return g


def annulus_gate_pair(points: np.ndarray, n_points: np.ndarray, edges: np.ndarray, gates: np.ndarray) -> None:
    """Drop edge points outside each image's annulus, in place.

    Parameters
    ----------
    points : (m, N, 2) int32, n_points : (m,) int64, edges : (m, h, w) uint8
        Canny's outputs (modified in place).
    gates : (m, 4) float64
        ``cx, cy, r_in, r_out`` per image in subimage pixels; ``r_out <= 0`` keeps all.
    """
    _annulus_pair(points, n_points, edges, check_gates(gates, points.shape[0]))
