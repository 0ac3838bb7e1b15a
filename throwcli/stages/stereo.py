"""Localisation (thesis 3.8): undistortion, triangulation, the world transform, the
reprojection residual, and the sphere-image bias correction.

Undistortion and projection are the lens model of :mod:`throwcli.camera`, whichever model a
camera has: OpenCV's pinhole model (``plumb_bob``, ``rational_polynomial``) or its fisheye
model (``cv2.fisheye``), selected by the code packed with the coefficients
(:attr:`throwcli.camera.Camera.dist14`), so the kernels below serve both (and a rig with one
of each) without a branch of their own.

Triangulation is linear DLT on undistorted, normalised coordinates with P_left = [I | 0] and
P_right = [R | T], solved by SVD: the same estimator as ``cv2.undistortPoints`` followed by
``cv2.triangulatePoints``, so throwcli can be checked against OpenCV to 1e-6. Bouguet's
``stereo_triangulation`` (the midpoint of the closest points of the two rays) is available as
``method="midpoint"``; for rays that nearly meet, as here (residuals of a few hundredths of a
pixel), the two differ by micrometres, and DLT is the default because it has an independent
reference.

The centre of a sphere's image is not the image of its centre: the silhouette of a ball off
the optical axis is an ellipse-like outline stretched away from the principal point, and lens
distortion shifts it further. With ``sphere_bias=True`` the detected circle centres are
corrected by the bias predicted from the first 3D estimate (project the tangent cone's
outline through the camera model, fit a circle, compare with the projected centre), then
triangulated again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from throwcli.camera import StereoCalibration, project_point, undistort_point
from throwcli.config import TRIANGULATION_METHODS
from throwcli.errors import ParameterError

#: Triangulation methods, in the order of the kernels' method codes (0: DLT, 1: midpoint).
METHODS = TRIANGULATION_METHODS
#: Samples of the sphere's projected outline in the sphere-bias correction (the CUDA twin uses it too).
N_OUTLINE = 48


def method_code(method: str) -> int:
    """The kernels' code for a triangulation method.

    Parameters
    ----------
    method : {"dlt", "midpoint"}

    Returns
    -------
    int
        Its index in :data:`METHODS`.

    Raises
    ------
    ParameterError
        For a name not in :data:`METHODS`.
    """
    if method not in METHODS:
        raise ParameterError("method", f"must be one of {', '.join(METHODS)}; got {method!r}")
    return METHODS.index(method)


@dataclass
class Triangulation:
    """Triangulated points.

    Attributes
    ----------
    X_left : (n, 3) positions in the left camera's frame (calibration units)
    X_world : (n, 3) or None, where the calibration has a world transform
    residual : (n,) RMS reprojection error over both images, px
    """

    X_left: np.ndarray
    X_world: np.ndarray | None
    residual: np.ndarray


class StereoPoint(NamedTuple):
    """One triangulated stereo pair (its own arrays: a later triangulation leaves it alone).

    Attributes
    ----------
    X_left : (3,) float64
        Position in the left camera's frame (calibration units).
    X_world : (3,) float64 or None
        Position in the world frame, where the calibration has a world transform.
    residual : float
        RMS reprojection error over both images, px.
    """

    X_left: np.ndarray
    X_world: np.ndarray | None
    residual: float


class StereoRig:
    """Calibration arrays packed once for the kernels (one per flight, reused per frame).

    ``d1``, ``d2`` are the cameras' packed coefficients and lens-model codes
    (:attr:`throwcli.camera.Camera.dist14`): a fisheye camera is undistorted as
    ``cv2.fisheye.undistortPoints`` does.
    """

    def __init__(self, calib: StereoCalibration):
        self.calib = calib
        L, Rc = calib.left, calib.right
        self.K1, self.d1, self.t1, self.ti1 = L.K, L.dist14, L.tilt, L.tilt_inv
        self.K2, self.d2, self.t2, self.ti2 = Rc.K, Rc.dist14, Rc.tilt, Rc.tilt_inv
        self.R = calib.R
        self.T = calib.T
        self.has_world = calib.T_world_left is not None
        self.W = calib.T_world_left if self.has_world else np.eye(4)
        # mean focal length per camera (the radius a ball shows at depth Z is f R / Z)
        self.focal = np.array([0.5 * (self.K1[0, 0] + self.K1[1, 1]), 0.5 * (self.K2[0, 0] + self.K2[1, 1])])

    def check_pair(self, ul, vl, rl, ur, vr, rr, method_id: int, bias_radius: float, ball_radius: float,
                   limits: np.ndarray, pred: np.ndarray, out: np.ndarray) -> int:
        """Triangulate one pair of circles and judge it (:func:`stereo_check_kernel`).

        Parameters
        ----------
        ul, vl, rl, ur, vr, rr : float
            Left and right circle: distorted full-frame centre and radius, px.
        method_id : int
            :func:`method_code` of the triangulation method.
        bias_radius : float
            Ball radius for the sphere-bias correction (0: none).
        ball_radius : float
            The ball's radius (the depth and radius tests).
        limits : (4,) float64
            See :func:`check_limits`.
        pred : (5,) float64
            The track's prediction ``X, Y, Z, gap, use`` (``use`` 0: no track test).
        out : (13,) float64
            See :data:`CHECK_OUT`.

        Returns
        -------
        int
            A verdict code (:data:`CHECK_NONE`, :data:`CHECK_CONSISTENT`, ...).
        """
        return int(stereo_check_kernel(
            ul, vl, rl, ur, vr, rr, self.K1, self.d1, self.t1, self.ti1, self.K2, self.d2, self.t2, self.ti2,
            self.R, self.T, self.W, method_id, bias_radius, ball_radius, limits, pred, out,
        ))

    def quality_into(self, ul, vl, rl, ur, vr, rr, ball_radius: float, sphere_bias: bool, out: np.ndarray) -> None:
        """The quality geometry (:func:`quality_geometry`) of the check row ``out`` (its
        position ``out[0:3]``) into ``out[7:13]``: measured centres and radii, full-frame px."""
        X = out[0:3]
        Xr = self.calib.left_to_right(X)[0]
        quality_geometry(float(X[0]), float(X[1]), float(X[2]), float(Xr[0]), float(Xr[1]), float(Xr[2]),
                         ul, vl, ur, vr, rl, rr, self.K1, self.d1, self.t1, self.K2, self.d2, self.t2,
                         float(ball_radius), bool(sphere_bias), out[7:])

    def best_pair(self, cands_left: np.ndarray, cands_right: np.ndarray, method_id: int, bias_radius: float,
                  ball_radius: float, limits: np.ndarray, pred: np.ndarray, support_weight: float,
                  out: np.ndarray) -> tuple[int, int]:
        """The most consistent pair among two images' candidate circles (:func:`best_pair_kernel`).

        Parameters
        ----------
        cands_left, cands_right : (k, 4) float64
            Candidate circles ``x, y, r, score`` in distorted full-frame px.
        support_weight : float
            A pair's cost is its residual minus this times the two scores.
        method_id, bias_radius, ball_radius, limits, pred, out
            As :meth:`check_pair` (the best pair's row).

        Returns
        -------
        (i, j)
            The best pair's rows, ``(-1, -1)`` when no pair is consistent.
        """
        best = best_pair_kernel(
            cands_left, cands_right, self.K1, self.d1, self.t1, self.ti1, self.K2, self.d2, self.t2, self.ti2,
            self.R, self.T, self.W, method_id, bias_radius, ball_radius, limits, pred, support_weight, out,
        )
        return int(best[0]), int(best[1])

    def triangulate_one(
        self, ul: float, vl: float, ur: float, vr: float, method: str = "dlt", ball_radius: float = 0.0,
        scratch: np.ndarray | None = None,
    ) -> StereoPoint:
        """Triangulate one stereo pair of distorted full-frame pixels.

        Parameters
        ----------
        ul, vl, ur, vr : float
            Left and right pixel (distorted, full-frame).
        method : {"dlt", "midpoint"}
        ball_radius : float
            If > 0 (calibration units), correct the sphere-image bias of a ball this size.
        scratch : (7,) float64, optional
            The kernel's output buffer, for callers that triangulate every frame (the
            result is copied out of it).

        Returns
        -------
        StereoPoint
        """
        out = np.empty(7) if scratch is None else scratch
        _triangulate_one_kernel(
            ul, vl, ur, vr, self.K1, self.d1, self.t1, self.ti1, self.K2, self.d2, self.t2, self.ti2,
            self.R, self.T, self.W, method_code(method), ball_radius, out,
        )
        return StereoPoint(
            X_left=out[0:3].copy(), X_world=out[3:6].copy() if self.has_world else None, residual=float(out[6]),
        )


#: Verdict codes of :func:`stereo_check_kernel`: no position (a ray that did not meet in front
#: of the camera), then those of :class:`throwcli.detect.frame.Verdict`.
CHECK_NONE, CHECK_CONSISTENT, CHECK_OFF_TRACK, CHECK_INCONSISTENT = -1, 0, 1, 2
#: Size of the stereo check's output row: ``X_left (3), X_world (3), residual``, then per
#: camera (left, right) the reprojection residual px, the radius ratio and the expected radius.
CHECK_OUT = 13


def check_limits(max_residual: float, radius_tol: float, radius_pad: float, max_jump: float) -> np.ndarray:
    """The stereo check's limits as the kernels' (4,) array.

    Parameters
    ----------
    max_residual : float
        Largest RMS reprojection residual of a consistent pair, px.
    radius_tol, radius_pad : float
        A radius ``r`` agrees with ``f R / Z`` when ``|r - f R / Z| <= radius_tol f R / Z + radius_pad``.
    max_jump : float
        Largest distance from the track's prediction per frame of gap (calibration units).
    """
    return np.array([max_residual, radius_tol, radius_pad, max_jump], dtype=np.float64)


def triangulate(
    calib: StereoCalibration,
    uv_left: np.ndarray,
    uv_right: np.ndarray,
    method: str = "dlt",
    ball_radius: float | None = None,
) -> Triangulation:
    """Triangulate distorted full-frame pixel pairs.

    Parameters
    ----------
    calib : StereoCalibration
    uv_left, uv_right : (n, 2) array_like
        Distorted pixels as recorded, full-frame coordinates.
    method : {"dlt", "midpoint"}
    ball_radius : float, optional
        If given (calibration units), the pixels are taken as circle centres of a sphere of
        this radius and corrected for the sphere-image bias before the final triangulation.

    Returns
    -------
    Triangulation

    Raises
    ------
    ParameterError
        For an unknown ``method`` or pixel arrays that are not both (n, 2).
    """
    code = method_code(method)
    uvl = np.ascontiguousarray(np.atleast_2d(uv_left), dtype=np.float64)
    uvr = np.ascontiguousarray(np.atleast_2d(uv_right), dtype=np.float64)
    if uvl.shape != uvr.shape or uvl.shape[1] != 2:
        raise ParameterError("uv_left", f"and uv_right must both be (n, 2); got {uvl.shape} and {uvr.shape}")
    rig = StereoRig(calib)
    out = np.empty((uvl.shape[0], 7))
    _triangulate_many(
        uvl, uvr, rig.K1, rig.d1, rig.t1, rig.ti1, rig.K2, rig.d2, rig.t2, rig.ti2,
        rig.R, rig.T, rig.W, code, 0.0 if ball_radius is None else float(ball_radius), out,
    )
    return Triangulation(
        X_left=out[:, 0:3].copy(),
        X_world=out[:, 3:6].copy() if rig.has_world else None,
        residual=out[:, 6].copy(),
    )


def sphere_outline_centre(calib_camera, X_cam: np.ndarray, radius: float) -> np.ndarray:
    """Centre of the circle fitted to a sphere's projected outline (for tests and plots)."""
    out = np.empty(2)
    _outline_centre(X_cam[0], X_cam[1], X_cam[2], radius, calib_camera.K, calib_camera.dist14, calib_camera.tilt, out)
    return out


