"""Ray-cast tennis ball rendering inside one cropped subimage, plus the sensor model.

Per pixel of the ball's bounding box (never the full frame) the pixel's ray comes from the
camera's undistortion map (bilinear between pixel centres for sub-pixel samples), hits the
ball sphere at each of several sub-exposure positions (motion blur), and is shaded by the
rig's floodlights: ambient + Lambert + a Blinn-Phong highlight with inverse-square falloff,
so the ball brightens and its highlight grows as it approaches the cameras and lights (the
reason for the thesis's light profile, 4.3). The felt has fuzzy 3-D value noise and the
curved seam, both fixed to the ball's body frame and rotating with its spin. Pixels near
the silhouette get their coverage from 4x4 sub-rays and one shading sample; others take one
sample per exposure step.

The sensor adds Gaussian noise (variance growing with the signal) and a per-frame gain.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from throwcli.simulate.noise import gauss4, value_noise3

# --- ball appearance -----------------------------------------------------------------------
FELT_ALBEDO = 0.62  # optic-yellow felt as a monochrome sensor sees it (grey 255 = 1)
SEAM_ALBEDO = 0.85  # the lighter rubber seam
SEAM_HALF_WIDTH = 0.055  # on the unit sphere (about 1.8 mm on the ball)
SEAM_B = 0.28  # seam curve shape (a + b = 1, see seam_curve)
FELT_TEXTURE = 0.12  # relative amplitude of the fuzzy felt noise
#: light_power is normalised to sum 1, so DIFFUSE / SPECULAR are the floodlights' total at LIGHT_REF_M
AMBIENT = 0.75
DIFFUSE = 0.60
SPECULAR = 0.90  # felt: broad and weak, but it saturates close to the lights
SHININESS = 10.0
#: felt fibres scatter light round the limb: wrap lighting, (n.l + w) / (1 + w), keeps the rim
#: of a tennis ball bright against the room instead of Lambert's black limb
FELT_WRAP = 0.8
LIGHT_REF_M = 1.6
EXPOSURE_S = 0.0012  # shutter time (motion blur)
BLUR_STEPS = 5
SUPERSAMPLE = 4  # per axis, near the silhouette only
#: sensor: noise variance = NOISE_SIGMA^2 + NOISE_SHOT * grey level
NOISE_SIGMA = 2.0
NOISE_SHOT = 0.02
OPTICS_BLUR_SIGMA = 0.6  # px, lens/sensor point spread (Gaussian)

N_SEAM = 64


def seam_curve(n: int = N_SEAM, b: float = SEAM_B) -> np.ndarray:
    """Closed tennis-ball seam on the unit sphere, (n, 3) points.

    ``x = a cos t + b cos 3t, y = a sin t - b sin 3t, z = 2 sqrt(ab) sin 2t`` with
    ``a + b = 1`` lies exactly on the unit sphere and splits it into two congruent halves.
    """
    a = 1.0 - b
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    pts = np.stack([a * np.cos(t) + b * np.cos(3 * t), a * np.sin(t) - b * np.sin(3 * t), 2.0 * np.sqrt(a * b) * np.sin(2 * t)], axis=1)
    return pts / np.linalg.norm(pts, axis=1, keepdims=True)


def material_params() -> np.ndarray:
    """The shading constants as the array the kernel reads."""
    return np.array(
        [AMBIENT, DIFFUSE, SPECULAR, SHININESS, FELT_ALBEDO, SEAM_ALBEDO, SEAM_HALF_WIDTH, FELT_TEXTURE, LIGHT_REF_M, FELT_WRAP],
        dtype=np.float64,
    )


class RenderWorkspace:
    """Buffers reused for every frame of a flight (no per-frame allocation in the loop).

    Parameters
    ----------
    size : int
        Subimage edge length (300).
    blur_steps : int
        Sub-exposure positions per frame.
    """

    def __init__(self, size: int = 300, blur_steps: int = BLUR_STEPS):
        self.size = int(size)
        self.delta = np.zeros((size, size), dtype=np.float32)
        self.delta_blur = np.zeros((size, size), dtype=np.float32)
        self.alpha = np.zeros((size, size), dtype=np.float32)
        self.radiance = np.zeros((size, size), dtype=np.float32)
        self.image = np.zeros((size, size), dtype=np.uint8)
        self.centres = np.zeros((blur_steps, 3), dtype=np.float64)
        self.rots = np.zeros((blur_steps, 3, 3), dtype=np.float64)
        self.box = np.zeros(4, dtype=np.int64)


def render_ball(ws: RenderWorkspace, rays: np.ndarray, scene: np.ndarray, x_off: int, y_off: int,
                centres_cam: np.ndarray, rots_cam_to_body: np.ndarray, lights_cam: np.ndarray, light_power: np.ndarray,
                radius_m: float, box: np.ndarray, seam: np.ndarray, params: np.ndarray, supersample: int = SUPERSAMPLE) -> None:
    """Render the ball's contribution into ``ws.delta`` (ball minus scene, exposure mean) and ``ws.alpha``.

    Parameters
    ----------
    ws : RenderWorkspace
    rays : (H, W, 2) float64
        The camera's undistortion map (:func:`throwcli.simulate.scene.ray_map`).
    scene : (H, W) float32
        Noise-free background radiance of the full frame (before optical blur).
    x_off, y_off : int
        Subimage offset in the full frame.
    centres_cam : (J, 3)
        Ball centre in the camera frame at each sub-exposure instant.
    rots_cam_to_body : (J, 3, 3)
        Rotation taking camera-frame directions into the ball's body frame at each instant.
    lights_cam : (L, 3), light_power : (L,)
        Floodlights in the camera frame.
    radius_m : float
        Ball radius.
    box : (4,) int
        Subimage rows [r0, r1) and columns [c0, c1) that can contain ball pixels.
    seam, params : arrays from :func:`seam_curve` and :func:`material_params`.
    """
    ws.delta.fill(0.0)
    ws.alpha.fill(0.0)
    _render_ball(rays, scene, int(x_off), int(y_off), centres_cam, rots_cam_to_body, lights_cam, light_power,
                 float(radius_m), box, seam, params, int(supersample), ws.delta, ws.alpha)


@njit(cache=True)
def _ray_at(rays, u, v):
    """Bilinear ray (x, y) at a sub-pixel position (the lens map is smooth)."""
    H = rays.shape[0]
    W = rays.shape[1]
    iu = int(np.floor(u))
    iv = int(np.floor(v))
    iu = min(max(iu, 0), W - 2)
    iv = min(max(iv, 0), H - 2)
    fu = u - iu
    fv = v - iv
    x = ((1 - fu) * (1 - fv) * rays[iv, iu, 0] + fu * (1 - fv) * rays[iv, iu + 1, 0]
         + (1 - fu) * fv * rays[iv + 1, iu, 0] + fu * fv * rays[iv + 1, iu + 1, 0])
    y = ((1 - fu) * (1 - fv) * rays[iv, iu, 1] + fu * (1 - fv) * rays[iv, iu + 1, 1]
         + (1 - fu) * fv * rays[iv + 1, iu, 1] + fu * fv * rays[iv + 1, iu + 1, 1])
    return x, y


@njit(cache=True)
def _seam_distance(qx, qy, qz, seam):
    """Chord distance from a unit vector to the seam polyline."""
    best = 1e30
    n = seam.shape[0]
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        ax = seam[i, 0]
        ay = seam[i, 1]
        az = seam[i, 2]
        ex = seam[j, 0] - ax
        ey = seam[j, 1] - ay
        ez = seam[j, 2] - az
        wx = qx - ax
        wy = qy - ay
        wz = qz - az
        # quick reject: the segment is short, compare with its start point first
        d0 = wx * wx + wy * wy + wz * wz
        if d0 > best + 0.02:
            continue
        L2 = ex * ex + ey * ey + ez * ez
        t = (wx * ex + wy * ey + wz * ez) / L2
        t = min(1.0, max(0.0, t))
        dx = wx - t * ex
        dy = wy - t * ey
        dz = wz - t * ez
        d = dx * dx + dy * dy + dz * dz
        if d < best:
            best = d
    return np.sqrt(best)


@njit(cache=True)
def _shade(rx, ry, cx, cy, cz, R, rot, lights, power, params, seam):
    """Hit test and shading of one ray (x, y, 1) against the ball at (cx, cy, cz).

    Returns (hit, grey) with grey on the 0..255 scale before gain and noise.
    """
    # ray r = (rx, ry, 1) * s; nearest hit of |s r - c| = R
    rr = rx * rx + ry * ry + 1.0
    rc = rx * cx + ry * cy + cz
    cc = cx * cx + cy * cy + cz * cz
    disc = rc * rc - rr * (cc - R * R)
    if disc < 0.0:
        return False, 0.0
    s = (rc - np.sqrt(disc)) / rr
    px = s * rx
    py = s * ry
    pz = s
    nx = (px - cx) / R
    ny = (py - cy) / R
    nz = (pz - cz) / R
    # towards the camera
    dist = np.sqrt(px * px + py * py + pz * pz)
    vx = -px / dist
    vy = -py / dist
    vz = -pz / dist
    # body-frame direction for the texture
    qx = rot[0, 0] * nx + rot[0, 1] * ny + rot[0, 2] * nz
    qy = rot[1, 0] * nx + rot[1, 1] * ny + rot[1, 2] * nz
    qz = rot[2, 0] * nx + rot[2, 1] * ny + rot[2, 2] * nz
    fuzz = (value_noise3(7, qx * 9.0 + 20.0, qy * 9.0 + 20.0, qz * 9.0 + 20.0) - 0.5
            + 0.6 * (value_noise3(8, qx * 23.0 + 40.0, qy * 23.0 + 40.0, qz * 23.0 + 40.0) - 0.5)
            + 0.4 * (value_noise3(9, qx * 57.0 + 80.0, qy * 57.0 + 80.0, qz * 57.0 + 80.0) - 0.5))
    albedo = params[4] * (1.0 + params[7] * fuzz)
    ds = _seam_distance(qx, qy, qz, seam)
    hw = params[6]
    if ds < 1.5 * hw:
        # soft-edged seam line
        w = 1.0 if ds < 0.5 * hw else 1.0 - (ds - 0.5 * hw) / hw
        albedo = albedo * (1.0 - w) + params[5] * w
    diffuse = 0.0
    spec = 0.0
    ref2 = params[8] * params[8]
    for k in range(lights.shape[0]):
        lx = lights[k, 0] - px
        ly = lights[k, 1] - py
        lz = lights[k, 2] - pz
        d2 = lx * lx + ly * ly + lz * lz
        inv = 1.0 / np.sqrt(d2)
        lx *= inv
        ly *= inv
        lz *= inv
        ndl = nx * lx + ny * ly + nz * lz
        wrapped = (ndl + params[9]) / (1.0 + params[9])
        if wrapped <= 0.0:
            continue
        fall = power[k] * ref2 / d2
        diffuse += fall * wrapped
        if ndl <= 0.0:
            continue
        hx = lx + vx
        hy = ly + vy
        hz = lz + vz
        hn = np.sqrt(hx * hx + hy * hy + hz * hz)
        ndh = (nx * hx + ny * hy + nz * hz) / hn
        if ndh > 0.0:
            spec += fall * ndh ** params[3]
    grey = 255.0 * (albedo * (params[0] + params[1] * diffuse) + params[2] * spec)
    return True, grey


@njit(cache=True, parallel=True)
def _render_ball(rays, scene, x_off, y_off, centres, rots, lights, power, R, box, seam, params, ss, delta, alpha):
    """Ray-cast the ball sphere per subimage pixel with motion blur and edge supersampling."""
    J = centres.shape[0]
    r0 = box[0]
    r1 = box[1]
    c0 = box[2]
    c1 = box[3]
    inv_ss = 1.0 / ss
    for row in prange(r0, r1):
        v = y_off + row
        for col in range(c0, c1):
            u = x_off + col
            bg = scene[v, u]
            rx = rays[v, u, 0]
            ry = rays[v, u, 1]
            acc = 0.0
            cover = 0.0
            for j in range(J):
                cx = centres[j, 0]
                cy = centres[j, 1]
                cz = centres[j, 2]
                # distance of the sphere centre from the pixel's ray vs the radius, in px
                rr = rx * rx + ry * ry + 1.0
                rc = rx * cx + ry * cy + cz
                cc = cx * cx + cy * cy + cz * cz
                d_perp = np.sqrt(max(cc - rc * rc / rr, 0.0))
                # a pixel spans about |c| / f in metres at the ball; f ~ 1 / ray step
                step = np.sqrt((rays[v, min(u + 1, rays.shape[1] - 1), 0] - rays[v, max(u - 1, 0), 0]) ** 2) * 0.5
                px_m = step * cz
                if d_perp > R + 1.5 * px_m:
                    continue
                if d_perp < R - 1.5 * px_m:
                    hit, g = _shade(rx, ry, cx, cy, cz, R, rots[j], lights, power, params, seam)
                    if hit:
                        acc += g - bg
                        cover += 1.0
                    continue
                # silhouette pixel: coverage from 4x4 sub-rays (cheap hit tests), one shading
                # sample at the mean of the covered sub-rays (inside the convex silhouette)
                sub_cov = 0
                mx = 0.0
                my = 0.0
                hx = 0.0
                hy = 0.0
                for sy in range(ss):
                    for sx in range(ss):
                        su = u - 0.5 + (sx + 0.5) * inv_ss
                        sv = v - 0.5 + (sy + 0.5) * inv_ss
                        qx, qy = _ray_at(rays, su, sv)
                        q_rr = qx * qx + qy * qy + 1.0
                        q_rc = qx * cx + qy * cy + cz
                        if q_rc * q_rc - q_rr * (cc - R * R) >= 0.0:
                            sub_cov += 1
                            mx += qx
                            my += qy
                            hx = qx
                            hy = qy
                if sub_cov == 0:
                    continue
                hit, g = _shade(mx / sub_cov, my / sub_cov, cx, cy, cz, R, rots[j], lights, power, params, seam)
                if not hit:
                    # the mean sub-ray grazes the sphere within rounding: shade a covered one
                    hit, g = _shade(hx, hy, cx, cy, cz, R, rots[j], lights, power, params, seam)
                frac = sub_cov / (ss * ss)
                acc += frac * (g - bg)
                cover += frac
            delta[row, col] = acc / J
            alpha[row, col] = cover / J


@njit(cache=True, parallel=True)
def _expose(radiance, gain, sigma, shot, key, frame, x_off, y_off, out):
    """Sensor: gain, signal-dependent Gaussian noise from a per-pixel hash, 8-bit quantisation."""
    for row in prange(radiance.shape[0]):
        for col in range(radiance.shape[1]):
            s = gain * radiance[row, col]
            if s < 0.0:
                s = 0.0
            n = gauss4(key, frame, x_off + col, y_off + row)
            val = s + np.sqrt(sigma * sigma + shot * s) * n
            val = np.floor(val + 0.5)
            if val < 0.0:
                val = 0.0
            elif val > 255.0:
                val = 255.0
            out[row, col] = np.uint8(val)


def expose(radiance: np.ndarray, gain: float, key: int, frame: int, x_off: int, y_off: int, out: np.ndarray,
           sigma: float = NOISE_SIGMA, shot: float = NOISE_SHOT) -> np.ndarray:
    """Turn a radiance image (grey levels, float32) into an 8-bit frame with sensor noise.

    Parameters
    ----------
    radiance : (h, w) float32
    gain : float
        This exposure's gain (flicker).
    key : int
        Noise stream (flight and camera); ``frame`` selects the exposure, so the same pixel
        gets independent noise in every frame.
    x_off, y_off : int
        Position of ``radiance`` in the full frame (noise is a function of full-frame pixel).
    out : (h, w) uint8
    """
    _expose(np.ascontiguousarray(radiance, dtype=np.float32), float(gain), float(sigma), float(shot),
            int(key) & 0x7FFFFFFFFFFFFFFF, int(frame), int(x_off), int(y_off), out)
    return out
