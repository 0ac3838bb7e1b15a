"""Circle drawing (thesis 3.6.3) and the Hough circle transform (3.6) against numpy references."""

from __future__ import annotations

import cv2
import numba
import numpy as np
import pytest
from naive_circles import (
    canny_points,
    circle_pixels_ref,
    hough_accumulator_ref,
    is_closed_8_curve,
    midpoint_circle,
    render_disk,
)

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages.circle_draw import (
    DRAW_METHODS,
    DRAW_PYTHAGORAS,
    DRAW_TRIG,
    circle_pixels,
    count_circle_hits,
    max_circle_pixels,
)
from throwcli.stages.hough import STRATEGIES, HoughWorkspace, hough_circle, hough_votes
from throwcli.types import CIRCLE_BAD_WINDOW, CIRCLE_NO_EDGES, CIRCLE_NONE, CIRCLE_TOO_FEW

DRAWS = config.CIRCLE_DRAWS


def test_vocabularies_come_from_config():
    assert STRATEGIES == config.HOUGH_STRATEGIES == ("straightforward", "edge-queue", "inverse")
    # the kernels' method codes pair with config's names
    assert DRAW_METHODS == {"pythagoras": DRAW_PYTHAGORAS, "trig": DRAW_TRIG}


def _set(pix):
    return {tuple(p) for p in np.asarray(pix).tolist()}


# --- drawing -----------------------------------------------------------------------------


def test_trig_and_pythagoras_draw_the_midpoint_circle_r1_to_80():
    for r in range(1, 81):
        pyth = circle_pixels(0, 0, r, "pythagoras")
        trig = circle_pixels(0, 0, r, "trig")
        assert _set(pyth) == _set(trig) == midpoint_circle(r), r
        assert len(pyth) == len(trig) <= max_circle_pixels(float(r))
        unique, n8, n4 = is_closed_8_curve(pyth)
        # no duplicates, one 8-connected curve, which splits the plane into inside and outside
        assert unique and n8 == 1 and n4 == 2, r


def test_drawing_real_centres_matches_numpy_rule_and_stays_closed():
    rng = np.random.default_rng(3)
    for _ in range(150):
        cx, cy = rng.uniform(-20, 20, 2)
        r = rng.uniform(2, 80)
        for draw in DRAWS:
            pix = circle_pixels(cx, cy, r, draw)
            ref = circle_pixels_ref(cx, cy, r, draw)
            assert _set(pix) == _set(ref) and len(pix) == len(ref)
            unique, n8, n4 = is_closed_8_curve(pix)
            assert unique and n8 == 1 and n4 == 2, (cx, cy, r, draw)


def test_drawing_close_to_cv2_circle():
    # OpenCV 5 draws a slightly different 8-connected circle (its axis pixels stick out);
    # every pixel of either lies within one pixel (Chebyshev) of the other.
    for r in (3, 7, 12, 25, 40, 63, 80):
        img = np.zeros((2 * r + 11, 2 * r + 11), np.uint8)
        c = r + 5
        cv2.circle(img, (c, c), r, 255, 1, cv2.LINE_8)
        cvp = np.argwhere(img)[:, ::-1] - c
        ours = circle_pixels(0, 0, r)
        d = np.abs(cvp[:, None, :] - ours[None, :, :]).max(-1)
        assert d.min(1).max() <= 1 and d.min(0).max() <= 1, r
        assert abs(len(cvp) - len(ours)) <= 0.1 * len(ours) + 8


def test_count_hits_equals_drawn_pixels_on_mask():
    rng = np.random.default_rng(5)
    mask = (rng.random((90, 110)) < 0.3).astype(np.int32) * 7
    for _ in range(100):
        cx, cy = rng.uniform(-10, 120, 2)
        r = rng.uniform(1, 60)
        for code, draw in ((DRAW_PYTHAGORAS, "pythagoras"), (DRAW_TRIG, "trig")):
            pix = circle_pixels(cx, cy, r, draw)
            ok = (pix[:, 0] >= 0) & (pix[:, 0] < 110) & (pix[:, 1] >= 0) & (pix[:, 1] < 90)
            expect = int((mask[pix[ok, 1], pix[ok, 0]] == 7).sum())
            assert count_circle_hits(cx, cy, r, code, mask, 7) == expect


# --- Hough votes ---------------------------------------------------------------------------


def _vote_image():
    """A circle near the border plus scattered edge pixels on a non-square image."""
    rng = np.random.default_rng(11)
    e = np.zeros((72, 80), np.uint8)
    for x, y in circle_pixels(20.4, 30.2, 11.6):
        if 0 <= x < 80 and 0 <= y < 72:
            e[y, x] = 255
    e[rng.integers(0, 72, 60), rng.integers(0, 80, 60)] = 255
    e[0, 0] = e[71, 79] = e[0, 79] = 255
    return e


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("draw", DRAWS)
def test_votes_equal_numpy_reference(strategy, draw):
    e = _vote_image()
    ref = hough_accumulator_ref(e, 6, 16)
    acc = hough_votes(e, 6, 16, strategy=strategy, draw=draw)
    np.testing.assert_array_equal(acc, ref)
    pts = np.ascontiguousarray(np.argwhere(e)[:, ::-1], dtype=np.int32)
    np.testing.assert_array_equal(hough_votes(e, 5.5, 16.9, strategy=strategy, draw=draw, points=pts), ref)