# --- kernels ----------------------------------------------------------------------------


@njit(cache=True)
def _dlt(xl, yl, xr, yr, R, T, X):
    """Linear triangulation by SVD of the 4x4 DLT system (thesis 3.8.1, as OpenCV)."""
    A = np.empty((4, 4))
    # P1 = [I|0]
    A[0, 0] = -1.0
    A[0, 1] = 0.0
    A[0, 2] = xl
    A[0, 3] = 0.0
    A[1, 0] = 0.0
    A[1, 1] = -1.0
    A[1, 2] = yl
    A[1, 3] = 0.0
    for j in range(3):
        A[2, j] = xr * R[2, j] - R[0, j]
        A[3, j] = yr * R[2, j] - R[1, j]
    A[2, 3] = xr * T[2] - T[0]
    A[3, 3] = yr * T[2] - T[1]
    if not np.all(np.isfinite(A)):  # a ray that did not undistort: Numba's SVD would raise
        X[0] = np.nan
        X[1] = np.nan
        X[2] = np.nan
        return
    _, _, vt = np.linalg.svd(A)
    w = vt[3, 3]
    if w == 0.0:  # a point at infinity (parallel rays, absurd T): no position
        X[0] = np.nan
        X[1] = np.nan
        X[2] = np.nan
        return
    X[0] = vt[3, 0] / w
    X[1] = vt[3, 1] / w
    X[2] = vt[3, 2] / w


