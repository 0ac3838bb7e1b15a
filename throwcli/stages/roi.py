"""Track gating (beyond the thesis): keep only the edge points that can belong to the ball.

Once a few 3D positions are known, the pipeline predicts where the ball's centre will be in
each subimage and how large it will look. An edge point of the ball must then lie in the
annulus ``rmin - g <= |p - c_pred| <= rmax + g`` around the predicted centre, where ``g``
is the centre's uncertainty. Dropping every other point before the circle search removes
most clutter edges without background subtraction, for Hough and RANSAC alike; the thesis
relied on background subtraction alone for this.

:func:`annulus_filter` is also run by the fused Canny pass of :mod:`throwcli.stages.canny`
(inside its parallel region), and :func:`check_gates` validates the gates for both.
"""

from __future__ import annotations

import numpy as np
from numba import njit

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
def _annulus_pair(points, n_points, edges, gates):
    for i in range(points.shape[0]):
        if gates[i, 3] > 0.0:
            n_points[i] = annulus_filter(points[i], n_points[i], edges[i], gates[i, 0], gates[i, 1], gates[i, 2], gates[i, 3])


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
