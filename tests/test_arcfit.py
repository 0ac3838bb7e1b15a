"""The fixed-radius circle fit (stages/arcfit.py) against a plain-numpy reference written from
its equations (Tukey-weighted Gauss-Newton on ``|p - c| - r`` with a shrinking band), against
the truth on partly hidden rims, and the conditioning against its closed form."""

import math

import numpy as np
import pytest

from throwcli.errors import ParameterError
from throwcli.stages.arcfit import arc_centre


def ring(shape, cx, cy, r, a0=0.0, a1=2 * math.pi, clutter=0, seed=0):
    """An edge map with the pixels nearest to the arc from a0 to a1 of circle (cx, cy, r) set,
    and ``clutter`` random edge pixels inside the circle (texture, a seam)."""
    e = np.zeros(shape, np.uint8)
    n = int(8 * r * (a1 - a0))
    for a in np.linspace(a0, a1, n, endpoint=False):
        e[int(round(cy + r * math.sin(a))), int(round(cx + r * math.cos(a)))] = 255
    rng = np.random.default_rng(seed)
    k = 0
    while k < clutter:
        x, y = rng.uniform(-r, r, 2)
        if x * x + y * y < (0.7 * r) ** 2:
            e[int(round(cy + y)), int(round(cx + x))] = 255
            k += 1
    return e


def reference(edges, cx, cy, r, band0, band_min, iters):
    """The same estimator in plain numpy, from the module's equations."""
    ys, xs = np.nonzero(edges)
    P = np.column_stack([xs, ys]).astype(float)
    c = np.array([cx, cy], float)
    band = band0
    reach = r + band0 + 1.0
    box = (P[:, 0] >= math.floor(cx - reach)) & (P[:, 0] <= math.ceil(cx + reach)) \
        & (P[:, 1] >= math.floor(cy - reach)) & (P[:, 1] <= math.ceil(cy + reach))
    P = P[box]
    for _ in range(iters):
        D = P - c
        d = np.hypot(D[:, 0], D[:, 1])
        e = d - r
        m = (np.abs(e) < band) & (d > 1e-9)
        w = (1 - (e[m] / band) ** 2) ** 2
        N = D[m] / d[m, None]
        A = (N * w[:, None]).T @ N
        b = (N * (w * e[m])[:, None]).sum(axis=0)
        step = np.linalg.solve(A, b)
        c = c + step
        if band <= band_min and step @ step < 1e-6:
            break
        band = max(band_min, 0.6 * band)
    return c


@pytest.mark.parametrize("cx,cy,r,a0,a1,clutter", [
    (40.3, 38.7, 18.0, 0.0, 2 * math.pi, 0),
    (40.3, 38.7, 18.0, 0.3, 0.3 + math.pi, 40),   # half the rim hidden, texture inside
    (52.6, 47.2, 30.5, -1.0, 1.2, 60),            # a third of the rim
])
def test_matches_the_reference_and_the_truth(cx, cy, r, a0, a1, clutter):
    e = ring((100, 100), cx, cy, r, a0, a1, clutter)
    start = (cx + 2.5, cy - 2.0)  # the free fit's typical error on such a rim
    got = arc_centre(e, *start, r, band0=5.0, band_min=1.5, iters=12)
    assert got is not None
    ref = reference(e, *start, r, 5.0, 1.5, 12)
    assert np.allclose(got[:2], ref, atol=1e-9)
    # pixel-rounded rim: the centre within a quarter px of the truth
    assert math.hypot(got[0] - cx, got[1] - cy) < 0.25


def test_a_free_fit_is_biased_where_the_fixed_radius_is_not():
    # why the refit exists: half a rim plus texture inside pulls a free least-squares circle
    # (scipy, from the same pixels near the rim) smaller and towards the visible side
    from scipy.optimize import least_squares

    cx, cy, r = 50.4, 49.6, 20.0
    e = ring((100, 100), cx, cy, r, 0.0, math.pi, clutter=0)
    e[int(round(cy - 16)), 44:57] = 255  # a seam inside the ball, on the hidden side
    ys, xs = np.nonzero(e)
    P = np.column_stack([xs, ys]).astype(float)
    near = np.abs(np.hypot(*(P - [cx, cy]).T) - r) < 5  # what a band around the circle holds
    free = least_squares(lambda p: np.hypot(*(P[near] - p[:2]).T) - p[2], [cx, cy, r], loss="soft_l1").x
    fixed = arc_centre(e, cx + 1, cy - 1.5, r)
    assert math.hypot(fixed[0] - cx, fixed[1] - cy) < 0.3
    assert math.hypot(free[0] - cx, free[1] - cy) > 1.0


@pytest.mark.parametrize("theta", [2 * math.pi, math.pi, math.pi / 2])
def test_conditioning_is_the_smaller_eigenvalue_per_weight(theta):
    # for an arc of angle theta with uniform weight: 1/2 - sin(theta)/(2 theta)
    cx, cy, r = 60.0, 60.0, 40.0
    e = ring((130, 130), cx, cy, r, 0.0, theta)
    got = arc_centre(e, cx, cy, r)
    want = 0.5 - math.sin(theta) / (2 * theta)
    assert got is not None
    assert abs(got[2] - want) < 0.03


def test_no_points_near_the_circle_gives_none():
    e = np.zeros((60, 60), np.uint8)
    e[5, 5] = e[6, 6] = 255
    assert arc_centre(e, 30.0, 30.0, 10.0) is None


@pytest.mark.parametrize("kw,name", [
    (dict(r=0.0), "r"), (dict(r=float("nan")), "r"), (dict(band0=-1.0), "band0"),
    (dict(band0=1.0, band_min=2.0), "band_min"), (dict(iters=0), "iters"),
])
def test_parameters_are_checked(kw, name):
    args = dict(edges=np.zeros((10, 10), np.uint8), cx=5.0, cy=5.0, r=3.0)
    args.update(kw)
    with pytest.raises(ParameterError) as exc:
        arc_centre(**args)
    assert exc.value.param == name


def test_edges_must_be_2d_uint8():
    with pytest.raises(ParameterError) as exc:
        arc_centre(np.zeros((10, 10)), 5.0, 5.0, 3.0)
    assert exc.value.param == "edges"