@njit(cache=True)
def _midpoint(xl, yl, xr, yr, R, T, X):
    """Bouguet's stereo_triangulation: midpoint of the two rays' closest points."""
    # left ray: s * a, a = (xl, yl, 1); right ray in left frame: C + t * b
    a0, a1, a2 = xl, yl, 1.0
    # b = R^T (xr, yr, 1); C = -R^T T
    b0 = R[0, 0] * xr + R[1, 0] * yr + R[2, 0]
    b1 = R[0, 1] * xr + R[1, 1] * yr + R[2, 1]
    b2 = R[0, 2] * xr + R[1, 2] * yr + R[2, 2]
    c0 = -(R[0, 0] * T[0] + R[1, 0] * T[1] + R[2, 0] * T[2])
    c1 = -(R[0, 1] * T[0] + R[1, 1] * T[1] + R[2, 1] * T[2])
    c2 = -(R[0, 2] * T[0] + R[1, 2] * T[1] + R[2, 2] * T[2])
    aa = a0 * a0 + a1 * a1 + a2 * a2
    bb = b0 * b0 + b1 * b1 + b2 * b2
    ab = a0 * b0 + a1 * b1 + a2 * b2
    ac = a0 * c0 + a1 * c1 + a2 * c2
    bc = b0 * c0 + b1 * c1 + b2 * c2
    den = aa * bb - ab * ab
    if den == 0.0:
        X[0] = np.nan
        X[1] = np.nan
        X[2] = np.nan
        return
    s = (ac * bb - ab * bc) / den
    t = (ab * ac - aa * bc) / den
    X[0] = 0.5 * (s * a0 + c0 + t * b0)
    X[1] = 0.5 * (s * a1 + c1 + t * b1)
    X[2] = 0.5 * (s * a2 + c2 + t * b2)


