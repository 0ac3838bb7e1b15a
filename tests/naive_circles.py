"""Plain-numpy references for the circle stages (Hough 3.6, RANSAC 3.7, refinement) and
synthetic test images. Deliberately simple and slow; no Numba, no code shared with the
kernels (the SplitMix64 reference here is an independent copy by design)."""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy import ndimage, optimize

_MASK64 = (1 << 64) - 1


def reference_u64(seed: int, stream: int, counter: int) -> int:
    """Pure-Python ``random_u64(stream_key(seed, stream), counter)`` of ``throwcli.stages.rng``
    (SplitMix64, Steele, Lea, Flood 2014), written independently of the kernels."""

    def mix(z: int) -> int:
        z &= _MASK64
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
        return z ^ (z >> 31)

    g = 0x9E3779B97F4A7C15
    key = mix((seed & _MASK64) + g * (stream + 1))
    return mix(key + g * (counter + 1))


def round_half_up(v):
    return np.floor(np.asarray(v, dtype=np.float64) + 0.5).astype(np.int64)


def midpoint_circle(r: int) -> set[tuple[int, int]]:
    """Offsets of the integer midpoint (Bresenham) circle of radius ``r`` about the origin."""
    pts: set[tuple[int, int]] = set()
    x, y, p = r, 0, 1 - r
    while x >= y:
        for a, b in ((x, y), (y, x)):
            for sa in (1, -1):
                for sb in (1, -1):
                    pts.add((sa * a, sb * b))
        y += 1
        if p < 0:
            p += 2 * y + 1
        else:
            x -= 1
            p += 2 * (y - x) + 1
    return pts


def circle_pixels_ref(cx: float, cy: float, r: float, draw: str = "pythagoras") -> np.ndarray:
    """The circle pixel rule of ``circle_draw`` in vectorised numpy: one pixel per row on the
    arcs where ``|x - cx| >= |y - cy|``, one per column where ``|y - cy| > |x - cx|``.
    Candidate lines span the full ``|d| <= r`` (no band optimisation). Returns (n, 2) [x, y]."""

    def half(d):
        if draw == "trig":
            return r * np.cos(np.arcsin(np.clip(d / r, -1, 1)))
        return np.sqrt(np.maximum(r * r - d * d, 0))

    out = []
    ys = np.arange(math.ceil(cy - r), math.floor(cy + r) + 1)
    ys = ys[r * r - (ys - cy) ** 2 >= 0]
    hy = half(ys - cy)
    xs = np.arange(math.ceil(cx - r), math.floor(cx + r) + 1)
    xs = xs[r * r - (xs - cx) ** 2 >= 0]
    hx = half(xs - cx)
    for sign in (1, -1):
        x = round_half_up(cx + sign * hy)
        keep = np.abs(x - cx) >= np.abs(ys - cy)
        out.append(np.stack([x[keep], ys[keep]], 1))
        y = round_half_up(cy + sign * hx)
        keep = np.abs(y - cy) > np.abs(xs - cx)
        out.append(np.stack([xs[keep], y[keep]], 1))
    allp = np.concatenate(out)
    return np.unique(allp, axis=0)


def hough_accumulator_ref(edges: np.ndarray, rmin: int, rmax: int) -> np.ndarray:
    """Hough space (rmax-rmin+1, h, w): cell (r, y, x) = edge pixels on the midpoint circle
    of radius r about (x, y); centres inside the image only."""
    h, w = edges.shape
    ey, ex = np.nonzero(edges)
    acc = np.zeros((rmax - rmin + 1, h, w), np.int64)
    for k, r in enumerate(range(rmin, rmax + 1)):
        off = np.array(sorted(midpoint_circle(r)))
        cx = (ex[:, None] - off[None, :, 0]).ravel()
        cy = (ey[:, None] - off[None, :, 1]).ravel()
        ok = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        np.add.at(acc[k], (cy[ok], cx[ok]), 1)
    return acc


def circumcircle_ref(p1, p2, p3):
    """Circle through three points by solving the linear system of eqs. 3.7.3-3.7.5."""
    p = np.array([p1, p2, p3], dtype=np.float64)
    a = 2 * (p[1:] - p[0])
    b = (p[1:] ** 2).sum(1) - (p[0] ** 2).sum()
    c = np.linalg.solve(a, b)
    return c[0], c[1], float(np.hypot(*(p[0] - c)))


