"""Localisation against OpenCV and analytic cases; ``throwcli triangulate`` for both formats."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.camera import Camera, StereoCalibration
from throwcli.cli.app import app
from throwcli.errors import ParameterError
from throwcli.io.calibration import save_bouguet_mat, save_calibration
from throwcli.stages import opencv_ref
from throwcli.stages.stereo import StereoPoint, StereoRig, sphere_outline_centre, triangulate

CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)


def _random_points(rig, n, seed, noise=0.5):
    rng = np.random.default_rng(seed)
    Xw = rng.uniform([0.2, -0.5, 0.4], [2.0, 0.5, 1.6], (n, 3))
    Xl = rig.world_to_left(Xw)
    uvl = rig.left.project(Xl) + rng.normal(0, noise, (n, 2))
    uvr = rig.right.project(rig.left_to_right(Xl)) + rng.normal(0, noise, (n, 2))
    return Xw, Xl, uvl, uvr


def _with_dist(rig, D1, D2):
    return StereoCalibration(rig.image_size, Camera(rig.left.K, D1), Camera(rig.right.K, D2), rig.R, rig.T, rig.T_world_left)


@pytest.mark.parametrize("n_dist", [4, 5, 8, 12, 14])
def test_triangulation_equals_opencv(rig, n_dist):
    rng = np.random.default_rng(n_dist)
    base = np.array([-0.12, 0.05, 0.0008, -0.0005, 0.004, 0.01, 0.002, 0.001, 0.0005, -0.0003, 0.0004, 0.0002, 0.004, -0.003])
    D1 = base[:n_dist] * (1 + 0.1 * rng.standard_normal(n_dist))
    D2 = base[:n_dist] * (1 + 0.1 * rng.standard_normal(n_dist))
    calib = _with_dist(rig, D1, D2)
    _, _, uvl, uvr = _random_points(calib, 200, n_dist)
    ours = triangulate(calib, uvl, uvr)
    nl = cv2.undistortPoints(uvl.reshape(-1, 1, 2), calib.left.K, D1, None, None, None, CRIT).reshape(-1, 2)
    nr = cv2.undistortPoints(uvr.reshape(-1, 1, 2), calib.right.K, D2, None, None, None, CRIT).reshape(-1, 2)
    Xh = cv2.triangulatePoints(calib.P_left, calib.P_right, nl.T.copy(), nr.T.copy())
    ref = (Xh[:3] / Xh[3]).T
    rel = np.abs(ours.X_left - ref) / np.linalg.norm(ref, axis=1, keepdims=True)
    assert rel.max() < 1e-6
    # and the packaged OpenCV reference agrees too
    np.testing.assert_allclose(opencv_ref.triangulate(calib, uvl, uvr).X_left, ref, rtol=1e-9)


def test_exact_points_recovered_in_world(rig):
    Xw, Xl, uvl, uvr = _random_points(rig, 50, 1, noise=0.0)
    tri = triangulate(rig, uvl, uvr)
    np.testing.assert_allclose(tri.X_left, Xl, atol=1e-9)
    np.testing.assert_allclose(tri.X_world, Xw, atol=1e-9)
    assert tri.residual.max() < 1e-6


@pytest.mark.parametrize("method", ["dlt", "midpoint"])
@pytest.mark.parametrize("ball_radius", [0.0, 0.0335])
def test_single_point_equals_batch(rig, method, ball_radius):
    """StereoRig.triangulate_one is the batch kernel for one pair; its result owns its arrays."""
    _, _, uvl, uvr = _random_points(rig, 5, 6, noise=0.3)
    batch = triangulate(rig, uvl, uvr, method=method, ball_radius=ball_radius or None)
    one = StereoRig(rig)
    scratch = np.empty(7)
    points = [one.triangulate_one(*uvl[i], *uvr[i], method, ball_radius, scratch=scratch) for i in range(5)]
    for i, p in enumerate(points):  # every result survives the later calls on the same scratch
        assert isinstance(p, StereoPoint) and isinstance(p.residual, float)
        np.testing.assert_array_equal(p.X_left, batch.X_left[i])
        np.testing.assert_array_equal(p.X_world, batch.X_world[i])
        assert p.residual == batch.residual[i]
    no_world = StereoCalibration(rig.image_size, rig.left, rig.right, rig.R, rig.T)
    assert StereoRig(no_world).triangulate_one(*uvl[0], *uvr[0]).X_world is None


def test_bad_method_names_the_parameter(rig):
    _, _, uvl, uvr = _random_points(rig, 3, 7)
    for call in (lambda: triangulate(rig, uvl, uvr, method="svd"),
                 lambda: StereoRig(rig).triangulate_one(*uvl[0], *uvr[0], method="svd")):
        with pytest.raises(ParameterError) as err:
            call()
        assert err.value.param == "method"
    with pytest.raises(ParameterError) as err:
        triangulate(rig, uvl, uvr[:2])
    assert err.value.param == "uv_left"


def test_midpoint_close_to_dlt(rig):
    _, _, uvl, uvr = _random_points(rig, 100, 2, noise=0.3)
    a = triangulate(rig, uvl, uvr, method="dlt").X_left
    b = triangulate(rig, uvl, uvr, method="midpoint").X_left
    assert np.abs(a - b).max() < 2e-4  # metres: both estimators on nearly-meeting rays


def test_residual_grows_with_noise(rig):
    _, _, uvl, uvr = _random_points(rig, 300, 3, noise=1.0)
    res = triangulate(rig, uvl, uvr).residual
    assert 0.2 < np.median(res) < 1.0


@pytest.mark.parametrize("theta", [0.1, 0.3, 0.5])
@pytest.mark.parametrize("dist", [0.8, 1.3, 2.5])
def test_sphere_outline_centre_matches_ellipse_centre(theta, dist):
    """Pinhole: a sphere's silhouette is an ellipse centred at f sin(t)cos(t)/(cos^2 t - sin^2 a)."""
    K = np.array([[1400.0, 0, 1024.0], [0, 1400.0, 400.0], [0, 0, 1]])
    cam = Camera(K, np.zeros(5))
    R = 0.0335
    X = np.array([np.sin(theta) * dist, 0.0, np.cos(theta) * dist])
    a = np.arcsin(R / dist)
    ellipse_u = 1024.0 + 1400.0 * np.sin(theta) * np.cos(theta) / (np.cos(theta) ** 2 - np.sin(a) ** 2)
    c = sphere_outline_centre(cam, X, R)
    assert abs(c[0] - ellipse_u) < 1e-3
    assert abs(c[1] - 400.0) < 1e-6  # symmetric about the row through the principal point
    assert c[0] - cam.project(X)[0, 0] > 0  # the bias points away from the principal point


