"""The simulated stereo rig: two convergent cameras behind the catching robot, floodlights.

Thesis 3.1: two IDS uEye UI-3370CP cameras, convergent, baseline about 0.92 m, 2048x800 px
at 110 FPS, calibrated with Bouguet's toolbox (distortion and skew), four 500 W halogen
floodlights. The numbers below put the cameras 0.5 m behind the robot base and 1.2 m high,
pitched 2 degrees up and toed in 10 degrees each, so that a throw from the device 2.5 m
in front of the robot enters the frames shortly after launch with a radius of ~18 px and
leaves them near the robot at ~57 px.

Camera frames follow OpenCV: x right, y down, z forward. "Left" is the camera on the left
as seen from behind the rig (world +y).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from throwcli import config
from throwcli.camera import Camera, StereoCalibration

IMAGE_SIZE = (2048, 800)  # width, height (the cameras' 110 FPS mode)
FPS = config.DEFAULT_FPS  # the thesis's cameras
BASELINE_M = 0.92
RIG_CENTRE = (-0.5, 0.0, 1.2)  # midpoint between the optical centres, world m
PITCH_DEG = 2.0  # up: the flight then crosses the middle of the frames
TOE_IN_DEG = 10.0  # each camera turned towards the other's side
#: per-camera mounting imperfections (yaw, pitch, roll offsets in degrees)
MOUNT_ERROR_DEG = {"left": (0.15, -0.10, 0.30), "right": (-0.20, 0.12, -0.25)}

INTRINSICS = {
    # fx, fy, cx, cy, skew (K[0,1]); distortion k1, k2, p1, p2, k3 (mild barrel)
    "left": ((1450.0, 1451.2, 1027.3, 397.8, 0.0), (-0.150, 0.030, 0.0005, -0.0003, 0.0)),
    "right": ((1447.1, 1448.6, 1021.4, 402.6, 0.0), (-0.135, 0.022, -0.0004, 0.0004, 0.0)),
}

#: four floodlights beside and above the cameras (world m) and their relative strength
LIGHTS = (
    (-0.3, 0.85, 1.75),
    (-0.3, -0.85, 1.75),
    (-0.4, 0.95, 0.95),
    (-0.4, -0.95, 0.95),
)
LIGHT_POWER = (1.0, 1.0, 0.8, 0.8)


def camera_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """World-from-camera rotation (columns: camera x, y, z axes in world coordinates).

    yaw 0 / pitch 0 looks along world +x with image "down" = world -z; positive yaw turns
    towards +y, positive pitch up, roll about the optical axis.
    """
    a = np.deg2rad(yaw_deg)
    p = np.deg2rad(pitch_deg)
    fwd = np.array([np.cos(p) * np.cos(a), np.cos(p) * np.sin(a), np.sin(p)])
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd], axis=1)
    c, s = np.cos(np.deg2rad(roll_deg)), np.sin(np.deg2rad(roll_deg))
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R @ roll


@dataclass
class Rig:
    """The rig in world coordinates plus its calibration (what the flight folder records).

    Attributes
    ----------
    calibration : StereoCalibration
        Intrinsics, ``X_right = R X_left + T`` and ``T_world_left``.
    world_from_cam : dict side -> (4, 4)
        Each camera's pose (``X_world = M @ [X_cam, 1]``).
    lights : (L, 3) float64, light_power : (L,) float64
        Floodlights, world frame.
    """

    calibration: StereoCalibration
    world_from_cam: dict
    lights: np.ndarray
    light_power: np.ndarray

    def camera(self, side: str) -> Camera:
        return self.calibration.left if side == "left" else self.calibration.right

    def cam_from_world(self, side: str) -> np.ndarray:
        return np.linalg.inv(self.world_from_cam[side])

    def centre(self, side: str) -> np.ndarray:
        return self.world_from_cam[side][:3, 3].copy()

    def to_cam(self, side: str, X_world: np.ndarray) -> np.ndarray:
        M = self.cam_from_world(side)
        return np.atleast_2d(X_world) @ M[:3, :3].T + M[:3, 3]


def build_rig() -> Rig:
    """The simulator's fixed rig (same for every flight, like one lab set-up)."""
    poses = {}
    cams = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        dy, dp, dr = MOUNT_ERROR_DEG[side]
        R = camera_rotation(-sign * TOE_IN_DEG + dy, PITCH_DEG + dp, dr)
        C = np.asarray(RIG_CENTRE, dtype=np.float64) + np.array([0.0, sign * BASELINE_M / 2.0, 0.0])
        M = np.eye(4)
        M[:3, :3] = R
        M[:3, 3] = C
        poses[side] = M
        (fx, fy, cx, cy, skew), dist = INTRINSICS[side]
        K = np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        cams[side] = Camera(K, np.array(dist, dtype=np.float64))
    # X_right = R_r^T (R_l X_l + C_l - C_r)
    Rl, Cl = poses["left"][:3, :3], poses["left"][:3, 3]
    Rr, Cr = poses["right"][:3, :3], poses["right"][:3, 3]
    R = Rr.T @ Rl
    T = Rr.T @ (Cl - Cr)
    calib = StereoCalibration(IMAGE_SIZE, cams["left"], cams["right"], R, T, poses["left"].copy())
    return Rig(calib, poses, np.array(LIGHTS, dtype=np.float64), np.array(LIGHT_POWER, dtype=np.float64))
