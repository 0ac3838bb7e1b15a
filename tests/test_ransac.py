"""RANSAC circle detection (thesis 3.7), its random numbers and the least-squares refinement."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from naive_circles import (
    canny_points,
    circle_pixels_ref,
    circumcircle_ref,
    lsq_circle_ref,
    random_index_ref,
    ransac_scores_ref,
    reference_u64,
    render_disk,
)

from throwcli.errors import ParameterError
from throwcli.stages.circle_draw import circle_pixels
from throwcli.stages.fit import fit_circle, kasa_fit, refine_circle
from throwcli.stages.ransac import (
    RansacWorkspace,
    circumcircle,
    fits_from_out,
    ransac_circle,
    ransac_pair,
)
from throwcli.stages.rng import (
    random_index,
    random_u64,
    random_uniform,
    seed_to_u64,
    stream_key,
)
from throwcli.types import CIRCLE_BAD_WINDOW, CIRCLE_NO_EDGES, CIRCLE_NONE, CIRCLE_TOO_FEW

# --- random numbers ----------------------------------------------------------------------


def test_splitmix_known_value_and_python_reference():
    # SplitMix64 seeded with 0: first output (Vigna's reference implementation)
    assert int(random_u64(np.uint64(0), 0)) == 0xE220A8397B1DCDAF
    for seed in (0, 1, 12345, -1, 2**63 + 5):
        for stream in (0, 1):
            key = np.uint64(stream_key(seed_to_u64(seed), np.uint64(stream)))
            for counter in (0, 1, 2, 3071, 10**9):
                assert int(random_u64(key, counter)) == reference_u64(seed, stream, counter)


def test_random_index_range_and_uniformity():
    key = np.uint64(stream_key(seed_to_u64(7), np.uint64(0)))
    n = 37
    idx = np.array([random_index(key, c, n) for c in range(37000)])
    assert idx.min() == 0 and idx.max() == n - 1
    counts = np.bincount(idx, minlength=n)
    chi2 = ((counts - 1000.0) ** 2 / 1000.0).sum()
    assert chi2 < 80  # 36 degrees of freedom: p < 1e-4 above this
    assert random_index(key, 5, n) == random_index_ref(7, 0, 5, n)
    u = np.array([random_uniform(key, c) for c in range(2000)])
    assert u.min() >= 0 and u.max() < 1 and abs(u.mean() - 0.5) < 0.03


# --- closed-form circle and least squares ------------------------------------------------


def test_circumcircle_analytic_and_random():
    assert circumcircle(1.0, 0.0, 0.0, 1.0, -1.0, 0.0) == (0.0, 0.0, 1.0, True)
    cx, cy, r, ok = circumcircle(3.0, 7.0, 8.0, 2.0, 13.0, 7.0)
    assert ok and (cx, cy, r) == (8.0, 7.0, 5.0)
    rng = np.random.default_rng(2)
    for _ in range(50):
        p = rng.uniform(0, 300, (3, 2))
        cx, cy, r, ok = circumcircle(*p.ravel())
        assert ok
        np.testing.assert_allclose((cx, cy, r), circumcircle_ref(*p), rtol=1e-9, atol=1e-7)
    assert not circumcircle(0.0, 0.0, 1.0, 1.0, 2.0, 2.0)[3]
    assert not circumcircle(5.0, 5.0, 5.0, 5.0, 9.0, 1.0)[3]


def test_fit_exact_circle_and_against_scipy():
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    pts = np.stack([12.5 + 30 * np.cos(t), -4.25 + 30 * np.sin(t)], 1)
    np.testing.assert_allclose(fit_circle(pts), (12.5, -4.25, 30.0), atol=1e-9)
    rng = np.random.default_rng(4)
    for arc in (2 * np.pi, np.pi, 1.2):
        t = rng.uniform(0, arc, 200)
        pts = np.stack([150 + 40 * np.cos(t), 120 + 40 * np.sin(t)], 1) + rng.normal(0, 0.7, (200, 2))
        np.testing.assert_allclose(fit_circle(pts, iters=30), lsq_circle_ref(pts), atol=1e-6)
    with pytest.raises(ValueError):
        fit_circle(np.array([[0, 0], [1, 1], [2, 2]]))


def test_refine_selects_band_and_recovers_subpixel_circle():
    rng = np.random.default_rng(6)
    t = rng.uniform(0, 2 * np.pi, 400)
    ring = np.stack([70.3 + 25.6 * np.cos(t), 64.8 + 25.6 * np.sin(t)], 1)
    clutter = rng.uniform(0, 140, (150, 2))
    pts = np.rint(np.concatenate([ring, clutter])).astype(np.int32)
    x, y, r, ok = refine_circle(pts, len(pts), 71.0, 64.0, 26.0, 1.5, 2, 8, 3.0)
    assert ok and math.hypot(x - 70.3, y - 64.8) < 0.1 and abs(r - 25.6) < 0.1
    # no points near the start: the detection is kept
    assert refine_circle(pts, len(pts), 500.0, 500.0, 5.0, 1.5, 2, 8, 3.0) == (500.0, 500.0, 5.0, False)
    # a fit that moves further than max_shift is rejected
    assert refine_circle(pts, len(pts), 71.0, 64.0, 26.0, 1.5, 2, 8, 0.05) == (71.0, 64.0, 26.0, False)
    cx, cy, cr, m, ok = kasa_fit(pts, 3, 0.0, 0.0, 0.0, np.inf)
    assert m == 3


# --- RANSAC kernel against the numpy rule ------------------------------------------------


def _noisy(seed, r=28.0, shape=(150, 150), sigma=5.0):
    rng = np.random.default_rng(seed)
    cx, cy = shape[1] / 2 + rng.uniform(-5, 5), shape[0] / 2 + rng.uniform(-5, 5)
    img = render_disk(*shape, cx, cy, r, fg=160, bg=60, noise_sigma=sigma, rng=rng)
    e, pts = canny_points(img, 20, 50)
    return e, pts, cx, cy


@pytest.mark.parametrize("draw", ["pythagoras", "trig"])
@pytest.mark.parametrize("tol", [0.0, 1.0, 2.0])
def test_trial_scores_equal_numpy_reference(draw, tol):
    e, pts, _, _ = _noisy(1, r=18.0, shape=(80, 90))
    ws = RansacWorkspace(e.shape, 96, 1)
    ransac_circle(pts, e, 12, 24, trials=96, seed=9, inlier_tol=tol, draw=draw, workspace=ws, image_index=1)
    ref = ransac_scores_ref(pts, e.shape, 12, 24, 96, 9, tol, draw, stream=1)
    np.testing.assert_array_equal(ws.scores[:96], ref)
    assert (ref >= 0).sum() > 20


def test_same_result_with_one_and_two_threads():
    e0, p0, *_ = _noisy(2)
    e1, p1, *_ = _noisy(3, r=31.0)
    n = max(len(p0), len(p1))
    pts = np.zeros((2, n, 2), np.int32)
    pts[0, : len(p0)] = p0
    pts[1, : len(p1)] = p1
    args = (pts, np.array([len(p0), len(p1)]), np.stack([e0, e1]), np.array([20.0, 24.0]), np.array([34.0, 38.0]))
    n0 = numba.get_num_threads()
    res = []
    try:
        for nt in (1, 2, 1):
            numba.set_num_threads(nt)
            ws = RansacWorkspace(e0.shape, 1024)
            out = ransac_pair(*args, trials=1024, seed=5, workspace=ws)
            res.append((out.copy(), ws.scores[:2048].copy()))
    finally:
        numba.set_num_threads(n0)
    for out, scores in res[1:]:
        np.testing.assert_array_equal(out, res[0][0])
        np.testing.assert_array_equal(scores, res[0][1])
    # the pair equals the two single-image runs on their streams
    left = ransac_circle(p0, e0, 20, 34, seed=5, image_index=0)
    right = ransac_circle(p1, e1, 24, 38, seed=5, image_index=1)
    assert fits_from_out(res[0][0]) == [left, right]


def test_pair_reuses_out_and_workspace():
    e, p, cx, cy = _noisy(4)
    pts = np.stack([p, p])
    out = np.empty((2, 5))
    ws = RansacWorkspace(e.shape)
    r1 = ransac_pair(pts, np.array([len(p), len(p)]), np.stack([e, e]), np.array([20.0, 20.0]), np.array([35.0, 35.0]), out=out, workspace=ws)
    assert r1 is out
    first = out.copy()
    ransac_pair(pts, np.array([len(p), len(p)]), np.stack([e, e]), np.array([20.0, 20.0]), np.array([35.0, 35.0]), out=out, workspace=ws)
    np.testing.assert_array_equal(out, first)
    ws.stamp = 2**31 - 2  # the next call wraps the stamp and clears the masks
    ransac_pair(pts, np.array([len(p), len(p)]), np.stack([e, e]), np.array([20.0, 20.0]), np.array([35.0, 35.0]), out=out, workspace=ws)
    np.testing.assert_array_equal(out, first)
    assert ws.stamp == 1


# --- accuracy ----------------------------------------------------------------------------


@pytest.mark.parametrize("r", [15.0, 22.7, 31.2, 44.5, 60.0])
@pytest.mark.parametrize("draw", ["pythagoras", "trig"])
def test_clean_circles_subpixel(r, draw):
    rng = np.random.default_rng(int(r * 10))
    cx, cy = 80 + rng.uniform(-4, 4, 2)
    e, pts = canny_points(render_disk(160, 160, cx, cy, r))
    f = ransac_circle(pts, e, r - 5, r + 5, draw=draw)
    assert f.ok and f.score >= 0.9 * len(circle_pixels(f.x, f.y, f.r))
    assert np.hypot(f.x - cx, f.y - cy) < 0.5
    assert abs(f.r - r) < 0.5
    raw = ransac_circle(pts, e, r - 5, r + 5, draw=draw, refine=False)
    assert np.hypot(raw.x - cx, raw.y - cy) < 1.5


def test_noisy_circles_within_one_pixel_and_seeds():
    good = 0
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        r = rng.uniform(15, 60)
        cx, cy = 80 + rng.uniform(-5, 5, 2)
        img = render_disk(160, 160, cx, cy, r, fg=160, bg=60, noise_sigma=5, rng=rng)
        e, pts = canny_points(img, 20, 50)
        f = ransac_circle(pts, e, r - 5, r + 5, seed=seed)
        good += f.ok and np.hypot(f.x - cx, f.y - cy) <= 1.0
    assert good >= 19
    # other seeds draw other triples but stay accurate
    e, pts, cx, cy = _noisy(8)
    ws = RansacWorkspace(e.shape, 1024, 1)
    scores, fits = [], []
    for seed in (0, 1, 2):
        fits.append(ransac_circle(pts, e, 20, 35, seed=seed, workspace=ws))
        scores.append(ws.scores[:1024].copy())
    assert not np.array_equal(scores[0], scores[1]) and not np.array_equal(scores[1], scores[2])
    assert all(np.hypot(f.x - cx, f.y - cy) < 0.5 for f in fits)


# --- degenerate input --------------------------------------------------------------------


def test_degenerate_inputs_give_statuses():
    e = np.zeros((100, 100), np.uint8)
    none = np.zeros((0, 2), np.int32)
    assert ransac_circle(none, e, 10, 20).status == CIRCLE_NO_EDGES
    two = np.array([[10, 10], [50, 60]], np.int32)
    assert ransac_circle(two, e, 10, 20).status == CIRCLE_TOO_FEW
    line = np.array([[x, 40] for x in range(10, 90)], np.int32)
    assert ransac_circle(line, e, 5, 40).status == CIRCLE_NONE
    diag = np.array([[x, x] for x in range(10, 90)], np.int32)
    assert ransac_circle(diag, e, 5, 40, inlier_tol=0).status == CIRCLE_NONE
    _, pts, _, _ = _noisy(0, shape=(100, 100), r=20.0)
    for lo, hi in ((20, 10), (0.5, 10), (0, 10), (50, 60), (60, 200), (np.nan, 20), (10, np.nan)):
        assert ransac_circle(pts, e, lo, hi).status == CIRCLE_BAD_WINDOW, (lo, hi)
    assert ransac_circle(pts, e, 15, 500).ok  # rmax clipped to the image
    # one bad side does not spoil the other
    p = np.zeros((2, len(pts), 2), np.int32)
    p[0] = pts
    out = ransac_pair(p, np.array([len(pts), 0]), np.stack([e, e]), np.array([15.0, 15.0]), np.array([25.0, 25.0]))
    left, right = fits_from_out(out)
    assert left.ok and right.status == CIRCLE_NO_EDGES and np.isnan(right.x)
    for kwargs in ({"inlier_tol": -1}, {"trials": 0}, {"draw": "bresenham"}):
        with pytest.raises(ParameterError) as err:  # a ValueError naming the parameter
            ransac_circle(pts, e, 10, 20, **kwargs)
        assert err.value.param == next(iter(kwargs)) and isinstance(err.value, ValueError)


def test_many_frames_per_call_equal_each_frames_pair():
    """ransac_frames_prepared: frame s (images 2s, 2s+1) with seed seeds[s] gives exactly
    ransac_pair's result for that frame alone, and its trial scores."""
    from throwcli.stages.ransac import ransac_frames_prepared
    from throwcli.stages.rng import seed_to_u64

    imgs = [_noisy(10 + k, r=22.0 + k) for k in range(6)]
    n = max(len(p) for _, p, _, _ in imgs)
    pts = np.zeros((6, n, 2), np.int32)
    for k, (_, p, _, _) in enumerate(imgs):
        pts[k, : len(p)] = p
    npts = np.array([len(p) for _, p, _, _ in imgs], np.int64)
    lo = np.array([14.0, 15.0, 16.0, 17.0, 18.0, 40.0])  # the last window misses the ball
    hi = lo + 14.0
    seeds = [3, 17, 2**40 + 5]
    out = np.zeros((6, 5))
    ws = RansacWorkspace(imgs[0][0].shape, 256, 6)
    ransac_frames_prepared(pts, npts, imgs[0][0].shape, lo, hi, 256, np.array([seed_to_u64(s) for s in seeds]),
                           1.0, "pythagoras", True, out, ws)
    edges = np.stack([e for e, _, _, _ in imgs])
    for s, seed in enumerate(seeds):
        i = slice(2 * s, 2 * s + 2)
        one = RansacWorkspace(imgs[0][0].shape, 256, 2)
        ref = ransac_pair(pts[i], npts[i], edges[i], lo[i], hi[i], trials=256, seed=seed, workspace=one)
        np.testing.assert_array_equal(out[i], ref)
        np.testing.assert_array_equal(ws.scores[2 * s * 256: (2 * s + 2) * 256], one.scores[:512])
    assert len({tuple(out[k, :3]) for k in range(6)}) == 6


