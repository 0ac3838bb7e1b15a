"""Ball flight physics: RK4 with gravity, quadratic drag and Magnus lift; launch sampling.

The throws imitate the thesis's coil-based throwing device (thesis 3.1, [PMB13] in 2.4):
a tennis ball launched at about 5.3 m/s and 42 degrees over about 2.5 m towards the catching
robot, with backspin. World frame: metres, right-handed, z up, origin at the robot's base;
the throw flies along -x.

Model (per unit mass)::

    a = g + (-k_d |v| v) + k_l C_L |v|^2 (w_hat x v_hat)
    k_d = rho Cd A / (2 m),  k_l = rho A / (2 m),  C_L = 1 / (2 + |v| / (r |w|))

with A = pi r^2 the ball's cross-section. The spin is constant over the flight (a tennis
ball loses a few percent of its spin in under a second).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from throwcli import config

# --- tennis ball and air: the same ball and air as the rest of throwcli (config) -------------
BALL_MASS_KG = config.BALL_MASS_KG
BALL_RADIUS_M = config.BALL_RADIUS_M
DRAG_COEFFICIENT = config.BALL_DRAG_COEFFICIENT
AIR_DENSITY = config.AIR_DENSITY_KG_M3
GRAVITY = config.GRAVITY_M_S2

# --- launch distribution (thesis 3.1: coil-based throwing device) ------------------------
LAUNCH_POINT = (2.5, 0.0, 0.8)  # m, world; 2.5 m in front of the robot base
LAUNCH_SPEED = 5.3  # m/s
LAUNCH_ELEVATION_DEG = 42.0
LAUNCH_AZIMUTH_DEG = 180.0  # towards -x, i.e. towards the robot
LAUNCH_SPIN_RPM = 1000.0  # backspin
#: 1-sigma throw-to-throw variation of the device
SPEED_SIGMA_REL = 0.015
ANGLE_SIGMA_DEG = 0.7
SPIN_SIGMA_REL = 0.06
SPIN_AXIS_SIGMA_DEG = 5.0  # tilt of the backspin axis out of the horizontal
POINT_SIGMA_M = 0.01

#: RK4 steps per frame interval (at 110 FPS: 0.45 ms steps, error far below 1 um)
DEFAULT_SUBSTEPS = 20


@dataclass(frozen=True)
class Launch:
    """Initial state of one throw (world frame).

    Attributes
    ----------
    p0 : (3,) launch position, m
    v0 : (3,) launch velocity, m/s
    spin : (3,) angular velocity, rad/s (direction = axis, right-hand rule)
    """

    p0: np.ndarray
    v0: np.ndarray
    spin: np.ndarray


def launch_from_angles(p0, speed: float, elevation_deg: float, azimuth_deg: float, spin_rpm: float, axis_tilt_deg: float = 0.0) -> Launch:
    """Build a :class:`Launch` from speed, elevation, azimuth (0 = +x, 180 = -x) and backspin.

    Backspin: the axis is horizontal and perpendicular to the flight, oriented so that the
    Magnus force points up (``w ~ v_horizontal x z``); ``axis_tilt_deg`` rotates it about the
    flight direction (sidespin component).
    """
    el = np.deg2rad(elevation_deg)
    az = np.deg2rad(azimuth_deg)
    d_h = np.array([np.cos(az), np.sin(az), 0.0])
    v0 = speed * np.array([np.cos(el) * d_h[0], np.cos(el) * d_h[1], np.sin(el)])
    axis = np.cross(d_h, np.array([0.0, 0.0, 1.0]))
    tilt = np.deg2rad(axis_tilt_deg)
    axis = np.cos(tilt) * axis + np.sin(tilt) * np.array([0.0, 0.0, 1.0])
    omega = spin_rpm * 2.0 * np.pi / 60.0
    return Launch(np.asarray(p0, dtype=np.float64).copy(), v0, omega * axis / np.linalg.norm(axis))


def nominal_launch() -> Launch:
    """The device's nominal throw (no variation)."""
    return launch_from_angles(LAUNCH_POINT, LAUNCH_SPEED, LAUNCH_ELEVATION_DEG, LAUNCH_AZIMUTH_DEG, LAUNCH_SPIN_RPM)


def sample_launch(rng: np.random.Generator) -> Launch:
    """Draw one throw from the device's launch distribution.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (e.g. ``Generator(PCG64(seed))``); draws a fixed number of
        variates, so the stream position after the call does not depend on the values.

    Returns
    -------
    Launch
        Speed +-1.5 %, elevation and azimuth +-0.7 deg, spin +-6 %, spin-axis tilt +-5 deg,
        launch point +-1 cm (all 1-sigma Gaussian) around :func:`nominal_launch`.
    """
    z = rng.standard_normal(8)
    p0 = np.asarray(LAUNCH_POINT, dtype=np.float64) + POINT_SIGMA_M * z[0:3]
    return launch_from_angles(
        p0,
        LAUNCH_SPEED * (1.0 + SPEED_SIGMA_REL * z[3]),
        LAUNCH_ELEVATION_DEG + ANGLE_SIGMA_DEG * z[4],
        LAUNCH_AZIMUTH_DEG + ANGLE_SIGMA_DEG * z[5],
        LAUNCH_SPIN_RPM * (1.0 + SPIN_SIGMA_REL * z[6]),
        SPIN_AXIS_SIGMA_DEG * z[7],
    )


def drag_constant(cd: float = DRAG_COEFFICIENT) -> float:
    """k_d = rho Cd A / (2 m) in 1/m."""
    return AIR_DENSITY * cd * np.pi * BALL_RADIUS_M**2 / (2.0 * BALL_MASS_KG)


