"""The end of a stereo frame on the GPU: the RANSAC winners' circles, their least-squares
refinement and the triangulation of the final pair (thesis 3.7.4, 3.8), so the frame's one
device-to-host copy carries the circles and the 3D point.

``k_finish_pair`` (one warp; thread ``i`` takes image ``i``, thread 0 then the pair)
    decodes image ``i``'s packed winner, recomputes its status (``ransac.window_status``),
    its circle (``ransac.trial_circle``'s twin) and refines it on the edge points with the
    CPU's ``fit.refine_circle``; when both circles are found, thread 0 undistorts their
    full-frame centres, triangulates them (DLT or midpoint), corrects the sphere-image bias
    and computes the world point and the residual: ``stereo.StereoRig.triangulate_one``.

Where the CPU's own code can be compiled for the device it is: :func:`device_twin` compiles
a CPU kernel's Python body (``py_func``) as a device function, with every CPU kernel it calls
replaced by the callee's own device twin, recursively (``fit.refine_circle``,
``camera.project_point``, ``camera.undistort_point`` and what they call). The rest are twins
written here from the CPU's equations because their CPU bodies allocate or call LAPACK:
the DLT's null vector (one-sided Jacobi SVD instead of LAPACK's, equal to rounding), the
sphere outline's Kasa fit (a pivoted 3x3 elimination instead of ``np.linalg.solve``), and
the composition of ``stereo._triangulate_one_kernel``. In the simulator every twin runs the
CPU's arithmetic in Python; on a GPU libNVVM may contract products into fused
multiply-adds in the compiled CPU bodies (the refinement, the lens model), so there the
results agree with the CPU to rounding rather than bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import cuda

from throwcli import config
from throwcli.camera import project_point, undistort_point
from throwcli.stages import ransac as _cpu
from throwcli.stages.cuda_common import (
    Packed,
    arr,
    device_twin,
    kernel,
    rounded_device,
    trial_circle_d,
)
from throwcli.stages.fit import refine_circle
from throwcli.stages.stereo import N_OUTLINE, sphere_outline_centre

#: Threads of the finishing block (one warp; two do the work).
_FINISH_TPB = 32
_LOW32 = 0xFFFFFFFF
#: Sweeps of the one-sided Jacobi SVD of the 4x4 DLT system (it converges in 5-7).
_JACOBI_SWEEPS = 30


refine_circle_d = device_twin(refine_circle)
project_point_d = device_twin(project_point)
undistort_point_d = device_twin(undistort_point)
_window_status_d = cuda.jit(device=True)(_cpu.window_status.py_func)




@rounded_device
def _midpoint_d(xl, yl, xr, yr, R, T, X):
    """Twin of ``stereo._midpoint`` (Bouguet's stereo_triangulation, thesis 3.8.1)."""
    a0 = xl
    a1 = yl
    a2 = 1.0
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


@rounded_device
def _dlt_d(xl, yl, xr, yr, R, T, X):
    """Twin of ``stereo._dlt`` (thesis 3.8.1, as OpenCV): the right singular vector of the
    4x4 DLT system for its smallest singular value, by one-sided Jacobi (Hestenes)
    rotations of the columns instead of LAPACK's SVD; the point ``v[:3] / v[3]`` does not
    depend on the vector's sign or scale, so the two agree to rounding."""
    A = cuda.local.array((4, 4), dtype=np.float64)
    V = cuda.local.array((4, 4), dtype=np.float64)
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
    finite = True
    for i in range(4):
        for j in range(4):
            if not math.isfinite(A[i, j]):
                finite = False
            V[i, j] = 1.0 if i == j else 0.0
    if not finite:
        X[0] = np.nan
        X[1] = np.nan
        X[2] = np.nan
        return
    for _ in range(_JACOBI_SWEEPS):
        rotated = False
        for p in range(3):
            for q in range(p + 1, 4):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(4):
                    alpha += A[i, p] * A[i, p]
                    beta += A[i, q] * A[i, q]
                    gamma += A[i, p] * A[i, q]
                if gamma == 0.0 or abs(gamma) <= 1e-17 * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = 1.0 / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                if zeta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for i in range(4):
                    ap = A[i, p]
                    aq = A[i, q]
                    A[i, p] = c * ap - s * aq
                    A[i, q] = s * ap + c * aq
                    vp = V[i, p]
                    vq = V[i, q]
                    V[i, p] = c * vp - s * vq
                    V[i, q] = s * vp + c * vq
        if not rotated:
            break
    k = 0
    best = -1.0
    for j in range(4):
        nj = 0.0
        for i in range(4):
            nj += A[i, j] * A[i, j]
        if best < 0.0 or nj < best:
            best = nj
            k = j
    w = V[3, k]
    if w == 0.0:  # a point at infinity (parallel rays, absurd T): no position
        X[0] = np.nan
        X[1] = np.nan
        X[2] = np.nan
        return
    X[0] = V[0, k] / w
    X[1] = V[1, k] / w
    X[2] = V[2, k] / w


@rounded_device
def _solve_pair_d(uv, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, method, X):
    """Twin of ``stereo._solve_pair``: undistort both pixels ``uv = (ul, vl, ur, vr)``,
    triangulate (0: DLT). One call site per lens function (a loop over the cameras): the
    compiler inlines each once, not per camera."""
    xy = cuda.local.array(4, dtype=np.float64)
    for c in range(2):
        K = K1 if c == 0 else K2
        d = d1 if c == 0 else d2
        t = t1 if c == 0 else t2
        ti = ti1 if c == 0 else ti2
        x, y = undistort_point_d(uv[c + c], uv[c + c + 1], K, d, t, ti)
        xy[c + c] = x
        xy[c + c + 1] = y
    if method == 0:
        _dlt_d(xy[0], xy[1], xy[2], xy[3], R, T, X)
    else:
        _midpoint_d(xy[0], xy[1], xy[2], xy[3], R, T, X)


@rounded_device
def _camera_point_d(X, R, T, c, P):
    """``X`` (left camera frame) in camera ``c``'s frame: itself, or ``R X + T``."""
    if c == 0:
        P[0] = X[0]
        P[1] = X[1]
        P[2] = X[2]
    else:
        P[0] = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + T[0]
        P[1] = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + T[1]
        P[2] = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + T[2]


@rounded_device
def _outline_bias_d(X0, X1, X2, radius, K, d, tilt, bias, us, vs):
    """Twin of ``stereo._sphere_bias``: the centre of the (arc-length weighted) Kasa circle
    through the sphere's projected tangent-cone outline minus the projected centre, px.
    The 3x3 normal equations are solved by elimination with partial pivoting (LAPACK's
    ``gesv`` algorithm). ``us``, ``vs``: scratch of ``N_OUTLINE`` samples."""
    dist = math.sqrt(X0 * X0 + X1 * X1 + X2 * X2)
    if radius >= dist:
        bias[0] = np.nan
        bias[1] = np.nan
        return
    c0 = X0 / dist
    c1 = X1 / dist
    c2 = X2 / dist
    if abs(c2) < 0.9:
        e10 = -c1
        e11 = c0
        e12 = 0.0
    else:
        e10 = 0.0
        e11 = -c2
        e12 = c1
    n = math.sqrt(e10 * e10 + e11 * e11 + e12 * e12)
    e10 = e10 / n
    e11 = e11 / n
    e12 = e12 / n
    e20 = c1 * e12 - c2 * e11
    e21 = c2 * e10 - c0 * e12
    e22 = c0 * e11 - c1 * e10
    sa = radius / dist
    ca = math.sqrt(1.0 - sa * sa)
    for k in range(N_OUTLINE):
        phi = 2.0 * np.pi * k / N_OUTLINE
        cp = math.cos(phi)
        sp = math.sin(phi)
        r0 = ca * c0 + sa * (cp * e10 + sp * e20)
        r1 = ca * c1 + sa * (cp * e11 + sp * e21)
        r2 = ca * c2 + sa * (cp * e12 + sp * e22)
        u, v = project_point_d(r0, r1, r2, K, d, tilt)
        us[k] = u
        vs[k] = v
    S = cuda.local.array((3, 4), dtype=np.float64)  # [S | b]
    for i in range(3):
        for j in range(4):
            S[i, j] = 0.0
    for k in range(N_OUTLINE):
        kp = (k + 1) % N_OUTLINE
        km = (k - 1) % N_OUTLINE
        w = 0.5 * math.sqrt((us[kp] - us[km]) ** 2 + (vs[kp] - vs[km]) ** 2)
        u = us[k]
        v = vs[k]
        rhs = -(u * u + v * v)
        S[0, 0] += w * u * u
        S[0, 1] += w * u * v
        S[0, 2] += w * u * 1.0
        S[1, 1] += w * v * v
        S[1, 2] += w * v * 1.0
        S[2, 2] += w * 1.0 * 1.0
        S[0, 3] += w * u * rhs
        S[1, 3] += w * v * rhs
        S[2, 3] += w * 1.0 * rhs
    S[1, 0] = S[0, 1]
    S[2, 0] = S[0, 2]
    S[2, 1] = S[1, 2]
    # LAPACK's getrf (multipliers by the pivot's reciprocal) and getrs (triangular solves
    # column by column), so the result follows np.linalg.solve's operations
    for col in range(3):
        piv = col
        for r in range(col + 1, 3):
            if abs(S[r, col]) > abs(S[piv, col]):
                piv = r
        if piv != col:
            for j in range(4):
                tmp = S[col, j]
                S[col, j] = S[piv, j]
                S[piv, j] = tmp
        rcp = 1.0 / S[col, col]
        for r in range(col + 1, 3):
            S[r, col] = S[r, col] * rcp
        for r in range(col + 1, 3):
            for j in range(col + 1, 4):
                S[r, j] -= S[r, col] * S[col, j]
    for k in range(2, -1, -1):
        S[k, 3] = S[k, 3] / S[k, k]
        for r in range(k):
            S[r, 3] -= S[k, 3] * S[r, k]
    s0 = S[0, 3]
    s1 = S[1, 3]
    pu, pv = project_point_d(X0, X1, X2, K, d, tilt)
    bias[0] = -0.5 * s0 - pu
    bias[1] = -0.5 * s1 - pv


@rounded_device
def triangulate_one_d(ul, vl, ur, vr, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, W, method, ball_radius, out):
    """Twin of ``stereo._triangulate_one_kernel`` (``StereoRig.triangulate_one``): undistort,
    triangulate, (optionally) correct the sphere bias, transform, residual into ``out[:7]``
    (the same operations in the same order, with loops over the cameras and the two
    solves so that each lens function has one call site)."""
    X = cuda.local.array(3, dtype=np.float64)
    P = cuda.local.array(3, dtype=np.float64)
    uv = cuda.local.array(4, dtype=np.float64)
    bias = cuda.local.array(2, dtype=np.float64)
    us = cuda.local.array(N_OUTLINE, dtype=np.float64)
    vs = cuda.local.array(N_OUTLINE, dtype=np.float64)
    uv[0] = ul
    uv[1] = vl
    uv[2] = ur
    uv[3] = vr
    bl0 = 0.0
    bl1 = 0.0
    for step in range(2):
        if step == 1:
            if not (ball_radius > 0.0 and math.isfinite(X[0]) and X[2] > ball_radius):
                break
            # both biases from the first solution, then the corrected centres solved again
            for c in range(2):
                _camera_point_d(X, R, T, c, P)
                _outline_bias_d(P[0], P[1], P[2], ball_radius, K1 if c == 0 else K2, d1 if c == 0 else d2,
                                t1 if c == 0 else t2, bias, us, vs)
                bias_u = bias[0]
                bias_v = bias[1]
                if c == 0:
                    bl0 = bias_u
                    bl1 = bias_v
                else:
                    uv[0] -= bl0
                    uv[1] -= bl1
                    uv[2] -= bias_u
                    uv[3] -= bias_v
        _solve_pair_d(uv, K1, d1, t1, ti1, K2, d2, t2, ti2, R, T, method, X)
    out[0] = X[0]
    out[1] = X[1]
    out[2] = X[2]
    for i in range(3):
        out[3 + i] = W[i, 0] * X[0] + W[i, 1] * X[1] + W[i, 2] * X[2] + W[i, 3]
    # residual against the (corrected) centres: what the geometry cannot explain
    el = 0.0
    er = 0.0
    for c in range(2):
        _camera_point_d(X, R, T, c, P)
        pu, pv = project_point_d(P[0], P[1], P[2], K1 if c == 0 else K2, d1 if c == 0 else d2, t1 if c == 0 else t2)
        e2 = (pu - uv[c + c]) ** 2 + (pv - uv[c + c + 1]) ** 2
        if c == 0:
            el = e2
        else:
            er = e2
    out[6] = math.sqrt(0.5 * (el + er))


_F64_2, _F64_3, _I64_1, _I64_2 = arr(np.float64, 2), arr(np.float64, 3), arr(np.int64, 1), arr(np.int64, 2)
_FINISH_SIG = (arr(np.int32, 3), _I64_1, _F64_2, arr(np.uint64, 1), _I64_1, _I64_2, _F64_3, _F64_2, arr(np.float64, 1),
               _I64_1, _F64_2, arr(np.float64, 1))


@kernel(_FINISH_TPB, [_FINISH_SIG])
def k_finish_pair(points, npts, rwin, keys, best, offs, mats, dists, fpar, ipar, fits, tri):
    """Thesis 3.7.4 + 3.8 for one stereo pair, after ``k_ransac``: thread ``i < 2`` writes
    image i's ``(x, y, r, score, status)`` row (``ransac_cuda.finish``'s rule on the device),
    then thread 0 triangulates the two full-frame centres into ``tri[:7]`` (``X_left``,
    ``X_world``, residual; NaN when a circle is missing).

    ``mats``: K1, tilt1, tilt1^-1, K2, tilt2, tilt2^-1, R, W (4x4 each, 3x3 in the corner
    but W) and T in ``mats[8, 0, :3]``; ``dists``: both packed lens models; ``fpar``: refine
    band, largest refinement shift, ball radius (0: no sphere bias); ``ipar``: height, width,
    refine, passes, Gauss-Newton iterations, least support, triangulation method."""
    i = cuda.threadIdx.x
    if i < 2:
        n = npts[i]
        st, _ = _window_status_d(n, rwin[0, i], rwin[1, i], ipar[0], ipar[1])
        fits[i, 0] = np.nan
        fits[i, 1] = np.nan
        fits[i, 2] = np.nan
        fits[i, 3] = 0.0
        fits[i, 4] = st
        if st == 0:
            key = best[i]
            score = (key >> 32) - 1
            t = _LOW32 - (key & _LOW32)
            if score < ipar[5]:
                fits[i, 4] = _cpu.STATUS_NONE
            else:
                x, y, r, _ = trial_circle_d(points, i, n, keys[i], t)
                if ipar[2] != 0:
                    x, y, r, _ = refine_circle_d(points[i], n, x, y, r, fpar[0], ipar[3], ipar[4], fpar[1])
                fits[i, 0] = x
                fits[i, 1] = y
                fits[i, 2] = r
                fits[i, 3] = np.float64(score)
    cuda.syncthreads()
    if i == 0:
        if fits[0, 4] == 0.0 and fits[1, 4] == 0.0:
            ul = fits[0, 0] + np.float64(offs[0, 0])
            vl = fits[0, 1] + np.float64(offs[0, 1])
            ur = fits[1, 0] + np.float64(offs[1, 0])
            vr = fits[1, 1] + np.float64(offs[1, 1])
            triangulate_one_d(ul, vl, ur, vr, mats[0], dists[0], mats[1], mats[2], mats[3], dists[1], mats[4],
                              mats[5], mats[6], mats[8, 0], mats[7], ipar[6], fpar[2], tri)
        else:
            for k in range(7):
                tri[k] = np.nan


def rig_arrays(rig) -> tuple[np.ndarray, np.ndarray]:
    """``(mats (9, 4, 4), dists (2, 15))`` of a :class:`~throwcli.stages.stereo.StereoRig`
    in :func:`k_finish_pair`'s layout (uploaded once per flight)."""
    mats = np.zeros((9, 4, 4), np.float64)
    for k, m in enumerate((rig.K1, rig.t1, rig.ti1, rig.K2, rig.t2, rig.ti2, rig.R)):
        mats[k, :3, :3] = m
    mats[7] = rig.W
    mats[8, 0, :3] = np.asarray(rig.T, np.float64).reshape(3)
    return mats, np.stack([np.asarray(rig.d1, np.float64), np.asarray(rig.d2, np.float64)])


class DeviceFinish:
    """Device inputs of :func:`k_finish_pair` for one flight (its rig, uploaded once, and the
    fixed refinement and triangulation parameters) on ``stream``.

    Parameters
    ----------
    rig : StereoRig
    shape : (height, width) of the subimages
    method : int
        ``stereo.method_code`` of the triangulation method.
    ball_radius : float
        The ball's radius when the sphere bias is corrected, else 0.
    refine : bool
    stream : numba stream
    """

    def __init__(self, rig, shape, method: int, ball_radius: float, refine: bool, stream):
        self.stream = stream
        mats, dists = rig_arrays(rig)
        pack = Packed([("mats", mats.shape, np.float64), ("dists", dists.shape, np.float64), ("fpar", 3, np.float64),
                       ("ipar", 7, np.int64)], stream)
        pack.h["mats"][:] = mats
        pack.h["dists"][:] = dists
        pack.h["fpar"][:] = (float(config.CIRCLE_REFINE_BAND_PX), float(config.CIRCLE_REFINE_MAX_SHIFT_PX),
                             float(ball_radius))
        pack.h["ipar"][:] = (int(shape[0]), int(shape[1]), int(bool(refine)), int(config.CIRCLE_REFINE_PASSES),
                             int(config.RANSAC_REFINE_ITERS), int(config.CIRCLE_MIN_SUPPORT), int(method))
        pack.upload(pack.nbytes)
        self.pack = pack

    def launch(self, d_points, d_npts, d_rwin, d_keys, d_best, d_offs, d_fits, d_tri) -> None:
        """Queue :func:`k_finish_pair` behind the trials (nothing is synchronised)."""
        d = self.pack.d
        k_finish_pair[1, _FINISH_TPB, self.stream](d_points, d_npts, d_rwin, d_keys, d_best, d_offs, d["mats"],
                                                   d["dists"], d["fpar"], d["ipar"], d_fits, d_tri)