@njit(cache=True)
def _outline_centre(X0, X1, X2, radius, K, d, tilt, out):
    """Circle fitted (Kasa) to the projected tangent-cone outline of a sphere."""
    dist = np.sqrt(X0 * X0 + X1 * X1 + X2 * X2)
    if radius >= dist:
        out[0] = np.nan
        out[1] = np.nan
        return
    c0, c1, c2 = X0 / dist, X1 / dist, X2 / dist
    # an orthonormal basis (e1, e2) perpendicular to the centre direction
    if abs(c2) < 0.9:
        e10, e11, e12 = -c1, c0, 0.0
    else:
        e10, e11, e12 = 0.0, -c2, c1
    n = np.sqrt(e10 * e10 + e11 * e11 + e12 * e12)
    e10, e11, e12 = e10 / n, e11 / n, e12 / n
    e20 = c1 * e12 - c2 * e11
    e21 = c2 * e10 - c0 * e12
    e22 = c0 * e11 - c1 * e10
    sa = radius / dist
    ca = np.sqrt(1.0 - sa * sa)
    us = np.empty(N_OUTLINE)
    vs = np.empty(N_OUTLINE)
    for k in range(N_OUTLINE):
        phi = 2.0 * np.pi * k / N_OUTLINE
        cp, sp = np.cos(phi), np.sin(phi)
        r0 = ca * c0 + sa * (cp * e10 + sp * e20)
        r1 = ca * c1 + sa * (cp * e11 + sp * e21)
        r2 = ca * c2 + sa * (cp * e12 + sp * e22)
        us[k], vs[k] = project_point(r0, r1, r2, K, d, tilt)
    # Kasa fit u^2+v^2 + D u + E v + F = 0, each sample weighted by its share of the arc
    # length: a detector's edge pixels are spread evenly along the outline, not in phi.
    S = np.zeros((3, 3))
    b = np.zeros(3)
    for k in range(N_OUTLINE):
        kp = (k + 1) % N_OUTLINE
        km = (k - 1) % N_OUTLINE
        w = 0.5 * np.sqrt((us[kp] - us[km]) ** 2 + (vs[kp] - vs[km]) ** 2)
        u = us[k]
        v = vs[k]
        row0, row1, row2 = u, v, 1.0
        rhs = -(u * u + v * v)
        S[0, 0] += w * row0 * row0
        S[0, 1] += w * row0 * row1
        S[0, 2] += w * row0 * row2
        S[1, 1] += w * row1 * row1
        S[1, 2] += w * row1 * row2
        S[2, 2] += w * row2 * row2
        b[0] += w * row0 * rhs
        b[1] += w * row1 * rhs
        b[2] += w * row2 * rhs
    S[1, 0] = S[0, 1]
    S[2, 0] = S[0, 2]
    S[2, 1] = S[1, 2]
    sol = np.linalg.solve(S, b)
    out[0] = -0.5 * sol[0]
    out[1] = -0.5 * sol[1]


