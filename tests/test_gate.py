"""The default detection path's gates against plain-numpy references on hand-built cases:
the foreground gate (``stages/background.py``: keep an edge with both a changed and an
unchanged pixel within ``band`` px), the fused Canny path that runs it, the track annulus
(``stages/roi.py``) and the crop prior / whole-crop search of ``FrameDetector``
(``expected_views``, ``radius_windows``, ``gates``), whose reference triangulates and
projects with OpenCV.

The references are written from the definitions in the docstrings, not from the kernels.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from throwcli import config
from throwcli.config import DetectParams
from throwcli.stages.background import ForegroundGate, gate_edges_pair
from throwcli.stages.canny import CannyWorkspace, edges_pair
from throwcli.stages.roi import annulus_gate_pair

TAU = 12.0
BAND = 2


def changed_ref(sub: np.ndarray, bg_crop: np.ndarray, tau: float) -> np.ndarray:
    """|3x3 sum of frame - 3x3 sum of background| > round(9 tau), edge-replicated borders."""
    d = sub.astype(np.int64) - bg_crop.astype(np.int64)
    p = np.pad(d, 1, mode="edge")
    s = sum(p[1 + dy : 1 + dy + d.shape[0], 1 + dx : 1 + dx + d.shape[1]] for dy in (-1, 0, 1) for dx in (-1, 0, 1))
    return np.abs(s) > int(round(9 * tau))


def gate_ref(sub, bg, off, points, tau=TAU, band=BAND):
    """The points (in order) with a changed and an unchanged pixel in their clipped window."""
    h, w = sub.shape
    ch = changed_ref(sub, bg[off[1] : off[1] + h, off[0] : off[0] + w], tau)
    keep = []
    for x, y in points:
        win = ch[max(y - band, 0) : y + band + 1, max(x - band, 0) : x + band + 1]
        if win.any() and not win.all():
            keep.append((x, y))
    return keep


def _disk_case(rng=None):
    """A 60x80 subimage at (30, 20) of a 120x160 background: a textured background with a
    bright disk (the ball), and points on its rim, inside it, and on clutter far away."""
    rng = rng or np.random.default_rng(3)
    H, W = 120, 160
    bg = (60 + 40 * (np.arange(W)[None, :] // 8 % 2) + rng.integers(0, 3, (H, W))).astype(np.uint8)  # stripes
    off = (30, 20)
    h, w = 60, 80
    sub = bg[off[1] : off[1] + h, off[0] : off[0] + w].copy()
    yy, xx = np.mgrid[0:h, 0:w]
    cx, cy, r = 40.0, 30.0, 12.0
    inside = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    sub[inside] = 220
    pts = []
    for a in np.linspace(0, 2 * np.pi, 24, endpoint=False):  # rim
        pts.append((int(round(cx + r * np.cos(a))), int(round(cy + r * np.sin(a)))))
    pts += [(40, 30), (36, 27), (44, 33), (40, 24)]  # interior: all changed
    pts += [(5, 5), (8, 50), (70, 10), (75, 55), (16, 30)]  # clutter (stripe edges): all unchanged
    pts = sorted(set(pts), key=lambda p: (p[1], p[0]))  # raster order, as Canny gives them
    return bg, off, sub, pts, (cx, cy, r)


def _run_gate(subs, bgs, offs, pts_list, tau=TAU, band=BAND):
    h, w = subs.shape[1:]
    n = max(len(p) for p in pts_list)
    points = np.zeros((2, n, 2), np.int32)
    npts = np.zeros(2, np.int64)
    edges = np.zeros((2, h, w), np.uint8)
    for i, p in enumerate(pts_list):
        points[i, : len(p)] = p
        npts[i] = len(p)
        for x, y in p:
            edges[i, y, x] = 255
    gate_edges_pair(subs, bgs, np.array(offs), edges, points, npts, tau, band, np.zeros((2, h, w), np.uint8))
    return [list(map(tuple, points[i, : npts[i]])) for i in range(2)], edges


def test_gate_keeps_the_rim_only():
    bg, off, sub, pts, (cx, cy, r) = _disk_case()
    kept, edges = _run_gate(np.stack([sub, sub]), (bg, bg), [off, off], [pts, pts])
    ref = gate_ref(sub, bg, off, pts)
    assert kept[0] == ref and kept[1] == ref
    # the hand-built expectation, independent of either implementation
    for x, y in pts:
        d = np.hypot(x - cx, y - cy)
        if abs(d - r) <= 1.0:
            assert (x, y) in ref, f"rim point {(x, y)} dropped"
        elif d < r - 4 or d > r + 6:
            assert (x, y) not in ref, f"point {(x, y)} at {d:.1f} px from the centre kept"
    # dropped points are cleared from the edge map, kept ones stay
    for x, y in pts:
        assert (edges[0, y, x] != 0) == ((x, y) in ref)


def test_gate_drops_interior_and_unchanged_points():
    """The keep condition needs BOTH a changed and an unchanged pixel: an interior point
    (all changed) and a clutter point (all unchanged) are both dropped."""
    bg, off, sub, pts, _ = _disk_case()
    interior = [(40, 30)]
    clutter = [(5, 5)]
    kept, _ = _run_gate(np.stack([sub, sub]), (bg, bg), [off, off], [interior, clutter])
    assert kept == [[], []]
    assert gate_ref(sub, bg, off, interior) == [] and gate_ref(sub, bg, off, clutter) == []


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gate_matches_reference_on_random_cases(seed):
    rng = np.random.default_rng(seed)
    H, W, h, w = 50, 70, 30, 40
    bgs = [rng.integers(0, 256, (H, W)).astype(np.uint8) for _ in range(2)]
    offs = [(int(rng.integers(0, W - w + 1)), int(rng.integers(0, H - h + 1))) for _ in range(2)]
    subs = []
    for bg, (x, y) in zip(bgs, offs):
        s = bg[y : y + h, x : x + w].astype(np.int64)
        # blocks changed by a lot, a little (below tau) and not at all; the image border included
        mask = rng.random((h // 5, w // 5)) < 0.4
        delta = np.kron(mask, np.ones((5, 5))) * rng.choice([-90, 90, 6], size=(h, w))
        subs.append(np.clip(s + delta, 0, 255).astype(np.uint8))
    subs = np.stack(subs)
    pts = [sorted({(int(rng.integers(0, w)), int(rng.integers(0, h))) for _ in range(300)}, key=lambda p: (p[1], p[0])) for _ in range(2)]
    kept, _ = _run_gate(subs, bgs, offs, pts)
    for i in range(2):
        ref = gate_ref(subs[i], bgs[i], offs[i], pts[i])
        assert kept[i] == ref
        assert 0 < len(ref) < len(pts[i])  # the case tests both outcomes


def test_fused_canny_gate_matches_reference():
    """The default path: Canny of the unsubtracted image with the gate inside its parallel
    region (edges_pair(gate=...)) keeps exactly the reference's subset of its ungated edges."""
    bg, off, sub, _, _ = _disk_case()
    h, w = sub.shape
    subs = np.stack([sub, sub[:, ::-1].copy()])
    bgs = (bg, bg[:, ::-1].copy())
    offs = np.array([off, (bg.shape[1] - off[0] - w, off[1])])
    lows, highs = np.array([20.0, 20.0]), np.array([50.0, 50.0])
    ws = CannyWorkspace(h, w, 2)
    _, p0, n0 = edges_pair(subs, None, offs, lows, highs, False, ws)
    ungated = [list(map(tuple, p0[i, : n0[i]])) for i in range(2)]
    ws2 = CannyWorkspace(h, w, 2)
    e1, p1, n1 = edges_pair(subs, None, offs, lows, highs, False, ws2,
                            gate=ForegroundGate(bgs, offs, TAU, BAND, np.zeros((2, h, w), np.uint8)))
    for i in range(2):
        ref = gate_ref(subs[i], bgs[i], offs[i], ungated[i])
        assert list(map(tuple, p1[i, : n1[i]])) == ref
        assert 0 < len(ref) < len(ungated[i])
        assert np.count_nonzero(e1[i]) == len(ref)