def random_index_ref(seed: int, stream: int, counter: int, n: int) -> int:
    return ((reference_u64(seed, stream, counter) >> 32) * n) >> 32


def ransac_scores_ref(points, shape, rmin, rmax, trials, seed, inlier_tol, draw, stream=0):
    """Per-trial inlier counts (-1: dropped) by the RANSAC rule, in numpy."""
    h, w = shape
    edge = np.zeros(shape, np.uint8)
    edge[points[:, 1], points[:, 0]] = 1
    k = int(math.floor(inlier_tol + 1e-9))
    mask = cv2.dilate(edge, np.ones((2 * k + 1, 2 * k + 1), np.uint8)) > 0 if k else edge > 0
    rmax = min(rmax, (min(h, w) - 1) / 2.0)
    n = len(points)
    scores = np.full(trials, -1, np.int64)
    for t in range(trials):
        idx = [random_index_ref(seed, stream, 3 * t + j, n) for j in range(3)]
        tri = points[idx].astype(np.float64)
        d = 2 * ((tri[1, 0] - tri[0, 0]) * (tri[2, 1] - tri[0, 1]) - (tri[1, 1] - tri[0, 1]) * (tri[2, 0] - tri[0, 0]))
        if d == 0:
            continue
        cx, cy, r = circumcircle_ref(*tri)
        if r < rmin or r > rmax:
            continue
        pix = circle_pixels_ref(cx, cy, r, draw)
        ok = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
        pix = pix[ok]
        scores[t] = int(mask[pix[:, 1], pix[:, 0]].sum())
    return scores


def lsq_circle_ref(points) -> tuple[float, float, float]:
    """Geometric least-squares circle by scipy.optimize.least_squares."""
    p = np.asarray(points, dtype=np.float64)
    c0 = p.mean(0)
    r0 = np.hypot(*(p - c0).T).mean()

    def res(q):
        return np.hypot(p[:, 0] - q[0], p[:, 1] - q[1]) - q[2]

    sol = optimize.least_squares(res, [c0[0], c0[1], r0], xtol=1e-14, ftol=1e-14, gtol=1e-14)
    return tuple(float(v) for v in sol.x)


# --- synthetic images -------------------------------------------------------------------


def render_disk(h, w, cx, cy, r, fg=200.0, bg=60.0, noise_sigma=0.0, rng=None) -> np.ndarray:
    """A bright antialiased disk (4x4 supersampled coverage) on a dark ground, uint8."""
    ss = 4
    off = (np.arange(ss) + 0.5) / ss - 0.5
    yy, xx = np.mgrid[:h, :w].astype(np.float64)
    cov = np.zeros((h, w))
    for oy in off:
        for ox in off:
            cov += np.hypot(xx + ox - cx, yy + oy - cy) <= r
    img = bg + (fg - bg) * cov / (ss * ss)
    if noise_sigma:
        rng = rng if rng is not None else np.random.default_rng(0)
        img = img + rng.normal(0, noise_sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def canny_points(img: np.ndarray, lo: float = 40, hi: float = 100):
    """Edges as the pipeline makes them, and raster-ordered points [x, y] int32."""
    edges = cv2.Canny(cv2.GaussianBlur(img, (3, 3), 0), lo, hi, L2gradient=True)
    pts = np.ascontiguousarray(np.argwhere(edges)[:, ::-1], dtype=np.int32)
    return edges, pts


def is_closed_8_curve(pix: np.ndarray) -> tuple[bool, int, int]:
    """(no duplicates, 8-connected components of the curve, 4-connected components of its
    complement in a padded box): a closed digital curve has 1 and 2."""
    unique = len({tuple(p) for p in pix.tolist()}) == len(pix)
    x0, y0 = pix.min(0) - 2
    ww, hh = pix.max(0) - pix.min(0) + 5
    m = np.zeros((hh, ww), bool)
    m[pix[:, 1] - y0, pix[:, 0] - x0] = True
    _, n8 = ndimage.label(m, np.ones((3, 3)))
    _, n4 = ndimage.label(~m)
    return unique, n8, n4
