"""One table drives the cross-checks (numbagg's ``COMPARISONS``): each stage maps to its
implementations (plain numpy ``naive``, Numba ``cpu``, ``opencv`` where OpenCV has the same
operation, ``cuda`` where one exists), an input maker and how results must agree.

``tests/test_comparisons.py`` checks every implementation against the naive one;
``benchmarks/test_comparisons_bench.py`` times them side by side. The CUDA entries are
checked in the simulator by ``tests/test_cuda_sim.py`` (they need NUMBA_ENABLE_CUDASIM set
before numba.cuda is imported, so they run in a subprocess there) and are listed here by
name for the benchmarks on a GPU machine.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import cv2
import naive
import numpy as np

from throwcli import config


def _frame(seed: int = 0, h: int = 120, w: int = 140):
    """A realistic small frame: textured clutter, a shaded antialiased ball, noise."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 70.0)
    for _ in range(6):
        x0, y0 = rng.integers(0, w - 20), rng.integers(0, h - 20)
        img[y0 : y0 + rng.integers(8, 40), x0 : x0 + rng.integers(8, 40)] = rng.uniform(40, 160)
    yy, xx = np.mgrid[0:h, 0:w]
    cx, cy, r = w * 0.55 + rng.uniform(-3, 3), h * 0.5 + rng.uniform(-3, 3), 24.0
    d = np.hypot(xx - cx, yy - cy)
    cover = np.clip(r + 0.5 - d, 0, 1)
    shade = 150 + 60 * np.sqrt(np.clip(1 - (d / r) ** 2, 0, 1))
    img = img * (1 - cover) + shade * cover + rng.normal(0, 3, (h, w))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _background_inputs():
    rng = np.random.default_rng(1)
    bg = rng.integers(0, 256, (200, 260), dtype=np.uint8)
    sub = rng.integers(0, 256, (90, 110), dtype=np.uint8)
    return (sub, bg, 37, 61)


def _cpu_background(sub, bg, x, y):
    from throwcli.stages.background import subtract_background

    return subtract_background(sub, bg, x, y)


def _cpu_gaussian(img):
    from throwcli.stages.canny import gaussian3

    return gaussian3(img)


def _cpu_sobel(img):
    from throwcli.stages.canny import sobel

    return np.stack(sobel(img))


def _cpu_canny(img, lo, hi):
    from throwcli.stages.canny import canny

    return canny(img, lo, hi).edges


def _cv_canny(img, lo, hi):
    return cv2.Canny(cv2.GaussianBlur(img, (3, 3), 0), lo, hi, L2gradient=True)


def _hough_inputs():
    img = _frame(3)
    return (_cv_canny(img, 20, 50), 20, 28)


def _cpu_hough_votes(strategy):
    def f(edges, rmin, rmax):
        from throwcli.stages.hough import hough_votes

        return hough_votes(edges, rmin, rmax, strategy=strategy)

    return f


def _ransac_inputs():
    img = _frame(4)
    edges = _cv_canny(img, 20, 50)
    pts = np.ascontiguousarray(np.argwhere(edges > 0)[:, ::-1], dtype=np.int32)
    return (pts, edges.shape, 15.0, 35.0, 256, 7, 1.0, "pythagoras")


def _cpu_ransac_scores(points, shape, rmin, rmax, trials, seed, tol, draw):
    from throwcli.stages.ransac import RansacWorkspace, ransac_circle

    ws = RansacWorkspace(shape, trials, 1)
    ransac_circle(points, np.zeros(shape, np.uint8), rmin, rmax, trials=trials, seed=seed,
                  inlier_tol=tol, draw=draw, refine=False, workspace=ws)
    return ws.scores[:trials].copy()


def _stereo_inputs():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import make_rig

    rig = make_rig()
    rng = np.random.default_rng(5)
    Xw = rng.uniform([0.2, -0.5, 0.4], [2.0, 0.5, 1.6], (40, 3))
    Xl = rig.world_to_left(Xw)
    uvl = rig.left.project(Xl) + rng.normal(0, 0.4, (40, 2))
    uvr = rig.right.project(rig.left_to_right(Xl)) + rng.normal(0, 0.4, (40, 2))
    return (rig, uvl, uvr)


def _naive_triangulate(rig, uvl, uvr):
    """Plain numpy: iterate OpenCV's undistortion to convergence, then DLT by numpy SVD."""
    out = []
    for i in range(uvl.shape[0]):
        rays = []
        for cam, uv in ((rig.left, uvl[i]), (rig.right, uvr[i])):
            K, d = cam.K, cam.dist14
            y0 = (uv[1] - K[1, 2]) / K[1, 1]
            x0 = (uv[0] - K[0, 2] - K[0, 1] * y0) / K[0, 0]
            x, y = x0, y0
            for _ in range(200):
                r2 = x * x + y * y
                ic = (1 + ((d[7] * r2 + d[6]) * r2 + d[5]) * r2) / (1 + ((d[4] * r2 + d[1]) * r2 + d[0]) * r2)
                dx = 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x) + d[8] * r2 + d[9] * r2 * r2
                dy = d[2] * (r2 + 2 * y * y) + 2 * d[3] * x * y + d[10] * r2 + d[11] * r2 * r2
                x, y = (x0 - dx) * ic, (y0 - dy) * ic
            rays.append((x, y))
        P1, P2 = rig.P_left, rig.P_right
        (xl, yl), (xr, yr) = rays
        A = np.array([xl * P1[2] - P1[0], yl * P1[2] - P1[1], xr * P2[2] - P2[0], yr * P2[2] - P2[1]])
        v = np.linalg.svd(A)[2][-1]
        out.append(v[:3] / v[3])
    return np.array(out)