def annulus_ref(points, cx, cy, rin, rout):
    d2 = [(x - cx) ** 2 + (y - cy) ** 2 for x, y in points]
    return [p for p, d in zip(points, d2) if max(rin, 0.0) ** 2 <= d <= rout**2]


def test_annulus_matches_reference():
    rng = np.random.default_rng(5)
    pts = sorted({(int(rng.integers(0, 80)), int(rng.integers(0, 60))) for _ in range(400)}, key=lambda p: (p[1], p[0]))
    points = np.zeros((2, len(pts), 2), np.int32)
    points[0] = pts
    points[1] = pts
    npts = np.array([len(pts), len(pts)], np.int64)
    edges = np.zeros((2, 60, 80), np.uint8)
    gates = np.array([[40.3, 31.7, 9.5, 20.25], [10.0, 10.0, -3.0, 0.0]])  # r_out <= 0: keep all
    annulus_gate_pair(points, npts, edges, gates)
    assert list(map(tuple, points[0, : npts[0]])) == annulus_ref(pts, 40.3, 31.7, 9.5, 20.25)
    assert list(map(tuple, points[1, : npts[1]])) == pts


# --- the crop prior and the whole-crop search (FrameDetector) --------------------------------


def _opencv_view(calib, X_left, cam):
    """Projection and f R / Z of a left-camera point in camera ``cam`` ("left" | "right")."""
    if cam == "left":
        Xc, c = X_left, calib.left
    else:
        Xc, c = calib.R @ X_left + calib.T.ravel(), calib.right
    uv, _ = cv2.projectPoints(Xc.reshape(1, 1, 3), np.zeros(3), np.zeros(3), c.K, c.D)
    return uv.ravel(), 0.5 * (c.K[0, 0] + c.K[1, 1]) * config.BALL_RADIUS_M / Xc[2]


def _opencv_triangulate(calib, uvl, uvr):
    pl = cv2.undistortPoints(np.array([[uvl]], np.float64), calib.left.K, calib.left.D).reshape(2, 1)
    pr = cv2.undistortPoints(np.array([[uvr]], np.float64), calib.right.K, calib.right.D).reshape(2, 1)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([calib.R, calib.T.reshape(3, 1)])
    X = cv2.triangulatePoints(P1, P2, pl, pr).ravel()
    return X[:3] / X[3]


