"""ROS ``sensor_msgs/CameraInfo`` <-> throwcli's calibration (K, D, R, P, distortion_model).

A stereo pair's CameraInfo messages carry each camera's rectification rotation ``R`` and
rectified projection ``P``; the right camera's ``P`` holds the baseline (``P[0,3] = -fx' B``).
With the rectified frames ``R_l X_left`` and ``R_r X_right = R_l X_left + t``
(``t = (P_r[:,3] - P_l[:,3]) / f'``, as :func:`cv2.stereoRectify` writes P), the extrinsics
throwcli needs (``X_right = R X_left + T``) are ``R = R_r^T R_l`` and ``T = R_r^T t``.
Rectified streams (``rectified=True``) are taken as ideal pinhole cameras ``K = P[:, :3]``
without distortion, ``R = I``, ``T = t``.
"""

from __future__ import annotations

import numpy as np

from throwcli.camera import Camera, StereoCalibration

#: ROS distortion_model -> throwcli's lens model
ROS_MODELS = {"plumb_bob": "plumb_bob", "rational_polynomial": "rational_polynomial", "equidistant": "fisheye"}


def _field(info, name: str):
    # ROS 2 spells CameraInfo's arrays d k r p, ROS 1 D K R P
    value = getattr(info, name, None)
    return getattr(info, name.upper()) if value is None else value


def _arrays(info):
    K = np.asarray(_field(info, "k"), dtype=np.float64).reshape(3, 3)
    R = np.asarray(_field(info, "r"), dtype=np.float64).reshape(3, 3)
    P = np.asarray(_field(info, "p"), dtype=np.float64).reshape(3, 4)
    return K, R, P


def camera_from_info(info, rectified: bool = False) -> Camera:
    """One camera's intrinsics from its CameraInfo.

    Raises
    ------
    ValueError
        An unknown distortion model, a coefficient count the model does not have, or a
        camera matrix that is not one (fx, fy not positive).
    """
    K, _, P = _arrays(info)
    if rectified:
        return Camera(P[:, :3].copy(), np.zeros(5), "plumb_bob")
    model = ROS_MODELS.get(info.distortion_model)
    if model is None:
        raise ValueError(f"distortion_model {info.distortion_model!r} is not read (known: {', '.join(ROS_MODELS)})")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"camera matrix k has fx {K[0, 0]!r}, fy {K[1, 1]!r} (must be positive)")
    D = np.asarray(_field(info, "d"), dtype=np.float64)
    if D.size == 0:
        D = np.zeros(4 if model == "fisheye" else 5)
    return Camera(K, D, model)


def stereo_from_infos(left, right, rectified: bool = False) -> StereoCalibration:
    """A stereo calibration from the two cameras' CameraInfo (see the module docstring).

    Raises
    ------
    ValueError
        For a bad camera (:func:`camera_from_info`), a right ``P`` without a baseline, or
        rotations that are not rotations.
    """
    _, Rl, Pl = _arrays(left)
    _, Rr, Pr = _arrays(right)
    f = Pr[0, 0]
    if not f > 0:
        raise ValueError("the right camera's P has no focal length: no rectified stereo geometry")
    t = np.array([(Pr[0, 3] - Pl[0, 3]) / f, (Pr[1, 3] - Pl[1, 3]) / Pr[1, 1], Pr[2, 3] - Pl[2, 3]])
    if not np.any(t):
        raise ValueError("the right camera's P has no baseline (P[0,3] = 0): give the calibration")
    for name, M in (("left r", Rl), ("right r", Rr)):
        if not np.allclose(M @ M.T, np.eye(3), atol=1e-6):
            raise ValueError(f"the {name} matrix is not a rotation")
    if rectified:
        R, T = np.eye(3), t
    else:
        R, T = Rr.T @ Rl, Rr.T @ t
    size = (int(left.width), int(left.height))
    return StereoCalibration(image_size=size, left=camera_from_info(left, rectified), right=camera_from_info(right, rectified), R=R, T=T)


def infos_from_stereo(calib: StereoCalibration) -> tuple[dict, dict]:
    """CameraInfo fields (``height, width, distortion_model, d, k, r, p``) of both cameras, the
    rectification from :func:`cv2.stereoRectify` (the inverse of :func:`stereo_from_infos`)."""
    import cv2

    w, h = calib.image_size
    L, Rc = calib.left, calib.right
    names = {v: k for k, v in ROS_MODELS.items()}
    if L.model == "fisheye":
        R1, R2, P1, P2, _ = cv2.fisheye.stereoRectify(L.K, L.D, Rc.K, Rc.D, (w, h), calib.R, calib.T.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY)
    else:
        R1, R2, P1, P2, *_ = cv2.stereoRectify(L.K, L.D, Rc.K, Rc.D, (w, h), calib.R, calib.T.reshape(3, 1), alpha=0)
    out = []
    for cam, Rm, P in ((L, R1, P1), (Rc, R2, P2)):
        out.append({"height": h, "width": w, "distortion_model": names[cam.model], "d": [float(v) for v in cam.D],
                    "k": [float(v) for v in cam.K.ravel()], "r": [float(v) for v in Rm.ravel()], "p": [float(v) for v in P.ravel()]})
    return out[0], out[1]
