"""A path against the catch zone (thesis eq. 2.2.1): where it enters the sphere, and where
it is at a given time.

Catching: ``t_estimate + t_move <= t_flight`` with ``t_flight`` the time the path first enters
the catch zone (a sphere, :data:`config.CATCH_ZONE_CENTRE`, :data:`config.CATCH_ZONE_RADIUS`),
found on the polyline through the path's samples. A path that starts inside the zone has no
entry ahead.
"""

from __future__ import annotations

import numpy as np

from throwcli.predict.types import Intercept


def catch_zone_entry(t, positions, centre, radius) -> Intercept | None:
    """First entry of the polyline ``positions`` (times ``t``) into the sphere (centre, radius).

    Parameters
    ----------
    t : array_like (n,)
        Sample times, ascending.
    positions : array_like (n, 3)
    centre : array_like (3,)
    radius : float

    Returns
    -------
    Intercept or None
        Linear interpolation between samples; None when the polyline starts inside the sphere
        or never enters it.
    """
    p = np.asarray(positions, dtype=np.float64)
    tt = np.asarray(t, dtype=np.float64)
    c = np.asarray(centre, dtype=np.float64)
    r2 = float(radius) ** 2
    if len(p) == 0 or np.sum((p[0] - c) ** 2) <= r2:
        return None
    a = p[:-1] - c
    d = p[1:] - p[:-1]
    A = np.sum(d * d, axis=1)
    B = 2.0 * np.sum(a * d, axis=1)
    C = np.sum(a * a, axis=1) - r2
    disc = B * B - 4.0 * A * C
    with np.errstate(invalid="ignore", divide="ignore"):
        u = (-B - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * A)
    hit = (disc >= 0) & (A > 0) & (u >= 0) & (u <= 1)
    idx = np.flatnonzero(hit)
    if len(idx) == 0:
        return None
    i = int(idx[0])
    ui = float(u[i])
    return Intercept(float(tt[i] + ui * (tt[i + 1] - tt[i])), p[i] + ui * d[i])


def interpolate_path(t_path, p_path, t_query) -> np.ndarray:
    """Linear interpolation of a path at given times.

    Parameters
    ----------
    t_path : ndarray (n,)
        Sample times, ascending.
    p_path : ndarray (n, 3)
    t_query : float or array_like (q,)

    Returns
    -------
    ndarray (q, 3)
        NaN outside the path's span.
    """
    out = np.full((len(np.atleast_1d(t_query)), 3), np.nan)
    tq = np.atleast_1d(np.asarray(t_query, dtype=np.float64))
    if len(t_path) == 0:
        return out
    inside = (tq >= t_path[0] - 1e-12) & (tq <= t_path[-1] + 1e-12)
    for c in range(3):
        out[inside, c] = np.interp(tq[inside], t_path, p_path[:, c])
    return out


def catch_plane(t, p, min_speed: float = 0.5):
    """The catch plane of a recorded path's end: ``(arrival time, unit normal)`` of the vertical
    plane through the last sample across the ball's horizontal velocity there (over the last
    three sample intervals); ``(None, None)`` when it moves slower than ``min_speed`` (m/s)
    horizontally or has fewer than 4 samples."""
    if len(t) < 4:
        return None, None
    v = (p[-1] - p[-4]) / (t[-1] - t[-4])
    vh = np.array([v[0], v[1], 0.0])
    s = float(np.linalg.norm(vh))
    if s < min_speed:
        return None, None
    return float(t[-1]), vh / s


def plane_crossing(tq, pos, point, normal):
    """First crossing of the plane (``point``, unit ``normal``) by the path ``pos`` at times
    ``tq`` (non-finite rows never cross): ``(time, position, index of the first row on or past
    the plane)``, linear between rows, or None when it never reaches the plane."""
    ok = np.all(np.isfinite(pos), axis=1)
    d = (pos - point) @ normal
    d[~ok] = -np.inf
    j = np.flatnonzero(d >= 0)
    if len(j) == 0:
        return None
    j = int(j[0])
    if j == 0:
        return float(tq[0]), pos[0], 0
    u = -d[j - 1] / (d[j] - d[j - 1])
    return float(tq[j - 1] + u * (tq[j] - tq[j - 1])), pos[j - 1] + u * (pos[j] - pos[j - 1]), j