@njit(cache=True)
def _sphere_bias(X0, X1, X2, radius, K, d, tilt, bias):
    """Outline-circle centre minus projected centre, px (the sphere-image bias)."""
    oc = np.empty(2)
    _outline_centre(X0, X1, X2, radius, K, d, tilt, oc)
    u, v = project_point(X0, X1, X2, K, d, tilt)
    bias[0] = oc[0] - u
    bias[1] = oc[1] - v


@njit(cache=True)
def _solve_pair(ul, vl, ur, vr, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, method, X):
    xl, yl = undistort_point(ul, vl, K1, d1, t1, ti1)
    xr, yr = undistort_point(ur, vr, K2, d2, t2, ti2)
    if method == 0:
        _dlt(xl, yl, xr, yr, R, T, X)
    else:
        _midpoint(xl, yl, xr, yr, R, T, X)


@njit(cache=True)
def _triangulate_one_kernel(ul, vl, ur, vr, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, W, method, ball_radius, out):
    """Undistort, triangulate, (optionally) correct the sphere bias, transform, residual."""
    X = np.empty(3)
    _solve_pair(ul, vl, ur, vr, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, method, X)
    if ball_radius > 0.0 and np.isfinite(X[0]) and X[2] > ball_radius:
        bl = np.empty(2)
        br = np.empty(2)
        _sphere_bias(X[0], X[1], X[2], ball_radius, K1, d1, t1, bl)
        Xr0 = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + T[0]
        Xr1 = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + T[1]
        Xr2 = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + T[2]
        _sphere_bias(Xr0, Xr1, Xr2, ball_radius, K2, d2, t2, br)
        ul -= bl[0]
        vl -= bl[1]
        ur -= br[0]
        vr -= br[1]
        _solve_pair(ul, vl, ur, vr, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, method, X)
    out[0] = X[0]
    out[1] = X[1]
    out[2] = X[2]
    for i in range(3):
        out[3 + i] = W[i, 0] * X[0] + W[i, 1] * X[1] + W[i, 2] * X[2] + W[i, 3]
    # residual against the (corrected) centres: what the geometry cannot explain
    pu, pv = project_point(X[0], X[1], X[2], K1, d1, t1)
    Xr0 = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + T[0]
    Xr1 = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + T[1]
    Xr2 = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + T[2]
    qu, qv = project_point(Xr0, Xr1, Xr2, K2, d2, t2)
    el = (pu - ul) ** 2 + (pv - vl) ** 2
    er = (qu - ur) ** 2 + (qv - vr) ** 2
    out[6] = np.sqrt(0.5 * (el + er))


