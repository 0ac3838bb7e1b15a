"""The camera offset from one continuous-time 3D path fitted to both cameras' 2D tracks
(beyond the thesis; :mod:`throwcli.detect.sync` is the interpolation estimate it starts from).

Model
-----
The ball's path in the left camera's frame is a cubic B-spline ``X(t) = B(t) C`` on the left
camera's clock (``C``: ``m x 3`` coefficients; one knot interval per
``SYNC_FIT_KNOT_FRAMES`` frames, interior knots at quantiles of the observation times so
that every interval holds data even across a dropout). The left camera sees it at its own
mid-exposure times ``tL[k]``, the right camera at ``tR[j] + d`` (its stamps moved by the
offset ``d``):

    r_L,k = project_L(X(tL[k])) - uvL[k]
    r_R,j = project_R(R X(tR[j] + d) + T) - uvR[j]

``C`` and ``d`` minimise the Huber loss of all these pixel residuals (each camera's own
measurements: a frame need not be seen by both cameras). Where the ball crosses the
epipolar lines, a wrong ``d`` puts the right residuals off the path that the left camera
and the right camera's other frames agree on; the path itself is smooth enough (a ballistic
flight with drag and spin differs from such a spline by well under 0.01 px over 8 frames)
that it cannot follow a shift of one camera alone.

The offset's standard deviation is the Gauss-Newton one at the solution:
``s^2 [(J^T W J)^-1]_dd``, ``W`` the Huber weights, ``s^2`` the weighted residual variance
over ``n - p`` degrees of freedom. For white centre noise this is the Cramér-Rao bound of
the model; :attr:`OffsetFit.sigma_per_px_s` is it per pixel of noise, so the bound for a
given noise (e.g. the detector's, measured against truth) is that times the noise.

When the fit is not used
------------------------
Fewer than ``SYNC_MIN_FRAMES`` centres in a camera, a non-converged solve, an offset at the
bound of the search, a non-finite projection (the path behind a camera) or an offset more
than ``SYNC_FIT_MAX_SHIFT_SIGMAS`` of the starting estimate's sigmas from it (a path model
that does not hold: a bounce, a touch): :func:`fit_offset` returns None and the caller keeps
the interpolation estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from throwcli import config
from throwcli.camera import StereoCalibration


@dataclass
class OffsetFit:
    """The joint fit's offset of the right camera's clock and its uncertainty."""

    offset_s: float
    #: one standard deviation, s (Gauss-Newton, Huber-weighted)
    sigma_s: float
    #: the standard deviation per pixel of white centre noise, s/px (the model's bound)
    sigma_per_px_s: float
    #: centres in the fit, left and right
    left: int
    right: int
    #: knot intervals of the path
    intervals: int
    #: RMS of the Huber-weighted residuals, px
    rms_px: float
    #: solver iterations (function evaluations)
    evaluations: int


def _knots(times: np.ndarray, lo: float, hi: float, intervals: int, k: int = 3) -> np.ndarray:
    # interior knots at quantiles of the observation times: no interval without data
    inner = np.quantile(times, np.linspace(0.0, 1.0, intervals + 1)[1:-1]) if intervals > 1 else np.zeros(0)
    return np.concatenate([[lo] * (k + 1), inner, [hi] * (k + 1)])


def _design(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    from scipy.interpolate import BSpline

    lo, hi = knots[0], knots[-1]
    return BSpline.design_matrix(np.clip(t, lo, hi), knots, 3).toarray()


def _project_jac(cam, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projections (n, 2) of camera-frame points and their derivatives (n, 2, 3)."""
    uv = cam.project(X)
    J = np.empty((len(X), 2, 3))
    h = 1e-6 * np.maximum(np.abs(X[:, 2]), 1e-3)
    for a in range(3):
        step = np.zeros_like(X)
        step[:, a] = h
        J[:, :, a] = (cam.project(X + step) - cam.project(X - step)) / (2 * h)[:, None]
    return uv, J


