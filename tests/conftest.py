"""Shared fixtures: a small stereo rig and a tiny hand-made flight folder.

The tiny flight is drawn with cv2.circle (not by the simulator), so the loaders, the
validation and the CLI are tested independently of ``throwcli simulate``.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

os.environ.setdefault("NUMBA_NUM_THREADS", "2")

from throwcli.camera import Camera, StereoCalibration  # noqa: E402
from throwcli.io.calibration import save_calibration  # noqa: E402
from throwcli.io.images import save_grey_bmp  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _cuda_sim_modules(session) -> set:
    return {item.module for item in session.items if getattr(item, "module", None) is not None
            and Path(str(item.fspath)).name == "test_cuda_sim.py"}


def pytest_collection_modifyitems(session, config, items):
    # ... and run its tests last, so that the other tests fill the time the child takes
    items.sort(key=lambda item: Path(str(item.fspath)).name == "test_cuda_sim.py")


def pytest_collection_finish(session):
    # the CUDA simulator checks run in one child for minutes on one core: start it now, so it
    # shares the machine with the other tests instead of running after them (make test's time)
    for module in _cuda_sim_modules(session):
        module.start_checks()


def pytest_sessionfinish(session, exitstatus):
    for module in _cuda_sim_modules(session):
        module.stop_checks()


def make_rig(dist: bool = True) -> StereoCalibration:
    """A convergent 0.92 m stereo pair looking along -x of a z-up world (towards an incoming throw)."""
    K = np.array([[1400.0, 0.0, 1024.0], [0.0, 1400.0, 400.0], [0.0, 0.0, 1.0]])
    D1 = np.array([-0.12, 0.05, 0.0008, -0.0005, 0.0]) if dist else np.zeros(5)
    D2 = np.array([-0.11, 0.045, -0.0006, 0.0004, 0.0]) if dist else np.zeros(5)
    toe = np.deg2rad(12.0)
    # world -> camera axes for a camera looking along world -x: cam x = +y, cam y = -z, cam z = -x
    base = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    poses = []
    for C, sign in ((np.array([2.6, -0.46, 1.0]), -1.0), (np.array([2.6, 0.46, 1.0]), 1.0)):
        Ry, _ = cv2.Rodrigues(np.array([0.0, sign * toe, 0.0]))
        poses.append((Ry @ base, C))
    (R1, C1), (R2, C2) = poses
    R = R2 @ R1.T
    T = R2 @ (C1 - C2)
    T_cw = np.eye(4)
    T_cw[:3, :3] = R1
    T_cw[:3, 3] = -R1 @ C1
    return StereoCalibration((2048, 800), Camera(K, D1), Camera(K, D2), R, T, np.linalg.inv(T_cw))


def draw_ball(bg: np.ndarray, u: float, v: float, r: float, level: int = 200) -> np.ndarray:
    """Antialiased filled disk at sub-pixel (u, v) via cv2.circle's fractional shift."""
    img = bg.copy()
    s = 4
    cv2.circle(img, (int(round(u * 2**s)), int(round(v * 2**s))), int(round(r * 2**s)), int(level), -1, cv2.LINE_AA, s)
    return img


def write_tiny_flight(folder: Path, n_frames: int = 4, seed: int = 0) -> Path:
    """A 4-frame flight with flat backgrounds and a drawn ball; returns the folder."""
    rng = np.random.default_rng(seed)
    calib = make_rig()
    folder.mkdir(parents=True, exist_ok=True)
    save_calibration(folder / "calibration.yaml", calib)
    W, H = calib.image_size
    bgs = []
    for cam in ("left", "right"):
        bg = np.full((H, W), 60, np.uint8)
        cv2.rectangle(bg, (300, 200), (700, 500), 110, -1)
        bg = np.clip(bg + rng.normal(0, 1.5, bg.shape), 0, 255).astype(np.uint8)
        save_grey_bmp(folder / f"background_{cam}.bmp", bg)
        bgs.append(bg)
    (folder / "left").mkdir(exist_ok=True)
    (folder / "right").mkdir(exist_ok=True)
    offsets = ["frame,camera,x_offset,y_offset"]
    truth = ["frame,t,x,y,z,left_u,left_v,right_u,right_v"]
    fps = 110.0
    for f in range(n_frames):
        Xw = np.array([1.2 - 0.03 * f, 0.0, 1.0 + 0.01 * f])
        Xl = calib.world_to_left(Xw)[0]
        uvs = [calib.left.project(Xl)[0], calib.right.project(calib.left_to_right(Xl))[0]]
        for cam, uv, bg, Xc in (("left", uvs[0], bgs[0], Xl), ("right", uvs[1], bgs[1], calib.left_to_right(Xl)[0])):
            x0 = int(np.clip(round(uv[0]) - 150, 0, W - 300))
            y0 = int(np.clip(round(uv[1]) - 150, 0, H - 300))
            r = 1400.0 * 0.0335 / Xc[2]
            frame_img = bg.copy()
            frame_img = draw_ball(frame_img, uv[0], uv[1], r)
            sub = frame_img[y0 : y0 + 300, x0 : x0 + 300]
            save_grey_bmp(folder / cam / f"{f:06d}.bmp", sub)
            offsets.append(f"{f},{cam},{x0},{y0}")
        truth.append(f"{f},{f / fps:.9g},{Xw[0]:.9g},{Xw[1]:.9g},{Xw[2]:.9g},{uvs[0][0]:.9g},{uvs[0][1]:.9g},{uvs[1][0]:.9g},{uvs[1][1]:.9g}")
    (folder / "offsets.csv").write_text("\n".join(offsets) + "\n")
    (folder / "truth.csv").write_text("\n".join(truth) + "\n")
    (folder / "flight.toml").write_text(f'fps = {fps}\nball_radius_m = 0.0335\ncalibration = "calibration.yaml"\nframes = {n_frames}\n')
    return folder


@pytest.fixture
def rig() -> StereoCalibration:
    return make_rig()


@pytest.fixture
def tiny_flight(tmp_path) -> Path:
    return write_tiny_flight(tmp_path / "tiny")
