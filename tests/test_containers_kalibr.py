"""Kalibr camchain YAML -> throwcli's calibration (throwcli/io/containers/kalibr.py, read by
load_calibration): a hand-written camchain with known numbers projects through OpenCV (with
the converted K, D, R, T) as Kalibr's own pinhole-radtan / pinhole-equidistant model does
(written here from Kalibr's equations in numpy); bad files are one line naming the key."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app
from throwcli.errors import InputError
from throwcli.io.calibration import load_calibration

pytest.importorskip("yaml", reason="the containers extra (pyyaml) is not installed")

# a Kalibr camchain as kalibr_calibrate_cameras writes it (EuRoC-like numbers)
CAMCHAIN = """cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [{d0}]
  distortion_model: {model}
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [0.9999972564779, 0.002312067192424, 0.0003760081024, -0.110073808127187]
  - [-0.002317135723275, 0.999898048506644, 0.014089835846648, 0.000399121547014]
  - [-0.000343393120525, -0.014090668452683, 0.999900662637729, -0.000853702503357]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [{d1}]
  distortion_model: {model}
  intrinsics: [457.587, 456.134, 379.999, 255.238]
  resolution: [752, 480]
  rostopic: /cam1/image_raw
"""
COEFFS = {"radtan": ([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05], [-0.28368365, 0.07451284, -0.00010473, -3.555907e-05]),
          "equidistant": ([0.0034, -0.0052, 0.0011, -0.0003], [0.0029, -0.0047, 0.0009, -0.0002])}
INTR = ([458.654, 457.296, 367.215, 248.375], [457.587, 456.134, 379.999, 255.238])
T10 = np.array([[0.9999972564779, 0.002312067192424, 0.0003760081024, -0.110073808127187],
                [-0.002317135723275, 0.999898048506644, 0.014089835846648, 0.000399121547014],
                [-0.000343393120525, -0.014090668452683, 0.999900662637729, -0.000853702503357], [0, 0, 0, 1.0]])


def _write(tmp_path, model="radtan", text=None):
    d0, d1 = COEFFS[model]
    p = tmp_path / "camchain.yaml"
    p.write_text(text if text is not None else CAMCHAIN.format(model=model, d0=", ".join(map(repr, d0)), d1=", ".join(map(repr, d1))))
    return p


def _kalibr_project(X, intr, d, model):
    """Kalibr's PinholeProjection with RadialTangential / Equidistant distortion (its equations)."""
    fu, fv, pu, pv = intr
    x, y = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    if model == "radtan":
        k1, k2, p1, p2 = d
        r2 = x * x + y * y
        rad = k1 * r2 + k2 * r2 * r2
        xd = x + x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y + y * rad + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
    else:
        k1, k2, k3, k4 = d
        r = np.hypot(x, y)
        th = np.arctan(r)
        thd = th * (1 + k1 * th**2 + k2 * th**4 + k3 * th**6 + k4 * th**8)
        s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
        xd, yd = x * s, y * s
    return np.column_stack([fu * xd + pu, fv * yd + pv])


@pytest.mark.parametrize("model", ["radtan", "equidistant"])
def test_camchain_projects_like_kalibr(tmp_path, model):
    calib = load_calibration(_write(tmp_path, model))
    assert calib.image_size == (752, 480)
    assert calib.left.model == ("plumb_bob" if model == "radtan" else "fisheye")
    rng = np.random.default_rng(3)
    X0 = np.column_stack([rng.uniform(-0.8, 0.8, 200), rng.uniform(-0.5, 0.5, 200), rng.uniform(1.0, 4.0, 200)])
    X1 = X0 @ T10[:3, :3].T + T10[:3, 3]  # Kalibr: X_cam1 = T_cn_cnm1 X_cam0
    rvec, _ = cv2.Rodrigues(calib.R)
    for cam, X_own, X_cv, rv, tv in ((calib.left, X0, X0, np.zeros(3), np.zeros(3)), (calib.right, X1, X0, rvec, calib.T)):
        idx = 0 if cam is calib.left else 1
        want = _kalibr_project(X_own, INTR[idx], COEFFS[model][idx], model)
        if model == "radtan":
            got, _ = cv2.projectPoints(X_cv, rv, np.asarray(tv, float), cam.K, cam.D)
        else:
            got, _ = cv2.fisheye.projectPoints(X_cv.reshape(-1, 1, 3), np.asarray(rv, float).reshape(3, 1),
                                               np.asarray(tv, float).reshape(3, 1), cam.K, cam.D)
        np.testing.assert_allclose(got.reshape(-1, 2), want, atol=1e-6)


def test_camchain_none_model_and_detect_reads_it(tmp_path):
    text = CAMCHAIN.format(model="none", d0="", d1="")
    calib = load_calibration(_write(tmp_path, text=text))
    np.testing.assert_array_equal(calib.left.D, np.zeros(5))
    np.testing.assert_allclose(calib.T, T10[:3, 3])


@pytest.mark.parametrize("edit, key", [
    (("camera_model: pinhole", "camera_model: omni", 1), "cam0.camera_model 'omni'"),
    (("distortion_model: radtan", "distortion_model: fov", 1), "cam0.distortion_model 'fov'"),
    (("intrinsics: [458.654, 457.296, 367.215, 248.375]", "intrinsics: [458.654, 457.296, 367.215]", 1), "cam0.intrinsics must be 4 numbers"),
    (("  resolution: [752, 480]\n  rostopic: /cam1", "  resolution: [640, 480]\n  rostopic: /cam1", 1), "cam1.resolution [640, 480]"),
    (("  - [0.0, 0.0, 0.0, 1.0]\n", "", 1), "cam1.T_cn_cnm1 must be 4 rows"),
    (("  T_cn_cnm1:\n", "  T_cn_cnm0:\n", 1), "cam1.T_cn_cnm1 is missing"),
    (("cam1:", "camX:", 1), "no cam1 camera"),
    (("  resolution: [752, 480]\n  rostopic: /cam0", "  rostopic: /cam0", 1), "cam0.resolution is missing"),
])
def test_bad_camchain_is_one_line_naming_the_key(tmp_path, edit, key):
    base = _write(tmp_path).read_text()
    assert edit[0] in base
    p = _write(tmp_path, text=base.replace(*edit))
    with pytest.raises(InputError, match=key.replace("[", r"\[").replace("]", r"\]")) as err:
        load_calibration(p)
    assert "\n" not in str(err.value) and "camchain.yaml" in str(err.value)


def test_import_with_a_camchain_is_checked_first(tmp_path):
    bad = _write(tmp_path, text=_write(tmp_path).read_text().replace("camera_model: pinhole", "camera_model: ds", 1))
    src = tmp_path / "videos"
    src.mkdir()
    res = CliRunner().invoke(app, ["import", str(src), "--out", str(tmp_path / "o"), "--calibration", str(bad)])
    assert res.exit_code == 3 and "cam0.camera_model 'ds'" in res.output
