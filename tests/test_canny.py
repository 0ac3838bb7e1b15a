"""Canny (thesis 3.5) against the plain-numpy reference, OpenCV and analytic cases."""

from __future__ import annotations

import cv2
import numba
import numpy as np
import pytest
from naive_canny import (
    naive_auto_thresholds,
    naive_canny,
    naive_gaussian3,
    naive_hysteresis,
    naive_magnitude,
    naive_nms,
    naive_sobel,
    naive_subtract,
)

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages import _canny_hysteresis
from throwcli.stages.background import ForegroundGate, gate_edges_pair, subtract_background
from throwcli.stages.canny import (
    CannyWorkspace,
    auto_thresholds,
    canny,
    edges_pair,
    gaussian3,
    hysteresis,
    nonmax_suppress,
    sobel,
)
from throwcli.stages.roi import annulus_gate_pair

CX, CY = 150.3, 140.7
AUTO = (config.AUTO_PERCENTILE, config.AUTO_HIGH_FACTOR, config.AUTO_LOW_RATIO,
        config.AUTO_HIGH_FLOOR, config.AUTO_NOISE_FACTOR)


# ---- realistic frames -----------------------------------------------------------------
def textured_background(h, w, rng, keep_out=None, clutter=True):
    """Smooth shading + sharp rectangles and thin lines (clutter kept off the ball)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    bg = 100 + 20 * np.sin(x / 37.0 + 0.5) * np.cos(y / 23.0) + 10 * np.sin((x + 2 * y) / 11.0)
    if clutter:
        n = 0
        while n < 14:
            x0, y0 = rng.integers(0, w), rng.integers(0, h)
            ww, hh = rng.integers(5, 60), rng.integers(5, 60)
            if keep_out is not None:
                cx, cy, r = keep_out
                if (x0 < cx + r + 3 and x0 + ww > cx - r - 3
                        and y0 < cy + r + 3 and y0 + hh > cy - r - 3):
                    continue
            bg[y0 : y0 + hh, x0 : x0 + ww] += rng.uniform(-40, 40)
            n += 1
        for _ in range(5):
            a, b = rng.uniform(-1, 1, 2)
            c = rng.uniform(0, w)
            d = np.abs(a * x + b * y - c * np.hypot(a, b)) / np.hypot(a, b)
            bg += rng.uniform(15, 35) * np.clip(1.5 - d, 0, 1)
    return bg


def ball_frame(h=300, w=300, cx=CX, cy=CY, r=30.0, contrast=90.0, sigma=3.0, seed=0):
    """(frame, background): an antialiased (4x4 supersampled) shaded bright disk on a
    textured background, independent Gaussian noise of ``sigma`` on both."""
    rng = np.random.default_rng(seed)
    bg = textured_background(h, w, rng, (cx, cy, r))
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    o = (np.arange(4) + 0.5) / 4 - 0.5
    cov = sum(((x + dx - cx) ** 2 + (y + dy - cy) ** 2 <= r * r).astype(float)
              for dy in o for dx in o) / 16.0
    d2 = ((x - cx + 0.4 * r) ** 2 + (y - cy + 0.4 * r) ** 2) / (r * r)
    shade = np.clip(1.0 - 0.15 * d2, 0.75, 1.0)
    img = bg * (1 - cov) + (165 + contrast * shade) * cov
    f = np.clip(np.rint(img + rng.normal(0, sigma, (h, w))), 0, 255).astype(np.uint8)
    b = np.clip(np.rint(bg + rng.normal(0, sigma, (h, w))), 0, 255).astype(np.uint8)
    return f, b


@pytest.fixture(scope="module")
def frames():
    f, b = ball_frame()
    return {"raw": f, "sub": naive_subtract(f, b, 0, 0), "bg": b}


def random_images():
    rng = np.random.default_rng(7)
    out = [rng.integers(0, 256, s).astype(np.uint8) for s in [(3, 3), (3, 17), (23, 3), (41, 64)]]
    # smooth random images give long weak chains for hysteresis
    out.append(cv2.GaussianBlur(rng.integers(0, 256, (64, 80)).astype(np.uint8), (7, 7), 2))
    return out


def jaccard(a, b):
    a, b = a > 0, b > 0
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


# ---- sub-steps vs numpy and OpenCV ----------------------------------------------------
@pytest.mark.parametrize("k", range(5))
def test_gaussian_equals_numpy_and_opencv(k):
    img = random_images()[k]
    g = gaussian3(img)
    np.testing.assert_array_equal(g, naive_gaussian3(img))
    # same border (reflect-101), so equal everywhere, border included
    np.testing.assert_array_equal(g, cv2.GaussianBlur(img, (3, 3), 0))
    out = np.empty_like(img)
    assert gaussian3(img, out=out) is out


@pytest.mark.parametrize("k", range(5))
def test_sobel_equals_numpy_and_opencv(k):
    img = random_images()[k]
    gx, gy = sobel(img)
    rx, ry = naive_sobel(img)
    np.testing.assert_array_equal(gx, rx)
    np.testing.assert_array_equal(gy, ry)
    cx = cv2.Sobel(img, cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    cy = cv2.Sobel(img, cv2.CV_16S, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    np.testing.assert_array_equal(gx, cx)
    np.testing.assert_array_equal(gy, cy)


@pytest.mark.parametrize("k", range(5))
@pytest.mark.parametrize("lo,hi", [(20, 50), (0, 30), (7.5, 7.5), (60, 25), (1e6, 2e6)])
def test_nms_equals_numpy(k, lo, hi):
    gx, gy = naive_sobel(naive_gaussian3(random_images()[k]))
    m, n = nonmax_suppress(gx, gy, lo, hi)
    rm, rn = naive_nms(gx, gy, lo, hi)
    np.testing.assert_array_equal(m, rm)
    assert n == rn


def test_nms_sector_boundaries_and_ties():
    # every (gx, gy) direction on a grid, equal neighbours (ties) and strict maxima
    gx, gy = np.meshgrid(np.arange(-40, 41, 3), np.arange(-40, 41, 3))
    gx, gy = gx.astype(np.int32), gy.astype(np.int32)
    for scale in (1, 2):
        m, _ = nonmax_suppress(gx * scale, gy * scale, 1, 30)
        rm, _ = naive_nms(gx * scale, gy * scale, 1, 30)
        np.testing.assert_array_equal(m, rm)
    flat = np.full((5, 5), 10, np.int32)
    for gxs, gys in [(flat, 0 * flat), (0 * flat, flat), (flat, flat), (flat, -flat)]:
        np.testing.assert_array_equal(nonmax_suppress(gxs, gys, 1, 5)[0],
                                      naive_nms(gxs, gys, 1, 5)[0])


@pytest.mark.parametrize("k", range(5))
def test_hysteresis_equals_numpy(k):
    gx, gy = naive_sobel(naive_gaussian3(random_images()[k]))
    nms, _ = naive_nms(gx, gy, 8, 40)
    edges, pts = hysteresis(nms, return_points=True)
    np.testing.assert_array_equal(edges, naive_hysteresis(nms))
    rows, cols = np.nonzero(edges)
    np.testing.assert_array_equal(pts, np.stack([cols, rows], 1))
    # arbitrary maps too (not NMS-thinned: blobs of weak pixels)
    rng = np.random.default_rng(k)
    m = rng.choice(np.array([0, 1, 2], np.uint8), size=(37, 45), p=[0.4, 0.58, 0.02])
    np.testing.assert_array_equal(hysteresis(m), naive_hysteresis(m))


def test_hysteresis_worst_case_visits_each_pixel_once():
    h, w = 64, 80
    mapp = np.zeros((h + 2, w + 2), np.uint8)
    mapp[1:-1, 1:-1] = 1
    mapp[1, 1] = 2  # one strong corner pixel, everything else between the thresholds
    queue = np.empty(h * w, np.int32)
    queue[0] = 1 * (w + 2) + 1
    n = _canny_hysteresis.grow_edges(mapp, queue, 1)
    assert n == h * w
    assert np.unique(queue[:n]).size == n  # queued once each
    assert np.all(mapp[1:-1, 1:-1] == 2) and np.all(mapp[0] == 0) and np.all(mapp[:, -1] == 0)
    m = np.ones((h, w), np.uint8)
    m[0, 0] = 2
    assert np.all(hysteresis(m) == 255)
    # a 1-px serpentine: the longest possible chain through weak pixels
    s = np.zeros((31, 31), np.uint8)
    s[0::2, :] = 1
    s[1::4, -1] = 1
    s[3::4, 0] = 1
    s[0, 0] = 2
    np.testing.assert_array_equal(hysteresis(s), naive_hysteresis(s))
    assert np.count_nonzero(hysteresis(s)) == np.count_nonzero(s)


# ---- the whole detector -------------------------------------------------------------
@pytest.mark.parametrize("k", range(5))
def test_canny_equals_numpy(k):
    img = random_images()[k]
    for lo, hi in [(20, 50), (5, 15)]:
        r = canny(img, lo, hi)
        e, p = naive_canny(img, lo, hi)
        np.testing.assert_array_equal(r.edges, e)
        np.testing.assert_array_equal(r.points, p)
        assert (r.low, r.high) == (lo, hi)


@pytest.mark.parametrize("kind", ["raw", "sub"])
@pytest.mark.parametrize("lo,hi", [(20, 50), (10, 30), (40, 100), (None, None)])
def test_canny_agrees_with_opencv_on_realistic_frames(frames, kind, lo, hi):
    img = frames[kind]
    if lo is None:
        lo, hi = auto_thresholds(img)
    r = canny(img, lo, hi)
    ref = cv2.Canny(cv2.GaussianBlur(img, (3, 3), 0), lo, hi, L2gradient=True)
    # agreement = |A and B| / |A or B| over edge pixels (Jaccard); measured: 1.0 (identical)
    assert jaccard(r.edges, ref) >= 0.99
    np.testing.assert_array_equal(r.edges, ref)
    assert np.count_nonzero(ref) > 100
    rows, cols = np.nonzero(ref)
    np.testing.assert_array_equal(r.points, np.stack([cols, rows], 1).astype(np.int32))


def test_points_are_raster_ordered_and_match_edges(frames):
    r = canny(frames["raw"], 10, 30)
    assert r.points.dtype == np.int32 and r.points.shape[1] == 2
    key = r.points[:, 1].astype(np.int64) * 300 + r.points[:, 0]
    assert np.all(np.diff(key) > 0)
    assert np.all(r.edges[r.points[:, 1], r.points[:, 0]] == 255)
    assert np.count_nonzero(r.edges) == len(r.points)
    assert set(np.unique(r.edges)) <= {0, 255}


@pytest.mark.parametrize(
    "img",
    [np.zeros((20, 30), np.uint8), np.full((3, 3), 200, np.uint8), np.full((3, 500), 7, np.uint8),
     np.full((400, 3), 255, np.uint8)],
)
def test_degenerate_images_give_empty_results(img):
    for auto in (False, True):
        r = canny(img, 1, 2, auto=auto)
        assert r.points.shape == (0, 2) and not r.edges.any()


def test_thin_images_match_reference():
    rng = np.random.default_rng(3)
    for shape in [(3, 3), (3, 40), (40, 3), (4, 4)]:
        img = rng.integers(0, 256, shape).astype(np.uint8)
        r = canny(img, 10, 40)
        e, p = naive_canny(img, 10, 40)
        np.testing.assert_array_equal(r.edges, e)
        np.testing.assert_array_equal(r.points, p)


def test_invalid_input_raises():
    for bad in [np.zeros((2, 5), np.uint8), np.zeros((5, 1), np.uint8), np.zeros(9, np.uint8),
                np.zeros((5, 5), np.float32), np.zeros((5, 5, 3), np.uint8)]:
        with pytest.raises(ValueError):
            canny(bad, 1, 2)
    with pytest.raises(ValueError, match="finite"):
        canny(np.zeros((5, 5), np.uint8), float("nan"), 2)
    with pytest.raises(ValueError, match="workspace"):
        canny(np.zeros((5, 5), np.uint8), 1, 2, workspace=CannyWorkspace(6, 5))


def test_workspace_reuse_does_not_leak_between_frames(frames):
    ws = CannyWorkspace(300, 300, 2)
    a = canny(frames["raw"], 10, 30, workspace=ws).points.copy()
    canny(frames["sub"], 40, 100, workspace=ws)
    canny(frames["sub"], 40, 100, auto=True, workspace=ws)
    b = canny(frames["raw"], 10, 30, workspace=ws).points
    np.testing.assert_array_equal(a, b)


# ---- stereo pair, bands and threads ---------------------------------------------------
def _pair_inputs():
    rng = np.random.default_rng(5)
    f1, b1 = ball_frame(seed=1)
    f2, b2 = ball_frame(r=22.0, contrast=50.0, seed=2)
    big = [rng.integers(0, 256, (420, 520)).astype(np.uint8) for _ in range(2)]
    offs = np.array([[37, 20], [120, 111]])
    for big_k, b, (xo, yo) in zip(big, (b1, b2), offs):
        big_k[yo : yo + 300, xo : xo + 300] = b
    return np.stack([f1, f2]), (big[0], big[1]), offs


@pytest.mark.parametrize("auto", [False, True])
@pytest.mark.parametrize("with_bg", [False, True])
def test_edges_pair_equals_two_canny_calls(auto, with_bg):
    subs, bgs, offs = _pair_inputs()
    ws = CannyWorkspace(300, 300, 2)
    e, p, n = edges_pair(subs, bgs if with_bg else None, offs, [20, 12], [50, 35], auto, ws)
    for k in range(2):
        img = subtract_background(subs[k], bgs[k], *offs[k]) if with_bg else subs[k]
        r = canny(img, [20, 12][k], [50, 35][k], auto=auto)
        np.testing.assert_array_equal(e[k], r.edges)
        np.testing.assert_array_equal(p[k, : n[k]], r.points)
        np.testing.assert_allclose(ws.used[k], (r.low, r.high))
        assert n[k] > 50


def test_edges_pair_rejects_offsets_outside_background():
    subs, bgs, offs = _pair_inputs()
    with pytest.raises(ParameterError, match="inside") as err:
        edges_pair(subs, bgs, np.array([[37, 20], [300, 0]]), [20, 20], [50, 50], False,
                   CannyWorkspace(300, 300))
    assert err.value.param == "offsets"


@pytest.mark.parametrize("auto", [False, True])
def test_edges_pair_gates_equal_the_separate_gate_stages(auto):
    """The fused foreground gate + annulus equal gate_edges_pair then annulus_gate_pair,
    and a positional 5-tuple gate equals the named ForegroundGate."""
    subs, bgs, offs = _pair_inputs()
    annulus = np.array([[150.3, 140.7, 20.0, 40.0], [150.3, 140.7, 0.0, 0.0]])
    ws = CannyWorkspace(300, 300, 2)
    ref_e, ref_p, ref_n = (a.copy() for a in edges_pair(subs, None, offs, [20, 12], [50, 35], auto, ws))
    gate_edges_pair(subs, bgs, offs, ref_e, ref_p, ref_n, config.GATE_TAU, config.GATE_BAND_PX,
                    np.zeros((2, 300, 300), np.uint8))
    annulus_gate_pair(ref_p, ref_n, ref_e, annulus)
    named = ForegroundGate(bgs, offs, config.GATE_TAU, config.GATE_BAND_PX, np.zeros((2, 300, 300), np.uint8))
    for gate in (named, tuple(named)):
        e, p, n = edges_pair(subs, None, offs, [20, 12], [50, 35], auto, ws, gate=gate, annulus=annulus)
        np.testing.assert_array_equal(n, ref_n)
        np.testing.assert_array_equal(e, ref_e)
        for k in range(2):
            np.testing.assert_array_equal(p[k, : n[k]], ref_p[k, : ref_n[k]])
    assert 0 < ref_n[0] and 0 < ref_n[1]
    with pytest.raises(ParameterError) as err:
        edges_pair(subs, None, offs, [20, 12], [50, 35], auto, ws,
                   gate=named._replace(masks=np.zeros((2, 5, 5), np.uint8)))
    assert err.value.param == "gate"


def test_results_do_not_depend_on_bands_or_threads():
    subs, bgs, offs = _pair_inputs()
    ws = CannyWorkspace(300, 300, 2)
    results = []
    for bands in (1, 2, 3, 7):
        ws.force_bands = bands
        for auto in (False, True):
            e, p, n = edges_pair(subs, bgs, offs, [20, 12], [50, 35], auto, ws)
            results.append((bands, auto, e.copy(), [p[k, : n[k]].copy() for k in range(2)]))
            r = canny(subs[0], 15, 40, auto=auto, workspace=ws)
            results.append((bands, auto, r.edges.copy(), [r.points.copy()]))
    ws.force_bands = None
    saved = numba.get_num_threads()
    try:
        for threads in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(threads)
            for auto in (False, True):
                e, p, n = edges_pair(subs, bgs, offs, [20, 12], [50, 35], auto, ws)
                results.append((threads, auto, e.copy(), [p[k, : n[k]].copy() for k in range(2)]))
                r = canny(subs[0], 15, 40, auto=auto, workspace=ws)
                results.append((threads, auto, r.edges.copy(), [r.points.copy()]))
    finally:
        numba.set_num_threads(saved)
    # group by (call kind, auto): entries alternate pair/single for each auto value
    for i in range(4):
        first = results[i]
        for other in results[i::4][1:]:
            np.testing.assert_array_equal(first[2], other[2])
            for a, b in zip(first[3], other[3]):
                np.testing.assert_array_equal(a, b)


# ---- automatic thresholds ---------------------------------------------------------------
def ring_coverage(points, r, cx=CX, cy=CY, tol=1.6):
    """Fraction of angular bins (about 2 px of arc each, at most 90) holding an edge point
    within ``tol`` px of the true circle, and the number of points farther than r + 3."""
    x, y = points[:, 0].astype(float), points[:, 1].astype(float)
    d = np.hypot(x - cx, y - cy)
    near = np.abs(d - r) < tol
    nb = int(min(90, np.pi * r))
    ang = np.floor((np.arctan2(y - cy, x - cx) + np.pi) / (2 * np.pi) * nb).astype(int) % nb
    return len(set(ang[near].tolist())) / nb, int(np.count_nonzero(d > r + 3))


def test_auto_thresholds_equal_numpy_rule(frames):
    for img in (frames["raw"], frames["sub"], np.zeros((9, 9), np.uint8)):
        mag = naive_magnitude(img)
        ref = naive_auto_thresholds(mag, *AUTO)
        np.testing.assert_allclose(auto_thresholds(img), ref, rtol=1e-12)
        np.testing.assert_allclose(auto_thresholds(mag), ref, rtol=1e-12)
        r = canny(img, auto=True)
        np.testing.assert_allclose((r.low, r.high), ref, rtol=1e-12)
        e, p = naive_canny(img, *ref)
        np.testing.assert_array_equal(r.points, p)
    lo, hi = auto_thresholds(np.zeros((9, 9), np.uint8))
    assert hi == config.AUTO_HIGH_FLOOR and lo == config.AUTO_LOW_RATIO * hi
    # the keyword overrides reach the rule
    lo, hi = auto_thresholds(frames["sub"], factor=0.0, noise_factor=0.0, floor=33.0, ratio=0.5)
    assert (lo, hi) == (16.5, 33.0)


@pytest.mark.parametrize("r", [9.0, 30.0, 70.0])
@pytest.mark.parametrize("contrast", [40.0, 120.0])  # a 3x change over a flight
def test_auto_finds_the_ball_on_subtracted_frames(r, contrast):
    f, b = ball_frame(r=r, contrast=contrast, seed=int(r))
    res = canny(naive_subtract(f, b, 0, 0), auto=True)
    cov, far = ring_coverage(res.points, r)
    assert cov >= 0.95, (cov, res.high)
    # noise outside the ball is rejected: few points beyond the rim
    assert far <= 0.1 * 2 * np.pi * r, (far, res.high)


@pytest.mark.parametrize("r", [9.0, 30.0, 70.0])
@pytest.mark.parametrize("contrast", [40.0, 120.0])
def test_auto_finds_the_ball_on_cluttered_raw_frames(r, contrast):
    f, _ = ball_frame(r=r, contrast=contrast, seed=int(r) + 1)
    res = canny(f, auto=True)
    cov, _ = ring_coverage(res.points, r)
    assert cov >= 0.95, (cov, res.high)
    # the clutter is there (edges elsewhere), so the test is not of an empty frame
    assert len(res.points) > 2 * np.pi * r + 300


def test_auto_thresholds_follow_contrast():
    his = []
    for contrast in (40.0, 120.0):
        f, b = ball_frame(r=70.0, contrast=contrast, sigma=0.0)
        his.append(canny(naive_subtract(f, b, 0, 0), auto=True).high)
    assert his[1] > 1.5 * his[0]


# ---- many stereo frames per call (the throughput mode) ---------------------------------
@pytest.mark.parametrize("mode", ["plain", "subtract", "gate", "subtract-gate"])
@pytest.mark.parametrize("auto", [False, True])
def test_edges_frames_equal_each_frames_pair(mode, auto):
    """Frame s of an edges_frames call (images 2s, 2s+1) gives exactly what edges_pair gives
    for that frame alone: its backgrounds, offsets, thresholds and annulus."""
    from throwcli.stages.canny import edges_frames

    h, w = 60, 72
    rng = np.random.default_rng(3)
    bgl = textured_background(160, 200, rng).astype(np.uint8)
    bgr = textured_background(160, 200, rng).astype(np.uint8)
    n = 3
    subs = np.zeros((2 * n, h, w), np.uint8)
    offs = np.zeros((2 * n, 2), np.int64)
    ann = np.zeros((2 * n, 4))
    for k in range(2 * n):
        x0, y0 = int(rng.integers(0, 200 - w)), int(rng.integers(0, 160 - h))
        offs[k] = (x0, y0)
        crop = (bgl if k % 2 == 0 else bgr)[y0:y0 + h, x0:x0 + w].astype(float)
        yy, xx = np.mgrid[0:h, 0:w]
        disk = (xx - 30.5 - k) ** 2 + (yy - 28.0) ** 2 <= 14.0 ** 2
        subs[k] = np.clip(crop + 90 * disk + rng.normal(0, 3, (h, w)), 0, 255).astype(np.uint8)
        if k // 2 != 1:  # frame 1 without an annulus
            ann[k] = (30.5 + k, 28.0, 8.0, 20.0)
    lows = rng.uniform(10, 20, 2 * n)
    highs = lows + rng.uniform(15, 30, 2 * n)
    bgs = (bgl, bgr) if mode in ("subtract", "subtract-gate") else None
    gate_bgs = (bgl, bgr) if mode in ("gate", "subtract-gate") else None
    masks = np.zeros((2 * n, h, w), np.uint8)
    ws = CannyWorkspace(h, w, 2 * n)
    e, p, c = edges_frames(subs, bgs, offs, lows, highs, auto, ws,
                           gate=(gate_bgs, 12.0, 2, masks) if gate_bgs is not None else None, annulus=ann)
    e, p, c = e.copy(), p.copy(), c.copy()
    used = ws.used[: 2 * n].copy()
    one = CannyWorkspace(h, w, 2)
    for s in range(n):
        i = slice(2 * s, 2 * s + 2)
        gate = ForegroundGate(gate_bgs, offs[i], 12.0, 2, np.zeros((2, h, w), np.uint8)) if gate_bgs is not None else None
        ann_s = ann[i] if s != 1 else None
        e1, p1, c1 = edges_pair(subs[i], bgs, offs[i], lows[i], highs[i], auto, one, gate=gate, annulus=ann_s)
        np.testing.assert_array_equal(e[i], e1)
        np.testing.assert_array_equal(c[i], c1)
        for k in range(2):
            np.testing.assert_array_equal(p[2 * s + k, : c1[k]], p1[k, : c1[k]])
        np.testing.assert_array_equal(used[i], one.used[:2])
    assert c.min() > 0
    with pytest.raises(ParameterError):
        edges_frames(subs[:3], None, offs[:3], lows[:3], highs[:3], auto, ws)


# ---- auto mode: NMS and hysteresis limited to the annulus' box ---------------------------
def _numpy_annulus(points, edges, gate):
    """The annulus gate from its definition (``r_in^2 <= d^2 <= r_out^2``, float64)."""
    cx, cy, rin, rout = gate
    if not rout > 0:
        return points, edges
    d2 = (points[:, 0] - cx) ** 2 + (points[:, 1] - cy) ** 2
    keep = (d2 >= (rin * rin if rin > 0 else 0.0)) & (d2 <= rout * rout)
    edges = edges.copy()
    edges[points[~keep, 1], points[~keep, 0]] = 0
    return points[keep], edges


def _box_cases():
    """Images with long weak chains (smoothed noise, clutter) and annuli of every kind:
    small boxes cutting through edges, at and beyond the borders, empty, huge, NaN."""
    rng = np.random.default_rng(11)
    f, b = ball_frame(seed=4)
    smooth = cv2.GaussianBlur(rng.integers(0, 256, (120, 150)).astype(np.uint8), (9, 9), 3)
    cases = []
    for img in (f, naive_subtract(f, b, 0, 0), smooth):
        h, w = img.shape
        for _ in range(14):
            cx, cy = rng.uniform(-20, w + 20), rng.uniform(-20, h + 20)
            rout = rng.uniform(3, 60)
            cases.append((img, (cx, cy, rng.uniform(0, rout), rout)))
        cases += [(img, (w / 2, h / 2, 0.0, 1e6)), (img, (-500.0, 10.0, 0.0, 30.0)),
                  (img, (np.nan, 10.0, 0.0, 30.0)), (img, (10.0, 10.0, 0.0, np.inf)),
                  (img, (w / 2, h / 2, 5.0, 0.0))]
    return cases


def test_auto_box_path_equals_whole_image_then_annulus():
    """In auto mode the annulus limits NMS and hysteresis to its box: the points and edges
    are exactly the whole image's Canny followed by the annulus, also where an edge in the
    box is connected to its strong pixels only outside the box, and with row bands."""
    searched = 0
    for img, gate in _box_cases():
        h, w = img.shape
        pair = np.ascontiguousarray(np.stack([img, img[::-1]]))
        gates = np.array([gate, (w - 1 - gate[0], h - 1 - gate[1], gate[2], gate[3])])
        for bands in (None, 3):
            ws = CannyWorkspace(h, w, 2)
            ws.force_bands = bands
            full_e, full_p, full_n = (a.copy() for a in edges_pair(pair, None, np.zeros((2, 2), int),
                                                                   [0, 0], [0, 0], True, ws))
            e, p, n = edges_pair(pair, None, np.zeros((2, 2), int), [0, 0], [0, 0], True, ws, annulus=gates)
            for k in range(2):
                ref_p, ref_e = _numpy_annulus(full_p[k, : full_n[k]], full_e[k], gates[k])
                np.testing.assert_array_equal(p[k, : n[k]], ref_p)
                np.testing.assert_array_equal(e[k], ref_e)
                # an edge pixel of the box whose strong pixels all lie outside the box
                searched += _edges_needing_outside(full_e[k], img if k == 0 else img[::-1], gates[k], ws.used[k])
    assert searched > 0


def _edges_needing_outside(edges, img, gate, used):
    """How many edge pixels in ``gate``'s box are not connected to a strong pixel of the
    box through edge pixels of the box (so the box alone would lose them)."""
    from throwcli.stages.roi import annulus_box

    r0, r1, c0, c1 = annulus_box(np.asarray(gate, float), *edges.shape)
    if r0 < 0 or r1 <= r0 or c1 <= c0:
        return 0
    mag = naive_magnitude(img)
    box = edges[r0:r1, c0:c1] > 0
    strong = box & (mag[r0:r1, c0:c1] > used[1])
    n, lab = cv2.connectedComponents(box.astype(np.uint8), connectivity=8)
    ok = np.isin(lab, np.unique(lab[strong]))
    return int(np.count_nonzero(box & ~ok))