def fit_offset(
    calib: StereoCalibration,
    t_left: np.ndarray, uv_left: np.ndarray,
    t_right: np.ndarray, uv_right: np.ndarray,
    X_start: tuple[np.ndarray, np.ndarray],
    offset_start_s: float, sigma_start_s: float, period_s: float,
    search_s: float | None = None, huber_px: float | None = None,
) -> OffsetFit | None:
    """Fit one 3D path to both cameras' centres with the right camera's clock offset.

    Parameters
    ----------
    calib : StereoCalibration
    t_left, uv_left : ndarray (nl,), (nl, 2)
        The left camera's measured centres (distorted full-frame px) and their mid-exposure
        times (s, left clock); centres off the track already left out.
    t_right, uv_right : ndarray (nr,), (nr, 2)
        The same for the right camera, on its own clock.
    X_start : (ndarray (n,), ndarray (n, 3))
        Times (left clock) and left-frame positions to start the path from (the
        interpolation path's triangulation).
    offset_start_s, sigma_start_s : float
        The starting offset and its standard deviation (:func:`throwcli.detect.sync.estimate_offset`).
    period_s : float
        The frame period, s.
    search_s : float, optional
        The offset is bounded to ``±search_s`` (default ``SYNC_SEARCH_PERIODS`` periods).
    huber_px : float, optional
        The Huber scale per pixel coordinate (default ``SYNC_HUBER_K`` robust spreads of the
        starting residuals, at least ``SYNC_HUBER_MIN_PX``).

    Returns
    -------
    OffsetFit or None
        None where the fit is not applicable (see the module docstring).
    """
    from scipy.optimize import least_squares

    tl = np.asarray(t_left, dtype=np.float64)
    tr = np.asarray(t_right, dtype=np.float64)
    uvl = np.asarray(uv_left, dtype=np.float64).reshape(-1, 2)
    uvr = np.asarray(uv_right, dtype=np.float64).reshape(-1, 2)
    ts, Xs = (np.asarray(a, dtype=np.float64) for a in X_start)
    if min(len(tl), len(tr)) < config.SYNC_MIN_FRAMES or len(ts) < 4 or not np.all(np.isfinite(Xs)):
        return None
    search = float(search_s) if search_s is not None else config.SYNC_SEARCH_PERIODS * period_s
    # the path's domain covers the right times at every offset allowed
    lo = min(tl.min(), tr.min() - search, ts.min())
    hi = max(tl.max(), tr.max() + search, ts.max())
    span_frames = (max(tl.max(), tr.max()) - min(tl.min(), tr.min())) / period_s
    intervals = max(1, round(span_frames / config.SYNC_FIT_KNOT_FRAMES))
    knots = _knots(np.concatenate([tl, tr + offset_start_s]), lo, hi, intervals)
    m = len(knots) - 4
    Bs = _design(ts, knots)
    if np.linalg.matrix_rank(Bs) < m:
        return None
    C0 = np.linalg.lstsq(Bs, Xs, rcond=None)[0]
    BL = _design(tl, knots)
    R, T = calib.R, calib.T
    nl, nr = len(tl), len(tr)
    h_t = 1e-3 * period_s

    def residuals(p: np.ndarray) -> np.ndarray:
        C, d = p[:-1].reshape(m, 3), p[-1]
        Xl = BL @ C
        Xr = _design(tr + d, knots) @ C @ R.T + T
        return np.concatenate([(calib.left.project(Xl) - uvl).ravel(), (calib.right.project(Xr) - uvr).ravel()])

    def jacobian(p: np.ndarray) -> np.ndarray:
        C, d = p[:-1].reshape(m, 3), p[-1]
        J = np.zeros((2 * (nl + nr), 3 * m + 1))
        _, Pl = _project_jac(calib.left, BL @ C)  # (nl, 2, 3)
        # d r / d C[j, a] = dpi/dX[:, a] * B[:, j]
        J[: 2 * nl, :-1] = np.einsum("nia,nj->nija", Pl, BL).reshape(2 * nl, 3 * m)
        BR = _design(tr + d, knots)
        _, Pr = _project_jac(calib.right, BR @ C @ R.T + T)
        PrR = Pr @ R  # derivative with respect to the left-frame point
        J[2 * nl:, :-1] = np.einsum("nia,nj->nija", PrR, BR).reshape(2 * nr, 3 * m)
        # the path's velocity at the right times (central difference of the cubic basis)
        V = (_design(tr + d + h_t, knots) - _design(tr + d - h_t, knots)) @ C / (2 * h_t)
        J[2 * nl:, -1] = np.einsum("nia,na->ni", PrR, V).ravel()
        return J

    p0 = np.concatenate([C0.ravel(), [offset_start_s]])
    r0 = residuals(p0)
    if not np.all(np.isfinite(r0)):
        return None
    bounds = (np.concatenate([np.full(3 * m, -np.inf), [-search]]), np.concatenate([np.full(3 * m, np.inf), [search]]))
    scale = np.concatenate([np.full(3 * m, 1e-3 * max(float(np.abs(Xs).max()), 1e-3)), [1e-5]])

    def huber_scale(r: np.ndarray) -> float:
        spread = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        return max(config.SYNC_HUBER_K * spread, config.SYNC_HUBER_MIN_PX)

    def solve(p: np.ndarray, c: float):
        return least_squares(residuals, p, jac=jacobian, loss="huber", f_scale=c, x_scale=scale, bounds=bounds,
                             method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-10, max_nfev=200)

    try:
        if huber_px is None:
            # the start's residuals carry its wrong circles through the start path: the scale
            # is taken again from a first robust fit's residuals
            first = solve(p0, huber_scale(r0))
            huber_px = huber_scale(first.fun)
            sol = solve(first.x, huber_px)
            sol.nfev += first.nfev
        else:
            sol = solve(p0, huber_px)
    except (ValueError, np.linalg.LinAlgError):
        return None
    d = float(sol.x[-1])
    r = sol.fun
    if sol.status <= 0 or not np.all(np.isfinite(r)) or abs(d) >= 0.999 * search:
        return None
    if abs(d - offset_start_s) > config.SYNC_FIT_MAX_SHIFT_SIGMAS * max(sigma_start_s, 1e-9):
        return None
    J = jacobian(sol.x)
    a = np.abs(r)
    w = np.where(a <= huber_px, 1.0, huber_px / np.maximum(a, 1e-300))
    dof = len(r) - J.shape[1]
    if dof < 1:
        return None
    s2 = float(np.sum(w * r * r) / dof)
    # columns scaled to unit norm first: metres of path and seconds of offset differ by orders
    norm = np.sqrt(np.sum(w[:, None] * J * J, axis=0))
    if not np.all(norm > 0):
        return None
    Jn = J / norm
    try:
        info = np.linalg.inv((Jn * w[:, None]).T @ Jn)
    except np.linalg.LinAlgError:
        return None
    var1 = float(info[-1, -1]) / norm[-1] ** 2
    if not var1 > 0:
        return None
    return OffsetFit(offset_s=d, sigma_s=float(np.sqrt(s2 * var1)), sigma_per_px_s=float(np.sqrt(var1)),
                     left=nl, right=nr, intervals=intervals, rms_px=float(np.sqrt(s2)), evaluations=int(sol.nfev))