@njit(cache=True)
def _triangulate_many(uvl, uvr, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, W, method, ball_radius, out):
    for i in range(uvl.shape[0]):
        _triangulate_one_kernel(
            uvl[i, 0], uvl[i, 1], uvr[i, 0], uvr[i, 1], K1, d1, t1, ti1, K2, d2, t2, ti2,
            R, T, W, method, ball_radius, out[i],
        )


# --- the stereo check (beyond the thesis: the detector's verdict on a pair) ---------------


@njit(cache=True)
def _to_right(X0, X1, X2, R, T):
    return (R[0, 0] * X0 + R[0, 1] * X1 + R[0, 2] * X2 + T[0],
            R[1, 0] * X0 + R[1, 1] * X1 + R[1, 2] * X2 + T[1],
            R[2, 0] * X0 + R[2, 1] * X1 + R[2, 2] * X2 + T[2])


@njit(cache=True)
def verdict_code(X, residual, rl, rr, K1, K2, R, T, ball_radius, limits, pred):
    """The stereo check of a triangulated pair (thesis 3.8 + the track): CHECK_NONE when the
    position is not finite or not in front of the left camera; CHECK_INCONSISTENT when the
    residual exceeds ``limits[0]`` or a radius disagrees with ``f R / Z``; CHECK_OFF_TRACK when
    only the distance from the track's prediction (``pred``, used when ``pred[4] != 0``)
    exceeds ``limits[3]`` per frame of gap; CHECK_CONSISTENT otherwise."""
    X0 = X[0]
    X1 = X[1]
    X2 = X[2]
    if not (np.isfinite(X0) and np.isfinite(X1) and np.isfinite(X2)) or X2 <= ball_radius:
        return CHECK_NONE
    if residual > limits[0]:
        return CHECK_INCONSISTENT
    _, _, Xr2 = _to_right(X0, X1, X2, R, T)
    for c in range(2):
        z = X2 if c == 0 else Xr2
        K = K1 if c == 0 else K2
        r = rl if c == 0 else rr
        if z <= ball_radius:
            return CHECK_INCONSISTENT
        r_exp = 0.5 * (K[0, 0] + K[1, 1]) * ball_radius / z
        if abs(r - r_exp) > limits[1] * r_exp + limits[2]:
            return CHECK_INCONSISTENT
    if pred[4] != 0.0:
        d0 = X0 - pred[0]
        d1 = X1 - pred[1]
        d2 = X2 - pred[2]
        if np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) > limits[3] * pred[3]:
            return CHECK_OFF_TRACK
    return CHECK_CONSISTENT