def lift_constant() -> float:
    """k_l = rho A / (2 m) in 1/m (multiplied by C_L at run time)."""
    return AIR_DENSITY * np.pi * BALL_RADIUS_M**2 / (2.0 * BALL_MASS_KG)


def simulate_states(
    p0, v0, spin_vec, fps: float, n_frames: int, drag: bool = True, magnus: bool = True, substeps: int = DEFAULT_SUBSTEPS
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities at ``t = k / fps``, k = 0..n_frames-1 (see :func:`simulate_trajectory`)."""
    p0 = np.asarray(p0, dtype=np.float64).ravel()
    v0 = np.asarray(v0, dtype=np.float64).ravel()
    w = np.asarray(spin_vec, dtype=np.float64).ravel()
    if p0.size != 3 or v0.size != 3 or w.size != 3:
        raise ValueError("p0, v0 and spin_vec must have 3 elements")
    if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(v0)) and np.all(np.isfinite(w))):
        raise ValueError("p0, v0 and spin_vec must be finite")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    n_frames = int(n_frames)
    substeps = int(substeps)
    if n_frames < 0 or substeps < 1:
        raise ValueError("n_frames must be >= 0 and substeps >= 1")
    kd = drag_constant() if drag else 0.0
    kl = lift_constant() if magnus else 0.0
    pos = np.empty((n_frames, 3), dtype=np.float64)
    vel = np.empty((n_frames, 3), dtype=np.float64)
    _integrate(p0, v0, w, GRAVITY, kd, kl, BALL_RADIUS_M, 1.0 / float(fps), substeps, pos, vel)
    return pos, vel


def simulate_trajectory(
    p0, v0, spin_vec, fps: float, n_frames: int, drag: bool = True, magnus: bool = True, substeps: int = DEFAULT_SUBSTEPS
) -> np.ndarray:
    """Integrate one ball flight and sample it at the camera rate.

    Parameters
    ----------
    p0, v0 : (3,) array_like
        Initial position (m) and velocity (m/s), world frame (z up).
    spin_vec : (3,) array_like
        Angular velocity, rad/s (constant over the flight).
    fps : float
        Sample rate; sample k is at ``t = k / fps``.
    n_frames : int
        Number of samples (the first is ``p0``).
    drag, magnus : bool
        Switch quadratic drag and Magnus lift on or off (gravity is always on).
    substeps : int
        RK4 steps per sample interval.

    Returns
    -------
    (n_frames, 3) float64
        Positions, world metres.
    """
    return simulate_states(p0, v0, spin_vec, fps, n_frames, drag, magnus, substeps)[0]


@njit(cache=True)
def _accel(vx, vy, vz, wx, wy, wz, g, kd, kl, radius):
    """Gravity + quadratic drag + Magnus lift (see the module docstring)."""
    speed = np.sqrt(vx * vx + vy * vy + vz * vz)
    ax = -kd * speed * vx
    ay = -kd * speed * vy
    az = -g - kd * speed * vz
    wn = np.sqrt(wx * wx + wy * wy + wz * wz)
    if kl > 0.0 and wn > 0.0 and speed > 0.0:
        cl = 1.0 / (2.0 + speed / (radius * wn))
        # |v|^2 (w_hat x v_hat) = |v| (w_hat x v)
        s = kl * cl * speed / wn
        ax += s * (wy * vz - wz * vy)
        ay += s * (wz * vx - wx * vz)
        az += s * (wx * vy - wy * vx)
    return ax, ay, az


@njit(cache=True)
def _integrate(p0, v0, w, g, kd, kl, radius, dt_frame, substeps, pos, vel):
    """Classic fourth-order Runge-Kutta of the ball's state, sampled every frame."""
    px, py, pz = p0[0], p0[1], p0[2]
    vx, vy, vz = v0[0], v0[1], v0[2]
    wx, wy, wz = w[0], w[1], w[2]
    h = dt_frame / substeps
    for k in range(pos.shape[0]):
        pos[k, 0] = px
        pos[k, 1] = py
        pos[k, 2] = pz
        vel[k, 0] = vx
        vel[k, 1] = vy
        vel[k, 2] = vz
        if k == pos.shape[0] - 1:
            break
        for _ in range(substeps):
            a1x, a1y, a1z = _accel(vx, vy, vz, wx, wy, wz, g, kd, kl, radius)
            v2x = vx + 0.5 * h * a1x
            v2y = vy + 0.5 * h * a1y
            v2z = vz + 0.5 * h * a1z
            a2x, a2y, a2z = _accel(v2x, v2y, v2z, wx, wy, wz, g, kd, kl, radius)
            v3x = vx + 0.5 * h * a2x
            v3y = vy + 0.5 * h * a2y
            v3z = vz + 0.5 * h * a2z
            a3x, a3y, a3z = _accel(v3x, v3y, v3z, wx, wy, wz, g, kd, kl, radius)
            v4x = vx + h * a3x
            v4y = vy + h * a3y
            v4z = vz + h * a3z
            a4x, a4y, a4z = _accel(v4x, v4y, v4z, wx, wy, wz, g, kd, kl, radius)
            # position derivative is the velocity at each RK stage
            px += h / 6.0 * (vx + 2.0 * v2x + 2.0 * v3x + v4x)
            py += h / 6.0 * (vy + 2.0 * v2y + 2.0 * v3y + v4y)
            pz += h / 6.0 * (vz + 2.0 * v2z + 2.0 * v3z + v4z)
            vx += h / 6.0 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x)
            vy += h / 6.0 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y)
            vz += h / 6.0 * (a1z + 2.0 * a2z + 2.0 * a3z + a4z)
