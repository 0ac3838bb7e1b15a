"""Track gating (beyond the thesis): keep only the edge points that can belong to the ball.

Once a few 3D positions are known, the pipeline predicts where the ball's centre will be in
each subimage and how large it will look. An edge point of the ball must then lie in the
annulus ``rmin - g <= |p - c_pred| <= rmax + g`` around the predicted centre, where ``g``
is the centre's uncertainty. Dropping every other point before the circle search removes
most clutter edges without background subtraction, for Hough and RANSAC alike; the thesis
relied on background subtraction alone for this.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _annulus_filter(points, n, edges, cx, cy, rin, rout):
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
def _annulus_pair(points, n_points, edges, gates):
    for i in range(points.shape[0]):
        if gates[i, 3] > 0.0:
            n_points[i] = _annulus_filter(points[i], n_points[i], edges[i], gates[i, 0], gates[i, 1], gates[i, 2], gates[i, 3])


def annulus_gate_pair(points: np.ndarray, n_points: np.ndarray, edges: np.ndarray, gates: np.ndarray) -> None:
    """Drop edge points outside each image's annulus, in place.

    Parameters
    ----------
    points : (m, N, 2) int32, n_points : (m,) int64, edges : (m, h, w) uint8
        Canny's outputs (modified in place).
    gates : (m, 4) float64
        ``cx, cy, r_in, r_out`` per image in subimage pixels; ``r_out <= 0`` keeps all.
    """
    g = np.ascontiguousarray(gates, dtype=np.float64)
    if g.shape != (points.shape[0], 4):
        raise ValueError(f"gates must be ({points.shape[0]}, 4), got {g.shape}")
    _annulus_pair(points, n_points, edges, g)