@pytest.fixture()
def detector(tiny_flight):
    from throwcli.detect.frame import FrameDetector
    from throwcli.io.flight import load_flight

    fl = load_flight(tiny_flight)
    return FrameDetector(fl, DetectParams(), "cpu"), fl


def test_crop_prior_without_background_matches_opencv(detector):
    det, fl = detector
    calib = fl.calibration
    shape = (300, 300)
    offs = ((900, 250), (1000, 260))
    views = det.expected_views(0, offs, shape, with_background=False)
    assert views is not None
    cl = (offs[0][0] + 149.5, offs[0][1] + 149.5)
    cr = (offs[1][0] + 149.5, offs[1][1] + 149.5)
    X = _opencv_triangulate(calib, cl, cr)
    for view, cam in zip(views, ("left", "right")):
        uv, r = _opencv_view(calib, X, cam)
        assert view.u == pytest.approx(uv[0], abs=0.05) and view.v == pytest.approx(uv[1], abs=0.05)
        assert view.r == pytest.approx(r, rel=1e-3)
        assert view.uncertainty == config.CROP_PRIOR_PX
        assert view.radius_fraction == config.CROP_RADIUS_FRACTION
    windows = det.radius_windows(0, views)
    g = det.gates(views, windows, offs)
    for i, (view, (rmin, rmax), off) in enumerate(zip(views, windows, offs)):
        half = config.CROP_RADIUS_FRACTION * view.r + config.RADIUS_WINDOW_PAD_PX
        assert (rmin, rmax) == pytest.approx((max(2.0, view.r - half), view.r + half))
        assert g[i] == pytest.approx([view.u - off[0], view.v - off[1], max(0.0, rmin - config.CROP_PRIOR_PX), rmax + config.CROP_PRIOR_PX])


def test_crop_prior_is_not_used_with_a_background_or_a_clamped_crop(detector):
    det, fl = detector
    shape = (300, 300)
    offs = ((900, 250), (1000, 260))
    # with a background the whole subimage is searched: no views, no gate, the initial window
    assert det.expected_views(0, offs, shape, with_background=True) is None
    assert det.gates(None, det.radius_windows(0, None), offs) is None
    assert det.radius_windows(0, None) == (config.RADIUS_INITIAL, config.RADIUS_INITIAL)
    # a crop clamped at the frame's edge is not centred on the ball: no prior either
    W, H = fl.calibration.image_size
    for clamped in (((0, 250), (1000, 260)), ((900, 250), (1000, H - 300))):
        assert det.expected_views(0, clamped, shape, with_background=False) is None


# --- the track's prediction kernel -----------------------------------------------------------


def _predict_ref(hist, frame, npoints, max_gap):
    """Least-squares line per coordinate (np.polyfit) through the last ``npoints`` positions
    within ``2 npoints`` frames of the newest; None when the newest is over ``max_gap`` away
    or fewer than two remain."""
    last = hist[-npoints:]
    if not last or abs(frame - last[-1][0]) > max_gap:
        return None
    use = [(f, X) for f, X in last if abs(last[-1][0] - f) < 2 * npoints]
    if len(use) < 2:
        return None
    f = np.array([a for a, _ in use], float)
    X = np.array([b for _, b in use])
    fit = [np.polyval(np.polyfit(f, X[:, j], 1), frame) for j in range(3)]
    return np.array(fit), abs(frame - use[-1][0]), len(use)


@pytest.mark.parametrize("order", ["forward", "backward", "gappy", "stale"])
def test_track_predict_is_the_least_squares_line(order):
    from throwcli.stages.roi import track_predict

    rng = np.random.default_rng(len(order))
    frames = {"forward": list(range(3, 13)), "backward": list(range(30, 20, -1)),
              "gappy": [1, 2, 3, 9, 10, 14, 15], "stale": [1, 2]}[order]
    X0, v = np.array([0.1, -0.2, 2.5]), np.array([0.003, 0.02, -0.04])
    hist = [(f, X0 + v * f + rng.normal(0, 1e-3, 3)) for f in frames]
    for target in (frames[-1] + 1, frames[-1] + 3, frames[-1] - 2, frames[-1] + 9):
        ref = _predict_ref(hist, target, config.PREDICT_POINTS, config.GATE_MAX_GAP)
        hf = np.array([f for f, _ in hist], np.int64)
        hX = np.array([X for _, X in hist])
        out = np.zeros(3)
        gap, used = track_predict(hf, hX, len(hist), target, config.PREDICT_POINTS, config.GATE_MAX_GAP, out)
        if ref is None:
            assert used == 0
            continue
        np.testing.assert_allclose(out, ref[0], rtol=0, atol=1e-12)
        assert (gap, used) == (ref[1], ref[2])
    assert track_predict(np.zeros(4, np.int64), np.zeros((4, 3)), 0, 5, 6, 4, np.zeros(3)) == (0, 0)
