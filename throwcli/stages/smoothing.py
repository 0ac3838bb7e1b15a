"""Rauch-Tung-Striebel smoothing of a detected 3-D track and its tracking error (thesis 4.1.5).

Model (per world axis, the three axes independent): state ``[p, v, a]`` (position, velocity,
acceleration), constant acceleration driven by white-noise jerk of spectral density ``q``
(m^2/s^5). Between samples ``dt`` apart::

    F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
    Q = q * [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]

The measurement is the position, ``H = [1, 0, 0]``, with noise variance ``r^2`` (``r`` the
standard deviation in metres). The prior at the first sample is ``[p_first, 0, 0]``
(``p_first``: the first finite measurement) with standard deviations
:data:`throwcli.config.RTS_PRIOR_STD`. A NaN position (a frame where detection failed) is a
missing measurement: the filter predicts through it. The forward pass is the Kalman filter;
the backward pass is the RTS smoother, identical to :func:`filterpy.kalman.rts_smoother`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from throwcli import config
from throwcli.errors import ParameterError


@dataclass(frozen=True)
class SmoothResult:
    """Smoothed track.

    Attributes
    ----------
    positions : ndarray (n, 3)
        Smoothed positions.
    states : ndarray (n, 3, 3)
        ``states[i, axis] = [p, v, a]`` smoothed.
    covariances : ndarray (n, 3, 3, 3)
        ``covariances[i, axis]``: the smoothed 3x3 state covariance of that axis.
    filtered : ndarray (n, 3, 3)
        Forward (filter-only) states, ``filtered[i, axis] = [p, v, a]``.
    filtered_cov : ndarray (n, 3, 3, 3)
        Forward covariances.
    """

    positions: np.ndarray
    states: np.ndarray
    covariances: np.ndarray
    filtered: np.ndarray
    filtered_cov: np.ndarray


@njit(cache=True)
def transition(dt, q):
    """Transition ``F`` and process noise ``Q`` of the constant-acceleration model over ``dt``
    (thesis 2.2.5 / 4.1.5; white-noise jerk of spectral density ``q``, see the module docstring).

    Returns
    -------
    F, Q : ndarray (3, 3)
    """
    F = np.eye(3)
    F[0, 1] = dt
    F[0, 2] = 0.5 * dt * dt
    F[1, 2] = dt
    d2 = dt * dt
    d3 = d2 * dt
    d4 = d3 * dt
    d5 = d4 * dt
    Q = np.empty((3, 3))
    Q[0, 0] = d5 / 20.0
    Q[0, 1] = d4 / 8.0
    Q[0, 2] = d3 / 6.0
    Q[1, 1] = d3 / 3.0
    Q[1, 2] = d2 / 2.0
    Q[2, 2] = dt
    Q[1, 0] = Q[0, 1]
    Q[2, 0] = Q[0, 2]
    Q[2, 1] = Q[1, 2]
    return F, Q * q


@njit(cache=True)
def _kalman_axis(t, z, q, r, p0):
    """Forward Kalman filter, constant-acceleration model, one axis (thesis 2.2.5 / 4.1.5)."""
    n = t.shape[0]
    xs = np.zeros((n, 3))
    Ps = np.zeros((n, 3, 3))
    x = np.zeros(3)
    for i in range(n):
        if np.isfinite(z[i]):
            x[0] = z[i]
            break
    P = np.zeros((3, 3))
    for j in range(3):
        P[j, j] = p0[j] * p0[j]
    r2 = r * r
    for i in range(n):
        if i > 0:
            F, Q = transition(t[i] - t[i - 1], q)
            x = F @ x
            P = F @ P @ F.T + Q
        if np.isfinite(z[i]):
            s = P[0, 0] + r2
            K = P[:, 0] / s
            y = z[i] - x[0]
            x = x + K * y
            # (I - K H) P, written as filterpy does (plain form, not Joseph)
            KH = np.zeros((3, 3))
            KH[:, 0] = K
            P = (np.eye(3) - KH) @ P
        xs[i] = x
        Ps[i] = P
    return xs, Ps


@njit(cache=True)
def _rts_axis(t, xs, Ps, q):
    """RTS backward pass (thesis 4.1.5, [37])."""
    n = t.shape[0]
    xs_s = xs.copy()
    Ps_s = Ps.copy()
    for i in range(n - 2, -1, -1):
        F, Q = transition(t[i + 1] - t[i], q)
        Pp = F @ Ps[i] @ F.T + Q
        C = Ps[i] @ F.T @ np.linalg.inv(Pp)
        xs_s[i] = xs[i] + C @ (xs_s[i + 1] - F @ xs[i])
        Ps_s[i] = Ps[i] + C @ (Ps_s[i + 1] - Pp) @ C.T
    return xs_s, Ps_s


def _check(t, positions):
    t = np.ascontiguousarray(t, dtype=np.float64)
    p = np.ascontiguousarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or t.shape != (p.shape[0],):
        raise ParameterError("positions", f"must have shape (n, 3) with t (n,); got t {t.shape} and positions {p.shape}")
    if t.shape[0] and not np.all(np.diff(t) > 0):
        raise ParameterError("t", "must be strictly increasing")
    if not np.all(np.isfinite(t)):
        raise ParameterError("t", "must be finite")
    return t, p


def rts_smooth(t, positions, q: float = config.RTS_Q, r: float = config.RTS_R_M, prior_std=config.RTS_PRIOR_STD) -> SmoothResult:
    """Smooth a 3-D track with a constant-acceleration Kalman filter and an RTS pass.

    Parameters
    ----------
    t : array_like (n,)
        Sample times in seconds, strictly increasing (need not be uniform).
    positions : array_like (n, 3)
        Measured positions (m); rows with any NaN are missing measurements.
    q : float
        White-noise jerk spectral density, m^2/s^5 (default :data:`config.RTS_Q`).
    r : float
        Measurement noise standard deviation per axis, m (default :data:`config.RTS_R_M`).
    prior_std : tuple of 3 floats
        Prior standard deviations of position, velocity, acceleration at the first sample.

    Returns
    -------
    SmoothResult
    """
    t, p = _check(t, positions)
    n = t.shape[0]
    p = p.copy()
    p[~np.all(np.isfinite(p), axis=1)] = np.nan
    p0 = np.asarray(prior_std, dtype=np.float64)
    states = np.zeros((n, 3, 3))
    covs = np.zeros((n, 3, 3, 3))
    filt = np.zeros((n, 3, 3))
    fcov = np.zeros((n, 3, 3, 3))
    if n == 0:
        return SmoothResult(np.zeros((0, 3)), states, covs, filt, fcov)
    if not np.isfinite(p).any():
        raise ParameterError("positions", "has no finite position to smooth")
    for a in range(3):
        xs, Ps = _kalman_axis(t, np.ascontiguousarray(p[:, a]), float(q), float(r), p0)
        xs_s, Ps_s = _rts_axis(t, xs, Ps, float(q))
        filt[:, a], fcov[:, a] = xs, Ps
        states[:, a], covs[:, a] = xs_s, Ps_s
    return SmoothResult(states[:, :, 0].copy(), states, covs, filt, fcov)


def tracking_residuals(t, positions, q: float = config.RTS_Q, r: float = config.RTS_R_M) -> np.ndarray:
    """Detected minus smoothed positions (n, 3); NaN rows where no position was detected."""
    t, p = _check(t, positions)
    s = rts_smooth(t, p, q, r).positions
    res = p - s
    res[~np.all(np.isfinite(p), axis=1)] = np.nan
    return res


def tracking_error(t, positions, q: float = config.RTS_Q, r: float = config.RTS_R_M) -> float:
    """Average tracking error (thesis Table 4): the spread of detections about the smoothed path.

    Defined as ``sqrt(mean_i ||p_i - s_i||^2)`` over the frames with a detected position
    ``p_i`` (``s_i``: the RTS-smoothed position): the 3-D RMS residual, which equals
    ``sqrt(sd_x^2 + sd_y^2 + sd_z^2)`` for zero-mean residuals. Metres. NaN when fewer than
    three positions were detected.
    """
    res = tracking_residuals(t, positions, q, r)
    ok = np.all(np.isfinite(res), axis=1)
    if ok.sum() < 3:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(res[ok] ** 2, axis=1))))


def kalman_extrapolate(t_obs, p_obs, t_future, q: float = config.RTS_Q, r: float = config.RTS_R_M) -> np.ndarray:
    """Kalman-filter prediction (thesis 2.2.5): filter the observations, then run the
    constant-acceleration model forward to each of ``t_future`` (>= the last observation)."""
    t, p = _check(t_obs, p_obs)
    res = rts_smooth(t, p, q, r)
    last = res.filtered[-1]  # (axis, [p, v, a])
    dt = np.asarray(t_future, dtype=np.float64) - t[-1]
    return last[None, :, 0] + last[None, :, 1] * dt[:, None] + 0.5 * last[None, :, 2] * dt[:, None] ** 2
