"""Procedural lab scene behind the flight, ray-cast through each camera's lens.

The room is a box (back wall behind the throwing device, two side walls, floor, ceiling).
Its walls carry a deterministic clutter of shelves, boxes, book rows, posters, round objects,
pipes and cables (``clutter=True``), or a plain painted wall (``clutter=False``), lit by the
rig's floodlights. Because the scene is 3-D, the left and right backgrounds show the same
objects from the two viewpoints, and every frame of a flight shows exactly the background
image's scene (with fresh sensor noise and gain; thesis 3.4 subtracts one from the other).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from throwcli.camera import undistort_point
from throwcli.simulate.noise import uniform4, value_noise2

# room (world m): back wall x = ROOM_BACK, side walls y = +-ROOM_HALF_WIDTH, ceiling height
ROOM_BACK = 4.3
ROOM_FRONT = -2.0
ROOM_HALF_WIDTH = 2.6
ROOM_HEIGHT = 3.0

# surfaces
BACK, LEFT_WALL, RIGHT_WALL, FLOOR, CEILING = 0, 1, 2, 3, 4
# primitive types
RECT, DISC, LINE, RING, STRIPES = 0, 1, 2, 3, 4
N_COLS = 16  # surf, type, a0, b0, a1, b1, value, p1..p5, bbox(amin, amax, bmin, bmax)

#: surface paint (grey level at unit illumination) and texture amplitude, plain / clutter
PAINT = {
    False: ((120.0, 0.015), (112.0, 0.015), (112.0, 0.015), (84.0, 0.02), (140.0, 0.01)),
    True: ((108.0, 0.06), (100.0, 0.06), (100.0, 0.06), (76.0, 0.10), (136.0, 0.03)),
}
AMBIENT = 0.55  # room light not from the floodlights
LIGHT_GAIN = 0.9  # floodlight irradiance at 2 m, relative to the ambient level
LIGHT_REF_M = 2.0


def ray_map(camera, image_size: tuple[int, int]) -> np.ndarray:
    """Normalised ray (x, y) of every pixel centre, undistorted through the camera model.

    Parameters
    ----------
    camera : throwcli.camera.Camera
    image_size : (width, height)

    Returns
    -------
    (height, width, 2) float64
        Ray direction ``(x, y, 1)`` in the camera frame per pixel.
    """
    w, h = int(image_size[0]), int(image_size[1])
    out = np.empty((h, w, 2), dtype=np.float64)
    _ray_map(camera.K, camera.dist14, camera.tilt, camera.tilt_inv, out)
    return out


@njit(cache=True, parallel=True)
def _ray_map(K, d, tilt, tilt_inv, out):
    """Per-pixel inverse of the lens model (Bouguet's ``normalize``, thesis 3.8.1)."""
    for v in prange(out.shape[0]):
        for u in range(out.shape[1]):
            x, y = undistort_point(float(u), float(v), K, d, tilt, tilt_inv)
            out[v, u, 0] = x
            out[v, u, 1] = y


def build_primitives(seed: int, clutter: bool) -> np.ndarray:
    """The scene's objects as a table of painted primitives (deterministic for a seed).

    Returns
    -------
    (n, 16) float64
        One row per primitive in painter's order (later rows cover earlier ones); columns
        documented in the module constants.
    """
    rows: list[list[float]] = []
    if not clutter:
        return np.zeros((0, N_COLS), dtype=np.float64)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0x5CE9E])))

    def add(surf, typ, a0, b0, a1, b1, value, p1=0.0, p2=0.0, p3=0.0, p4=1.0, p5=0.0):
        rows.append([surf, typ, a0, b0, a1, b1, value, p1, p2, p3, p4, p5, 0.0, 0.0, 0.0, 0.0])

    W = ROOM_HALF_WIDTH
    # back wall: a = y, b = z. Large panels / posters first.
    for _ in range(10):
        a0 = rng.uniform(-W, W - 0.4)
        b0 = rng.uniform(0.3, 2.4)
        add(BACK, RECT, a0, b0, a0 + rng.uniform(0.3, 1.0), b0 + rng.uniform(0.25, 0.8),
            rng.uniform(60, 220), rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(0.0, 0.15), rng.uniform(8, 40), 0.01)
    # shelving: boards with book rows and boxes standing on them
    for shelf_b in (0.75, 1.15, 1.55, 1.95, 2.35):
        a_lo, a_hi = rng.uniform(-W, -1.2), rng.uniform(0.4, W)
        board = rng.uniform(50, 90)
        a = a_lo
        while a < a_hi - 0.1:
            kind = rng.integers(0, 3)
            wid = rng.uniform(0.12, 0.55)
            hgt = rng.uniform(0.12, 0.34)
            if kind == 0:  # a row of books
                add(BACK, STRIPES, a, shelf_b, a + wid, shelf_b + hgt, rng.uniform(80, 200), rng.uniform(0.02, 0.05), rng.uniform(0.5, 0.9))
            elif kind == 1:  # a box with a label
                v = rng.uniform(70, 230)
                add(BACK, RECT, a, shelf_b, a + wid, shelf_b + hgt, v, rng.uniform(-60, 60), rng.uniform(-80, 80), rng.uniform(0.02, 0.12), rng.uniform(20, 80), 0.006)
                if rng.random() < 0.6:
                    la = a + wid * rng.uniform(0.15, 0.4)
                    lb = shelf_b + hgt * rng.uniform(0.3, 0.55)
                    add(BACK, RECT, la, lb, la + wid * 0.35, lb + hgt * 0.25, 255.0 - v * 0.5, 0.0, 0.0, 0.0, 1.0, 0.0)
            else:  # round things: balls, tins seen end-on, a bin
                rad = min(wid, hgt) * rng.uniform(0.35, 0.5)
                add(BACK, DISC, a + wid / 2, shelf_b + rad, rad, 0.0, rng.uniform(80, 240), rng.uniform(0.2, 0.6), 0.0, rng.uniform(0.0, 0.1), rng.uniform(20, 60))
            a += wid + rng.uniform(0.0, 0.08)
        add(BACK, RECT, a_lo - 0.03, shelf_b - 0.035, a_hi + 0.03, shelf_b, board, 0.0, 0.0, 0.05, 60.0, 0.0)
    # uprights of the shelving, pipes and cables
    for _ in range(5):
        a0 = rng.uniform(-W, W)
        add(BACK, RECT, a0, 0.0, a0 + 0.04, ROOM_HEIGHT, rng.uniform(40, 200), 0.0, 0.0, 0.0, 1.0, 0.0)
    for _ in range(8):
        add(BACK, LINE, rng.uniform(-W, W), rng.uniform(0.3, 2.9), rng.uniform(-W, W), rng.uniform(0.3, 2.9),
            rng.uniform(20, 240), rng.uniform(0.006, 0.025))
    # clock / round signs
    for _ in range(3):
        ca, cb, rad = rng.uniform(-W, W), rng.uniform(1.0, 2.7), rng.uniform(0.08, 0.2)
        add(BACK, DISC, ca, cb, rad, 0.0, rng.uniform(180, 240), 0.05, 0.0, 0.02, 30.0)
        add(BACK, RING, ca, cb, rad, 0.0, rng.uniform(20, 60), rad * 0.12)
    # side walls: a = x, b = z; cupboards, posters, a door frame
    for surf in (LEFT_WALL, RIGHT_WALL):
        for _ in range(9):
            a0 = rng.uniform(ROOM_FRONT, ROOM_BACK - 0.4)
            b0 = rng.uniform(0.0, 2.4)
            add(surf, RECT, a0, b0, a0 + rng.uniform(0.2, 1.2), b0 + rng.uniform(0.2, 1.0),
                rng.uniform(50, 230), rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(0.0, 0.15), rng.uniform(10, 50), 0.01)
        for _ in range(3):
            add(surf, DISC, rng.uniform(0.0, ROOM_BACK), rng.uniform(0.6, 2.4), rng.uniform(0.05, 0.18), 0.0,
                rng.uniform(60, 240), rng.uniform(0.2, 0.6), 0.0, 0.05, 30.0)
        for _ in range(3):
            add(surf, LINE, rng.uniform(ROOM_FRONT, ROOM_BACK), rng.uniform(0.2, 2.9), rng.uniform(ROOM_FRONT, ROOM_BACK),
                rng.uniform(0.2, 2.9), rng.uniform(20, 240), rng.uniform(0.008, 0.03))
    # floor: a = x, b = y; a cable and a few boxes' footprints
    for _ in range(4):
        a0, b0 = rng.uniform(0.5, ROOM_BACK - 0.5), rng.uniform(-W, W - 0.5)
        add(FLOOR, RECT, a0, b0, a0 + rng.uniform(0.2, 0.6), b0 + rng.uniform(0.2, 0.6), rng.uniform(40, 200), 0.0, 0.0, 0.1, 20.0, 0.01)
    add(FLOOR, LINE, 0.2, -1.5, ROOM_BACK, 1.8, 30.0, 0.015)
    prim = np.array(rows, dtype=np.float64)
    _bounding_boxes(prim)
    return prim