def test_all_strategies_and_draws_find_the_same_circle():
    img = render_disk(120, 130, 61.3, 58.8, 24.6)
    e, pts = canny_points(img)
    fits = [
        hough_circle(e, 20, 30, strategy=s, draw=d, points=p)
        for s in STRATEGIES
        for d in DRAWS
        for p in (pts, None)
    ]
    assert all(f.ok for f in fits)
    assert len({(f.x, f.y, f.r, f.score) for f in fits}) == 1
    assert np.hypot(fits[0].x - 61.3, fits[0].y - 58.8) < 0.5


def test_tie_break_lowest_row_then_column():
    e = np.zeros((80, 90), np.uint8)
    for cx, cy in ((60, 40), (20, 40), (45, 55)):
        for x, y in circle_pixels(cx, cy, 10):
            e[y, x] = 255
    f = hough_circle(e, 10, 10, refine=False)
    assert (f.x, f.y, f.r) == (20.0, 40.0, 10.0)
    for x, y in circle_pixels(70, 15, 10):
        e[y, x] = 255
    f = hough_circle(e, 9, 11, refine=False, strategy="inverse")
    assert (f.x, f.y, f.r) == (70.0, 15.0, 10.0)


# --- accuracy ----------------------------------------------------------------------------


@pytest.mark.parametrize("r", [15.0, 22.7, 31.2, 44.5, 60.0])
def test_clean_circles_subpixel(r):
    rng = np.random.default_rng(int(r * 10))
    cx, cy = 80 + rng.uniform(-4, 4, 2)
    e, pts = canny_points(render_disk(160, 160, cx, cy, r))
    f = hough_circle(e, r - 5, r + 5, points=pts)
    assert f.ok
    assert np.hypot(f.x - cx, f.y - cy) < 0.5
    assert abs(f.r - r) < 0.5
    raw = hough_circle(e, r - 5, r + 5, points=pts, refine=False)
    assert raw.x == round(raw.x) and np.hypot(raw.x - cx, raw.y - cy) < 1.5


def test_noisy_circles_within_one_pixel():
    good = 0
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        r = rng.uniform(15, 60)
        cx, cy = 80 + rng.uniform(-5, 5, 2)
        img = render_disk(160, 160, cx, cy, r, fg=160, bg=60, noise_sigma=5, rng=rng)
        e, pts = canny_points(img, 20, 50)
        f = hough_circle(e, r - 5, r + 5, points=pts)
        good += f.ok and np.hypot(f.x - cx, f.y - cy) <= 1.0
    assert good >= 19


# --- workspace, threads, degenerate input ------------------------------------------------


def test_workspace_reused_and_grown():
    e, pts = canny_points(render_disk(100, 100, 50.2, 49.7, 20))
    ws = HoughWorkspace((100, 100), max_radii=11)
    acc = ws.acc
    a = hough_circle(e, 15, 25, points=pts, workspace=ws)
    b = hough_circle(e, 15, 25, points=pts, workspace=ws)
    assert a == b and ws.acc is acc
    c = hough_circle(e, 10, 30, points=pts, workspace=ws)
    assert ws.acc.shape[0] == 21 and (c.x, c.y) == (a.x, a.y)


def test_same_result_with_one_and_two_threads():
    e, pts = canny_points(render_disk(120, 120, 60.4, 57.1, 30, noise_sigma=5), 20, 50)
    n0 = numba.get_num_threads()
    try:
        out = []
        for n in (1, 2):
            numba.set_num_threads(n)
            out.append([hough_circle(e, 25, 35, strategy=s) for s in STRATEGIES])
    finally:
        numba.set_num_threads(n0)
    assert out[0] == out[1]


def test_degenerate_inputs_give_statuses():
    empty = np.zeros((100, 100), np.uint8)
    assert hough_circle(empty, 10, 20).status == CIRCLE_NO_EDGES
    flat = cv2.Canny(np.full((100, 100), 128, np.uint8), 20, 50)
    assert hough_circle(flat, 10, 20, strategy="inverse").status == CIRCLE_NO_EDGES
    two = empty.copy()
    two[10, 10] = two[50, 60] = 255
    assert hough_circle(two, 10, 20).status == CIRCLE_TOO_FEW
    three = empty.copy()
    three[10, 10] = three[50, 60] = three[90, 5] = 255
    assert hough_circle(three, 10, 12).status == CIRCLE_NONE  # at most 1 vote per cell
    e, pts = canny_points(render_disk(100, 100, 50, 50, 20))
    for lo, hi in ((20, 10), (0.5, 10), (0, 10), (50, 60), (60, 200), (np.nan, 20)):
        assert hough_circle(e, lo, hi, points=pts).status == CIRCLE_BAD_WINDOW, (lo, hi)
    # rmax beyond the image is clipped, not an error
    assert hough_circle(e, 18, 500, points=pts).ok
    with pytest.raises(ParameterError) as err:
        hough_votes(e, 20, 10)
    assert err.value.param == "rmin"
    with pytest.raises(ParameterError) as err:
        hough_circle(e, 10, 20, strategy="fast")
    assert err.value.param == "strategy"
    with pytest.raises(ParameterError) as err:
        hough_circle(e, 10, 20, draw="bresenham")
    assert err.value.param == "draw"
