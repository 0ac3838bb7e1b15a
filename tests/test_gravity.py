"""The physics check against an independent reference: plain-numpy ballistic tracks.

The reference integrates a = g - kd |v| v (+ a Magnus-like lift) with small explicit steps,
independently of throwcli's simulator, then samples it at a frame rate, adds Gaussian noise
and false detections, and damages it the ways the check must name: millimetres, a wrong fps,
a rotated frame, left-camera coordinates, too few points.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from throwcli.errors import ParameterError
from throwcli.stages.gravity import GravityCheck, check_gravity

G = 9.81


def ballistic(n=60, fps=110.0, v0=(-3.9, 0.0, 3.6), p0=(2.5, 0.0, 0.8), kd=0.0204, lift=0.0, steps=10):
    """Positions (n, 3) at t = i / fps of a ball under gravity, quadratic drag and lift (RK4)."""

    def acc(v):
        s = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
        # lift = lift |v| (y_hat x v): backspin about +y
        return (-kd * s * v[0] + lift * s * v[2], -kd * s * v[1], -G - kd * s * v[2] - lift * s * v[0])

    h = 1.0 / fps / steps
    y = list(p0) + list(v0)
    out = np.empty((n, 3))

    def f(y):
        return y[3:] + list(acc(y[3:]))

    for i in range(n):
        out[i] = y[:3]
        for _ in range(steps):
            k1 = f(y)
            k2 = f([a + 0.5 * h * b for a, b in zip(y, k1)])
            k3 = f([a + 0.5 * h * b for a, b in zip(y, k2)])
            k4 = f([a + h * b for a, b in zip(y, k3)])
            y = [a + h / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)]
    return np.arange(n) / fps, out


def noisy(P, sigma, seed=0):
    return P + np.random.default_rng(seed).normal(0.0, sigma, P.shape)


def test_clean_ballistic_with_drag_is_ok():
    t, P = ballistic()
    c = check_gravity(t, P)
    assert isinstance(c, GravityCheck)
    assert c.verdict == "ok", c.reason
    assert c.n_points == c.n_inliers == 60
    # drag makes the fitted |a| a little different from g, but within the air's bound
    assert abs(c.magnitude - G) < c.tolerance
    assert c.angle_deg < 10


def test_fast_throw_with_lift_is_still_ok():
    # 9 m/s with heavy drag and lift: ~2-3 m/s^2 of air, covered by the v^2 bound
    t, P = ballistic(n=40, v0=(-7.0, 0.5, 5.5), kd=0.03, lift=0.012)
    c = check_gravity(t, P)
    assert c.verdict == "ok", c.reason


def test_noise_and_outliers_are_rejected_robustly():
    t, P = ballistic()
    Q = noisy(P, 0.002)
    bad = [5, 17, 33, 41, 50]
    Q[bad] += np.array([0.3, -0.2, 0.25])  # false detections: 30 cm off
    c = check_gravity(t, Q)
    assert c.verdict == "ok", c.reason
    assert c.n_inliers <= 60 - len(bad)
    assert abs(c.acceleration[2] + G) < 1.5
    # a plain least-squares fit is thrown far off by the same outliers
    a_ls = 2 * np.polyfit(t, Q[:, 2], 2)[0]
    assert abs(a_ls + G) > abs(c.acceleration[2] + G)


def test_nan_rows_are_skipped():
    t, P = ballistic()
    P[[3, 4, 20]] = np.nan
    c = check_gravity(t, P)
    assert c.n_points == 57 and c.verdict == "ok"


def test_millimetres_are_named():
    t, P = ballistic()
    c = check_gravity(t, noisy(P, 0.001) * 1000.0)
    assert c.verdict == "off"
    assert "millimetres" in c.reason
    assert c.magnitude == pytest.approx(1000 * G, rel=0.15)


@pytest.mark.parametrize("factor", [2.0, 0.5, 1.25])
def test_wrong_fps_is_named_with_its_factor(factor):
    true_fps = 110.0
    t, P = ballistic(fps=true_fps)
    claimed = true_fps * factor
    t_claimed = t * true_fps / claimed  # times computed as frame / claimed fps
    c = check_gravity(t_claimed, noisy(P, 0.001), fps=claimed)
    assert c.verdict == "off", c.reason
    assert "frame rate" in c.reason
    # g scales with fps^2: the factor comes back (drag blurs it by a few per cent)
    assert c.fps_factor == pytest.approx(factor, rel=0.06)
    assert f"not {claimed:.4g}" in c.reason


@pytest.mark.parametrize("deg", [40.0, 90.0, 180.0])
def test_rotated_frame_is_named(deg):
    t, P = ballistic()
    a = math.radians(deg)
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    c = check_gravity(t, noisy(P, 0.001) @ Rx.T)
    assert c.verdict == "off"
    assert "world transform" in c.reason
    assert c.angle_deg == pytest.approx(deg, abs=6)


def test_left_camera_coordinates_check_magnitude_only():
    # camera axes: x = world y, y = -world z (down), z = -world x
    t, P = ballistic()
    cam = np.stack([P[:, 1], -P[:, 2], -P[:, 0]], axis=1)
    assert check_gravity(t, cam).verdict == "off"
    c = check_gravity(t, cam, world=False)
    assert c.verdict == "ok", c.reason


def test_too_few_points():
    t, P = ballistic(n=5)
    c = check_gravity(t, P)
    assert c.verdict == "too_few" and c.n_points == 5
    assert math.isnan(c.magnitude)


def test_short_noisy_track_is_too_few_not_off():
    # 10 frames with 3 mm noise: the acceleration is known to +-10 m/s^2 at best
    t, P = ballistic(n=10)
    c = check_gravity(t, noisy(P, 0.003, seed=3))
    assert c.verdict == "too_few", c.reason
    assert "too short" in c.reason


def test_jumping_track_is_noisy():
    # a third of the frames jump between two candidates 10 cm apart
    t, P = ballistic()
    Q = noisy(P, 0.001)
    Q[::3] += np.array([0.0, 0.1, 0.0])
    c = check_gravity(t, Q)
    assert c.verdict == "off"
    assert "noisy" in c.reason or "sync" in c.reason


def test_static_object_has_no_fall():
    t = np.arange(30) / 110.0
    P = noisy(np.tile([1.0, 0.0, 1.0], (30, 1)), 0.0005)
    c = check_gravity(t, P)
    assert c.verdict == "off" and "no measurable fall" in c.reason


def test_deterministic():
    t, P = ballistic()
    Q = noisy(P, 0.002)
    Q[::7] += 0.2
    assert check_gravity(t, Q) == check_gravity(t, Q)


def test_bad_shapes_and_fps_are_parameter_errors():
    with pytest.raises(ParameterError, match="positions"):
        check_gravity(np.arange(5.0), np.zeros((4, 3)))
    with pytest.raises(ParameterError, match="fps"):
        check_gravity(np.arange(9.0), np.zeros((9, 3)), fps=0.0)


def test_bundled_flights_truth_is_ok():
    import pandas as pd
    from conftest import REPO

    for fl in ("sample_plain", "sample_clutter"):
        d = pd.read_csv(REPO / "flights" / fl / "truth.csv")
        c = check_gravity(d.t.to_numpy(), d[["x", "y", "z"]].to_numpy())
        assert c.verdict == "ok", (fl, c.reason)