def _bounding_boxes(prim: np.ndarray) -> None:
    for row in prim:
        typ = int(row[1])
        a0, b0, a1, b1 = row[2:6]
        if typ in (RECT, STRIPES):
            row[12:16] = (min(a0, a1), max(a0, a1), min(b0, b1), max(b0, b1))
        elif typ in (DISC, RING):
            r = a1 + (row[7] if typ == RING else 0.0)
            row[12:16] = (a0 - r, a0 + r, b0 - r, b0 + r)
        else:
            hw = row[7]
            row[12:16] = (min(a0, a1) - hw, max(a0, a1) + hw, min(b0, b1) - hw, max(b0, b1) + hw)


def render_scene(rays: np.ndarray, world_from_cam: np.ndarray, primitives: np.ndarray, clutter: bool,
                 lights: np.ndarray, light_power: np.ndarray, seed: int) -> np.ndarray:
    """The noise-free background radiance of one camera (grey levels, float32, unclipped).

    Parameters
    ----------
    rays : (H, W, 2) float64
        :func:`ray_map` of the camera.
    world_from_cam : (4, 4)
        The camera's pose.
    primitives : (n, 16) float64
        :func:`build_primitives`.
    clutter : bool
        Paint set (textured lab or plain walls).
    lights : (L, 3), light_power : (L,)
        Floodlights, world frame.
    seed : int
        Texture seed.
    """
    paint = np.array(PAINT[bool(clutter)], dtype=np.float64)
    out = np.empty(rays.shape[:2], dtype=np.float32)
    room = np.array([ROOM_BACK, ROOM_FRONT, ROOM_HALF_WIDTH, ROOM_HEIGHT], dtype=np.float64)
    light = np.array([AMBIENT, LIGHT_GAIN, LIGHT_REF_M], dtype=np.float64)
    _render_scene(rays, np.ascontiguousarray(world_from_cam, dtype=np.float64), np.ascontiguousarray(primitives),
                  paint, room, np.ascontiguousarray(lights, dtype=np.float64), np.ascontiguousarray(light_power, dtype=np.float64),
                  light, int(seed) & 0x7FFFFFFF, bool(clutter), out)
    return out