def test_sphere_bias_correction_recovers_centre(rig):
    """Pixels at the outline centres (what a perfect detector sees) triangulate to the true
    centre only with the correction."""
    Xw, Xl, _, _ = _random_points(rig, 20, 4, noise=0.0)
    R = 0.0335
    uvl = np.array([sphere_outline_centre(rig.left, X, R) for X in Xl])
    uvr = np.array([sphere_outline_centre(rig.right, X, R) for X in rig.left_to_right(Xl)])
    raw = triangulate(rig, uvl, uvr)
    fixed = triangulate(rig, uvl, uvr, ball_radius=R)
    err_raw = np.linalg.norm(raw.X_left - Xl, axis=1)
    err_fixed = np.linalg.norm(fixed.X_left - Xl, axis=1)
    assert err_fixed.max() < 2e-5
    assert err_raw.max() > 5 * err_fixed.max()


@pytest.mark.parametrize("fmt", ["yaml", "json", "mat"])
def test_triangulate_command(tmp_path, rig, fmt):
    if fmt == "mat":
        calib = _with_dist(rig, rig.left.D, rig.right.D)
        path = tmp_path / "Calib_Results_stereo.mat"
        save_bouguet_mat(path, calib)
    else:
        path = tmp_path / f"calibration.{fmt}"
        save_calibration(path, rig)
    Xw, Xl, uvl, uvr = _random_points(rig, 10, 5, noise=0.0)
    px = tmp_path / "pixels.csv"
    pd.DataFrame({"left_u": uvl[:, 0], "left_v": uvl[:, 1], "right_u": uvr[:, 0], "right_v": uvr[:, 1]}).to_csv(px, index=False)
    out = tmp_path / "points.csv"
    r = CliRunner().invoke(app, ["triangulate", str(path), str(px), "--out", str(out)])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(out)
    np.testing.assert_allclose(df[["x", "y", "z"]].to_numpy(), Xl, atol=1e-6)
    if fmt == "mat":
        assert "xw" not in df.columns  # Bouguet files carry no world transform
        W = ",".join(f"{v:.17g}" for v in rig.T_world_left.ravel())
        r = CliRunner().invoke(app, ["triangulate", str(path), str(px), "--out", str(out), "--world-from-left", W])
        assert r.exit_code == 0, r.output
        df = pd.read_csv(out)
    np.testing.assert_allclose(df[["xw", "yw", "zw"]].to_numpy(), Xw, atol=1e-6)