@njit(cache=True)
def quality_geometry(X0, X1, X2, Xr0, Xr1, Xr2, ul, vl, ur, vr, rl, rr, K1, d1, t1, K2, d2, t2, ball_radius,
                     sphere_bias, out):
    """Per camera (left, right): reprojection residual px, radius ratio and expected radius
    ``f R / Z`` of a triangulated ball at ``X`` (left camera frame) and ``Xr`` (right camera
    frame), NaN behind a camera, into ``out[0:6]`` as ``res_l, res_r, ratio_l, ratio_r,
    exp_l, exp_r``. With ``sphere_bias`` the measured centre is compared with the centre of
    the sphere's projected outline.

    ``Xr`` comes from the caller (:meth:`throwcli.camera.StereoCalibration.left_to_right`):
    the outline's circle fit amplifies the last bits of its input a millionfold, so the
    columns stay the same bytes only with the same ``Xr`` bits."""
    oc = np.empty(2)
    for c in range(2):
        a = X0 if c == 0 else Xr0
        b = X1 if c == 0 else Xr1
        z = X2 if c == 0 else Xr2
        K = K1 if c == 0 else K2
        d = d1 if c == 0 else d2
        tl = t1 if c == 0 else t2
        u = ul if c == 0 else ur
        v = vl if c == 0 else vr
        r = rl if c == 0 else rr
        if not z > ball_radius:
            out[c] = np.nan
            out[2 + c] = np.nan
            out[4 + c] = np.nan
            continue
        if sphere_bias:
            _outline_centre(a, b, z, ball_radius, K, d, tl, oc)
            pu = oc[0]
            pv = oc[1]
        else:
            pu, pv = project_point(a, b, z, K, d, tl)
        out[c] = np.hypot(u - pu, v - pv)
        r_exp = 0.5 * (K[0, 0] + K[1, 1]) * ball_radius / z
        out[4 + c] = r_exp
        out[2 + c] = r / r_exp


@njit(cache=True)
def stereo_check_kernel(ul, vl, rl, ur, vr, rr, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, W, method,
                        bias_radius, ball_radius, limits, pred, out):
    """Triangulate one pair of circles (:func:`_triangulate_one_kernel`, ``out[0:7]``) and
    judge it (:func:`verdict_code`, returned); ``out[7:13]`` (the quality geometry, written
    by :func:`quality_geometry`) is set to NaN."""
    _triangulate_one_kernel(ul, vl, ur, vr, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, W, method, bias_radius, out)
    for i in range(7, CHECK_OUT):
        out[i] = np.nan
    return verdict_code(out, out[6], rl, rr, K1, K2, R, T, ball_radius, limits, pred)


@njit(cache=True)
def best_pair_kernel(ca, cb, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, W, method, bias_radius, ball_radius,
                     limits, pred, support_weight, out):
    """The consistent pair of candidate circles ``ca (k, 4)``, ``cb (l, 4)`` (rows ``x, y, r,
    score``, full-frame px) with the lowest ``residual - support_weight * (score_a + score_b)``
    (the first in row order on ties); its check row in ``out``. Returns the rows ``(i, j)``,
    ``(-1, -1)`` when no pair is consistent."""
    tmp = np.empty(CHECK_OUT)
    bi = -1
    bj = -1
    best = 0.0
    for i in range(ca.shape[0]):
        for j in range(cb.shape[0]):
            code = stereo_check_kernel(ca[i, 0], ca[i, 1], ca[i, 2], cb[j, 0], cb[j, 1], cb[j, 2], K1, d1, t1, ti1,
                                       K2, d2, t2, ti2, R, T, W, method, bias_radius, ball_radius, limits, pred,
                                       tmp)
            if code != CHECK_CONSISTENT:
                continue
            cost = tmp[6] - support_weight * (ca[i, 3] + cb[j, 3])
            if bi < 0 or cost < best:
                best = cost
                bi = i
                bj = j
    if bi >= 0:
        stereo_check_kernel(ca[bi, 0], ca[bi, 1], ca[bi, 2], cb[bj, 0], cb[bj, 1], cb[bj, 2], K1, d1, t1, ti1,
                            K2, d2, t2, ti2, R, T, W, method, bias_radius, ball_radius, limits, pred, out)
    return bi, bj