@njit(cache=True)
def _fbm2(key, a, b, scale):
    """Three octaves of value noise, zero mean, amplitude about 1."""
    s = 0.0
    amp = 1.0
    f = scale
    for o in range(3):
        s += amp * (value_noise2(key + o, a * f, b * f) - 0.5)
        amp *= 0.5
        f *= 2.0
    return 1.15 * s


@njit(cache=True)
def _paint_primitive(p, a, b, cur, key):
    """Colour of primitive row ``p`` at surface point (a, b), or ``cur`` where it is absent."""
    typ = int(p[1])
    a0 = p[2]
    b0 = p[3]
    a1 = p[4]
    b1 = p[5]
    v = p[6]
    if typ == RECT:
        border = p[11]
        val = v + p[7] * (a - a0) + p[8] * (b - b0)
        if p[9] > 0.0:
            val *= 1.0 + p[9] * _fbm2(key, a, b, p[10])
        if border > 0.0 and (a - a0 < border or a1 - a < border or b - b0 < border or b1 - b < border):
            val *= 0.55
        return val
    if typ == STRIPES:
        k = int(np.floor((a - a0) / p[7]))
        u = uniform4(key, k, int(p[6] * 7.0), 17)
        top = b0 + (b1 - b0) * (0.7 + 0.3 * uniform4(key, k, 3, 19))
        if b > top:
            return cur
        return v * (1.0 - p[8] + 2.0 * p[8] * u)
    if typ == DISC:
        dx = a - a0
        dy = b - b0
        rho2 = (dx * dx + dy * dy) / (a1 * a1)
        if rho2 > 1.0:
            return cur
        # a lit sphere or cylinder end: darker towards the rim, brighter towards the light
        val = v * (1.0 - p[7] * rho2 + 0.25 * p[7] * dy / a1)
        if p[9] > 0.0:
            val *= 1.0 + p[9] * _fbm2(key + 5, a, b, p[10])
        return val
    if typ == RING:
        dx = a - a0
        dy = b - b0
        rr = np.sqrt(dx * dx + dy * dy)
        if abs(rr - a1) > 0.5 * p[7]:
            return cur
        return v
    # LINE: distance to the segment
    ex = a1 - a0
    ey = b1 - b0
    L2 = ex * ex + ey * ey
    t = 0.0
    if L2 > 0.0:
        t = ((a - a0) * ex + (b - b0) * ey) / L2
        t = min(1.0, max(0.0, t))
    qx = a0 + t * ex - a
    qy = b0 + t * ey - b
    if qx * qx + qy * qy > 0.25 * p[7] * p[7]:
        return cur
    return v