def test_triangulate_command_bad_rows(tmp_path, rig):
    path = tmp_path / "calibration.yaml"
    save_calibration(path, rig)
    px = tmp_path / "pixels.csv"
    px.write_text("left_u,left_v,right_u,right_v\n1000,400,900,400\n1000,,900,400\n")
    r = CliRunner().invoke(app, ["triangulate", str(path), str(px)])
    assert r.exit_code == 3
    assert f"{px}: line 3: empty cell in column 'left_v'" in r.stderr


def test_degenerate_input_gives_nan_not_an_exception(rig):
    """Numba raises ZeroDivisionError / LinAlgError where NumPy would give inf or NaN: the
    kernels guard their divisions, so a point without a position is NaN, never a crash."""
    tri = triangulate(rig, [[np.nan, 400.0], [1000.0, 400.0]], [[900.0, 400.0], [900.0, 400.0]])
    assert np.isnan(tri.X_left[0]).all() and np.isfinite(tri.X_left[1]).all()
    assert np.isnan(rig.left.project(np.array([[0.1, 0.2, 0.0]]))).all()  # in the camera plane
    huge = StereoCalibration(rig.image_size, rig.left, rig.right, rig.R, np.array([1e300, 0.0, 0.0]))
    assert np.isnan(triangulate(huge, [[1000.0, 400.0]], [[900.0, 400.0]]).X_left).all()
    pole = Camera(rig.left.K, np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0]))  # 1 + k4 r^2 = 0 at r = 1
    assert np.isnan(pole.project(np.array([[1.0, 0.0, 1.0]]))).all()
    pole.undistort(np.array([[2424.0, 400.0]]))  # the inverse's pole: no exception


# --- the stereo check kernel (verdict codes, the candidates' best pair) -----------------------


def _reference_verdict(calib, uvl, uvr, rl, rr, ball, limits, pred):
    """The stereo check's rules in plain numpy on OpenCV's triangulation (no sphere bias):
    -1 no position, 2 residual or a radius off, 1 too far from the track, 0 consistent."""
    nl = cv2.undistortPoints(np.array([[uvl]], float), calib.left.K, calib.left.D, None, None, None, CRIT).reshape(2)
    nr = cv2.undistortPoints(np.array([[uvr]], float), calib.right.K, calib.right.D, None, None, None, CRIT).reshape(2)
    Xh = cv2.triangulatePoints(calib.P_left, calib.P_right, nl.reshape(2, 1), nr.reshape(2, 1)).ravel()
    X = Xh[:3] / Xh[3]
    if not np.all(np.isfinite(X)) or X[2] <= ball:
        return -1, X
    Xr = calib.R @ X + calib.T
    pl = cv2.projectPoints(X.reshape(1, 3), np.zeros(3), np.zeros(3), calib.left.K, calib.left.D)[0].ravel()
    pr = cv2.projectPoints(Xr.reshape(1, 3), np.zeros(3), np.zeros(3), calib.right.K, calib.right.D)[0].ravel()
    res = np.sqrt(0.5 * (np.sum((pl - uvl) ** 2) + np.sum((pr - uvr) ** 2)))
    if res > limits[0]:
        return 2, X
    for Z, K, r in ((X[2], calib.left.K, rl), (Xr[2], calib.right.K, rr)):
        r_exp = 0.5 * (K[0, 0] + K[1, 1]) * ball / Z
        if Z <= ball or abs(r - r_exp) > limits[1] * r_exp + limits[2]:
            return 2, X
    if pred[4] and np.linalg.norm(X - pred[:3]) > limits[3] * pred[3]:
        return 1, X
    return 0, X