# --- pruned trials (RansacWorkspace.prune): the same winner, scores completed on demand ----
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pruned_trials_keep_the_winner_and_complete_to_the_full_scores(seed):
    from throwcli.stages.ransac import PRUNED, complete_scores, ransac_candidates

    e0, p0, *_ = _noisy(20 + seed)
    e1, p1, *_ = _noisy(30 + seed, r=31.0)
    n = max(len(p0), len(p1))
    pts = np.zeros((2, n, 2), np.int32)
    pts[0, : len(p0)] = p0
    pts[1, : len(p1)] = p1
    npts = np.array([len(p0), len(p1)])
    args = (pts, npts, np.stack([e0, e1]), np.array([20.0, 24.0]), np.array([34.0, 38.0]))
    n0 = numba.get_num_threads()
    try:
        for threads in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(threads)  # the pruning runs per image: threads <= images
            plain = RansacWorkspace(e0.shape, 1024)
            pruned = RansacWorkspace(e0.shape, 1024)
            pruned.prune = True
            a = ransac_pair(*args, trials=1024, seed=seed, workspace=plain).copy()
            b = ransac_pair(*args, trials=1024, seed=seed, workspace=pruned).copy()
            np.testing.assert_array_equal(a, b)
            ref = plain.scores[:2048].copy()  # every trial counted (checked against numpy above)
            s = pruned.scores[:2048].copy()
            cut = s == PRUNED
            assert cut.sum() > 200  # most trials stop early
            np.testing.assert_array_equal(s[~cut], ref[~cut])
            for i in range(2):  # a pruned trial could not beat an earlier one
                r, c = ref[i * 1024: (i + 1) * 1024], cut[i * 1024: (i + 1) * 1024]
                best_before = np.maximum.accumulate(np.concatenate([[-1], r[:-1]]))
                assert np.all(r[c] <= best_before[c])
            ca = ransac_candidates(pts, npts, args[3], args[4], seed, plain, 1024)
            cb = ransac_candidates(pts, npts, args[3], args[4], seed, pruned, 1024)  # completes them
            np.testing.assert_array_equal(pruned.scores[:2048], ref)
            for x, y in zip(ca, cb):
                np.testing.assert_array_equal(x, y)
            complete_scores(pts, npts, lambda i: stream_key(seed_to_u64(seed), np.uint64(i)), pruned.scores,
                            1024, pruned.mask, pruned.stamp)  # nothing left to do
            np.testing.assert_array_equal(pruned.scores[:2048], ref)
    finally:
        numba.set_num_threads(n0)


def test_bounded_count_equals_the_drawn_circle_count():
    """count_hits_bounded: the numpy count of the drawn pixels on the mask, or PRUNED only
    where that count is <= best."""
    from throwcli.stages.ransac import PRUNED, count_hits_bounded

    rng = np.random.default_rng(3)
    mask = (rng.random((70, 90)) < 0.6).astype(np.int32) * 7
    for _ in range(300):
        cx, cy, r = rng.uniform(-10, 100), rng.uniform(-10, 80), rng.uniform(1, 50)
        pix = circle_pixels_ref(cx, cy, r, "pythagoras")
        ok = (pix[:, 0] >= 0) & (pix[:, 0] < 90) & (pix[:, 1] >= 0) & (pix[:, 1] < 70)
        true = int((mask[pix[ok, 1], pix[ok, 0]] == 7).sum())
        assert count_hits_bounded(cx, cy, r, mask, np.int32(7), -1) == true
        for best in (0, true - 3, true - 1, true, true + 1, true + 20):
            got = count_hits_bounded(cx, cy, r, mask, np.int32(7), best)
            assert got == true or (got == PRUNED and true <= best), (cx, cy, r, best, got, true)