def _cpu_triangulate(rig, uvl, uvr):
    from throwcli.stages.stereo import triangulate

    return triangulate(rig, uvl, uvr).X_left


def _cv_triangulate(rig, uvl, uvr):
    from throwcli.stages.opencv_ref import triangulate

    return triangulate(rig, uvl, uvr).X_left


def _knn_inputs():
    rng = np.random.default_rng(9)
    trajs = [np.cumsum(rng.normal(0, 0.01, (int(rng.integers(30, 60)), 3)), axis=0) for _ in range(25)]
    obs = trajs[4][6:18] + rng.normal(0, 0.001, (12, 3))
    return (obs, trajs, 3, "deltas", 20.0)


def _naive_knn(obs, trajs, k, mode, por):
    res = naive.naive_knn(obs, trajs, k, mode=mode, out_of_range_pct=por)
    return np.array([[t, s, d] for t, s, d in [(r[0], r[1], r[2]) for r in res]], dtype=np.float64)


def _cpu_knn(obs, trajs, k, mode, por):
    from throwcli.io.database import database_from_arrays
    from throwcli.stages.knn import knn_match

    m = knn_match(obs, database_from_arrays(trajs), k=k, mode=mode, out_of_range_pct=por)
    return np.stack([m.traj, m.shift, m.distance], axis=1).astype(np.float64)


@dataclass
class Comparison:
    """One stage's implementations and how they must agree."""

    inputs: Callable[[], tuple]
    naive: Callable
    impls: dict[str, Callable] = field(default_factory=dict)
    #: "exact", or (rtol, atol) for floating point
    tol: object = "exact"
    #: other implementations that exist, checked elsewhere (e.g. CUDA in the simulator)
    elsewhere: dict[str, str] = field(default_factory=dict)


COMPARISONS: dict[str, Comparison] = {
    "background": Comparison(
        _background_inputs, naive.naive_subtract,
        {"cpu": _cpu_background,
         "opencv": lambda s, b, x, y: cv2.subtract(s, b[y : y + s.shape[0], x : x + s.shape[1]])},
        elsewhere={"cuda": "throwcli.stages.background_cuda:subtract_background"},
    ),
    "gaussian": Comparison(
        lambda: (_frame(1),), naive.naive_gaussian3,
        {"cpu": _cpu_gaussian, "opencv": lambda img: cv2.GaussianBlur(img, (3, 3), 0)},
    ),
    "sobel": Comparison(
        lambda: (_frame(2),), lambda img: np.stack(naive.naive_sobel(img)),
        {"cpu": _cpu_sobel,
         "opencv": lambda img: np.stack([cv2.Sobel(img, cv2.CV_16S, 1, 0, borderType=cv2.BORDER_REPLICATE),
                                         cv2.Sobel(img, cv2.CV_16S, 0, 1, borderType=cv2.BORDER_REPLICATE)]).astype(np.int32)},
    ),
    "canny": Comparison(
        lambda: (_frame(0), 20.0, 50.0), lambda img, lo, hi: naive.naive_canny(img, lo, hi)[0],
        {"cpu": _cpu_canny, "opencv": _cv_canny},
        elsewhere={"cuda": "throwcli.stages.canny_cuda:canny"},
    ),
    "hough_votes": Comparison(
        _hough_inputs, naive.hough_accumulator_ref,
        {f"cpu-{s}": _cpu_hough_votes(s) for s in config.HOUGH_STRATEGIES},
        elsewhere={"cuda": "throwcli.stages.hough_cuda:hough_votes"},
    ),
    "ransac_scores": Comparison(
        _ransac_inputs, naive.ransac_scores_ref, {"cpu": _cpu_ransac_scores},
        elsewhere={"cuda": "throwcli.stages.ransac_cuda:ransac_circle"},
    ),
    "triangulate": Comparison(
        _stereo_inputs, _naive_triangulate, {"cpu": _cpu_triangulate, "opencv": _cv_triangulate}, tol=(1e-9, 1e-9),
    ),
    "knn": Comparison(
        _knn_inputs, _naive_knn, {"cpu": _cpu_knn}, tol=(0.0, 1e-12),
        elsewhere={"cuda": "throwcli.stages.knn_cuda:knn_match"},
    ),
}