@njit(cache=True, parallel=True)
def _render_scene(rays, M, prim, paint, room, lights, power, light, key, clutter, out):
    """Ray-cast the room per pixel: nearest wall, its painted primitives, floodlight shading."""
    H = rays.shape[0]
    W = rays.shape[1]
    cx = M[0, 3]
    cy = M[1, 3]
    cz = M[2, 3]
    back = room[0]
    front = room[1]
    half = room[2]
    ceil = room[3]
    for v in prange(H):
        for u in range(W):
            rx = rays[v, u, 0]
            ry = rays[v, u, 1]
            dx = M[0, 0] * rx + M[0, 1] * ry + M[0, 2]
            dy = M[1, 0] * rx + M[1, 1] * ry + M[1, 2]
            dz = M[2, 0] * rx + M[2, 1] * ry + M[2, 2]
            # exit face of the (convex) room box: smallest positive ray parameter
            t = 1e30
            surf = -1
            if dx > 1e-12:
                tt = (back - cx) / dx
                if tt < t:
                    t = tt
                    surf = BACK
            elif dx < -1e-12:
                tt = (front - cx) / dx
                if tt < t:
                    t = tt
                    surf = BACK  # the wall behind the rig is never in view; paint it alike
            if dy > 1e-12:
                tt = (half - cy) / dy
                if tt < t:
                    t = tt
                    surf = LEFT_WALL
            elif dy < -1e-12:
                tt = (-half - cy) / dy
                if tt < t:
                    t = tt
                    surf = RIGHT_WALL
            if dz > 1e-12:
                tt = (ceil - cz) / dz
                if tt < t:
                    t = tt
                    surf = CEILING
            elif dz < -1e-12:
                tt = (0.0 - cz) / dz
                if tt < t:
                    t = tt
                    surf = FLOOR
            px = cx + t * dx
            py = cy + t * dy
            pz = cz + t * dz
            if surf == BACK:
                a = py
                b = pz
                nx, ny, nz = -1.0, 0.0, 0.0
            elif surf == LEFT_WALL:
                a = px
                b = pz
                nx, ny, nz = 0.0, -1.0, 0.0
            elif surf == RIGHT_WALL:
                a = px
                b = pz
                nx, ny, nz = 0.0, 1.0, 0.0
            elif surf == FLOOR:
                a = px
                b = py
                nx, ny, nz = 0.0, 0.0, 1.0
            else:
                a = px
                b = py
                nx, ny, nz = 0.0, 0.0, -1.0
            val = paint[surf, 0] * (1.0 + paint[surf, 1] * _fbm2(key + 31 * surf, a, b, 3.0))
            if surf == FLOOR:
                # tiles with grout lines
                fa = a / 0.5 - np.floor(a / 0.5)
                fb = b / 0.5 - np.floor(b / 0.5)
                if fa < 0.02 or fb < 0.02:
                    val *= 0.6 if clutter else 0.93
            elif surf == CEILING:
                fa = a / 0.6 - np.floor(a / 0.6)
                fb = b / 0.6 - np.floor(b / 0.6)
                if fa < 0.015 or fb < 0.015:
                    val *= 0.8 if clutter else 0.95
            for i in range(prim.shape[0]):
                if int(prim[i, 0]) != surf:
                    continue
                if a < prim[i, 12] or a > prim[i, 13] or b < prim[i, 14] or b > prim[i, 15]:
                    continue
                val = _paint_primitive(prim[i], a, b, val, key + 101 + i)
            # ambient plus floodlights (Lambert on the wall, inverse-square falloff)
            e = light[0]
            for k in range(lights.shape[0]):
                lx = lights[k, 0] - px
                ly = lights[k, 1] - py
                lz = lights[k, 2] - pz
                d2 = lx * lx + ly * ly + lz * lz
                cosang = (lx * nx + ly * ny + lz * nz) / np.sqrt(d2)
                if cosang > 0.0:
                    e += light[1] * power[k] * cosang * light[2] * light[2] / d2
            # mild lens vignetting
            vig = 1.0 - 0.18 * (rx * rx + ry * ry)
            out[v, u] = val * e * vig / (light[0] + light[1])