def test_stereo_check_kernel_verdicts_equal_the_rules(rig):
    from throwcli.stages.stereo import CHECK_OUT, check_limits, method_code

    rng = np.random.default_rng(5)
    Xw, Xl, uvl, uvr = _random_points(rig, 60, 21, noise=0.0)
    ball = 0.0335
    limits = check_limits(1.0, 0.15, 1.0, 0.015)
    one = StereoRig(rig)
    out = np.empty(CHECK_OUT)
    seen = set()
    for i in range(len(Xl)):
        f = 0.5 * (rig.left.K[0, 0] + rig.left.K[1, 1])
        rl = f * ball / Xl[i, 2]
        rr = f * ball / rig.left_to_right(Xl[i])[0, 2]
        kind = i % 5
        dl = uvl[i] + (rng.normal(0, 0.2, 2) if kind != 1 else np.array([0.0, 6.0]))  # 1: residual off
        rl_m = rl * (1.0 + (0.5 if kind == 2 else rng.normal(0, 0.02)))  # 2: radius off
        pred = np.zeros(5)
        if kind in (3, 4):  # a track 0.2 m (3) or 5 mm (4) away, one frame ago
            pred[:3] = Xl[i] + (np.array([0.2, 0.0, 0.0]) if kind == 3 else np.array([0.0, 0.005, 0.0]))
            pred[3], pred[4] = 1.0, 1.0
        code = one.check_pair(dl[0], dl[1], rl_m, uvr[i, 0], uvr[i, 1], rr, method_code("dlt"), 0.0, ball, limits, pred, out)
        want, X = _reference_verdict(rig, dl, uvr[i], rl_m, rr, ball, limits, pred)
        assert code == want, (i, kind, code, want)
        np.testing.assert_allclose(out[:3], X, rtol=1e-6)
        assert np.all(np.isnan(out[7:]))
        seen.add(code)
    assert seen == {0, 1, 2}
    # behind the camera: no position
    assert one.check_pair(uvl[0, 0], uvl[0, 1], 20.0, uvr[0, 0], uvr[0, 1], 20.0, 0, 0.0, 50.0, limits, np.zeros(5), out) == -1


def test_best_pair_is_the_cheapest_consistent_pair(rig):
    from throwcli.stages.stereo import CHECK_OUT, check_limits, method_code

    _, Xl, uvl, uvr = _random_points(rig, 3, 8, noise=0.0)
    ball = 0.0335
    f = rig.left.K[0, 0]
    limits = check_limits(1.0, 0.15, 1.0, 0.015)
    # candidates: the true pairs of three balls, each image's rows shuffled, plus a decoy
    ca = np.array([[*uvl[i], f * ball / Xl[i, 2], 10.0 + 3 * i] for i in (2, 0, 1)] + [[100.0, 100.0, 15.0, 90.0]])
    cb = np.array([[*uvr[i], f * ball / rig.left_to_right(Xl[i])[0, 2], 20.0 - i] for i in (1, 2, 0)])
    out = np.empty(CHECK_OUT)
    i, j = StereoRig(rig).best_pair(ca, cb, method_code("dlt"), ball, ball, limits, np.zeros(5), 0.02, out)
    costs = {}
    for a in range(len(ca)):
        for b in range(len(cb)):
            code, _ = _reference_verdict(rig, ca[a, :2], cb[b, :2], ca[a, 2], cb[b, 2], ball, limits, np.zeros(5))
            if code == 0:
                costs[(a, b)] = (a, b)
    assert (i, j) in costs and len(costs) == 3
    # ball k's pair wins where its two scores are the largest: ball 2 (rows 0 and 1)
    assert (i, j) == (0, 1)
    assert out[6] < 0.05 and np.all(np.isfinite(out[:7]))
    no = StereoRig(rig).best_pair(ca[3:], cb, 0, ball, ball, limits, np.zeros(5), 0.02, out)
    assert no == (-1, -1)
