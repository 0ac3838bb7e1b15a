"""ROS 1 bags and ROS 2 sqlite3 bags (throwcli/io/containers/rosbag.py, through rosbags),
written here with rosbags' own writers from the bundled simulated flight: a round trip
(flight -> bag -> import -> detect) gives the same tracks as the folder path, CameraInfo
(ROS 1's ``D K R P`` and ROS 2's ``d k r p``) gives the calibration, and the encodings the ROS
path decodes (Bayer 8/16, rgb8, CompressedImage PNG) come through a real bag."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest
from test_containers import CONTRACT, _short_flight, _streams
from typer.testing import CliRunner

from throwcli.cli.app import app
from throwcli.io.flight import load_flight

pytest.importorskip("rosbags", reason="the containers extra (rosbags) is not installed")


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from throwcli.detect.flight import detect_flight
    from throwcli.io.containers.camerainfo import infos_from_stereo
    from throwcli.io.containers.rosbag import write_bag

    tmp = tmp_path_factory.mktemp("bags")
    folder = _short_flight(tmp)
    calib = load_flight(folder).calibration
    left, right = _streams(folder)
    infos = infos_from_stereo(calib)
    write_bag(tmp / "rec1.bag", left, right, infos, version=1)
    write_bag(tmp / "rec2", left, right, infos, version=2)
    return tmp, folder, calib, detect_flight(folder).tracks


@pytest.mark.parametrize("name", ["rec1.bag", "rec2", "rec2/rec2.db3"])
def test_bag_round_trip_same_tracks(setup, name):
    from throwcli.detect.flight import detect_flight

    tmp, folder, _, ref = setup
    out = tmp / f"imported_{name.replace('/', '_')}"
    # the bundled calibration's world transform is in no CameraInfo: the file is given (the
    # CameraInfo route is checked in test_bag_camerainfo_gives_the_calibration)
    res = CliRunner().invoke(app, ["import", str(tmp / name), "--out", str(out), "--calibration", str(folder / "calibration.yaml")])
    assert res.exit_code == 0, res.output
    got_folder = out / ("rec1" if name.endswith(".bag") else "rec2")
    a = cv2.imread(str(folder / "right" / "000009.bmp"), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(a, cv2.imread(str(got_folder / "right" / "000009.png"), cv2.IMREAD_GRAYSCALE))
    got = detect_flight(got_folder).tracks
    assert list(got.status) == list(ref.status)
    np.testing.assert_allclose(got.t, ref.t, atol=1e-9)
    num = [c for c in CONTRACT if c not in ("frame", "status")]
    np.testing.assert_allclose(got[num].to_numpy(float), ref[num].to_numpy(float), atol=1e-6, equal_nan=True)


@pytest.mark.parametrize("name", ["rec1.bag", "rec2"])
def test_bag_camerainfo_gives_the_calibration(setup, name):
    from throwcli.io.containers.rosbag import read_bag

    tmp, _, calib, _ = setup
    rec = read_bag(tmp / name)
    c = rec.calibration
    assert c is not None and c.image_size == calib.image_size
    for a, b in ((c.left, calib.left), (c.right, calib.right)):
        np.testing.assert_allclose(a.K, b.K)
        np.testing.assert_allclose(a.D, b.D[: a.D.size])
    np.testing.assert_allclose(c.R, calib.R, atol=1e-9)
    np.testing.assert_allclose(c.T, calib.T, atol=1e-9)
    assert rec.left.offsets is not None and len(rec.left.offsets) == len(rec.left.images)


def _encoder(kind):
    def enc(img):
        h, w = img.shape
        if kind == "png":
            _, buf = cv2.imencode(".png", img)
            return "sensor_msgs/msg/CompressedImage", {"format": "png", "data": buf.tobytes()}
        if kind == "bayer_rggb16":
            mosaic = img.astype("<u2") * 16  # 12 bits of signal in 16
            return "sensor_msgs/msg/Image", {"height": h, "width": w, "encoding": kind, "is_bigendian": 0, "step": 2 * w,
                                             "data": mosaic.tobytes()}
        if kind == "rgb8":
            rgb = np.dstack([img, img // 2, 255 - img])
            return "sensor_msgs/msg/Image", {"height": h, "width": w, "encoding": kind, "is_bigendian": 0, "step": 3 * w,
                                             "data": rgb.tobytes()}
        return "sensor_msgs/msg/Image", {"height": h, "width": w, "encoding": kind, "is_bigendian": 0, "step": w, "data": img.tobytes()}
    return enc


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("kind", ["bayer_gbrg8", "bayer_rggb16", "rgb8", "png"])
def test_bag_encodings_against_opencv(setup, tmp_path, version, kind):
    """Each encoding read from a real bag equals OpenCV's own conversion of the bytes written."""
    from throwcli.io.containers.rosbag import read_bag, write_bag

    _, folder, _, _ = setup
    left, right = _streams(folder)
    for s in (left, right):
        s.images, s.times, s.offsets = s.images[:3], s.times[:3], None
    path = tmp_path / ("b.bag" if version == 1 else "b")
    write_bag(path, left, right, None, version=version, encoder=_encoder(kind))
    rec = read_bag(path)
    img = right.images[1]
    if kind == "bayer_gbrg8":
        want = cv2.cvtColor(img, cv2.COLOR_BayerGB2GRAY)
    elif kind == "bayer_rggb16":
        want = cv2.cvtColor(img.astype(np.uint16) * 16, cv2.COLOR_BayerRG2GRAY)
    elif kind == "rgb8":
        want = cv2.cvtColor(np.dstack([img, img // 2, 255 - img]), cv2.COLOR_RGB2GRAY)
    else:
        want = img
    got = rec.right.images[1]
    assert got.dtype == want.dtype and np.array_equal(got, want)
    assert (rec.bit_depth == 16) == (kind == "bayer_rggb16")


def test_bag_topics_chosen_by_option(setup, tmp_path):
    from throwcli.io.containers.rosbag import write_bag

    folder = setup[1]
    left, right = _streams(folder)
    path = tmp_path / "cams.bag"
    write_bag(path, left, right, None, version=1, topics=("/cam_a/image", "/cam_b/image"))
    base = ["import", str(path), "--out", str(tmp_path / "o"), "--calibration", str(folder / "calibration.yaml")]
    res = CliRunner().invoke(app, base)
    assert res.exit_code == 3 and "--left-topic" in res.output  # no topic names 'left'
    res = CliRunner().invoke(app, [*base, "--left-topic", "/cam_a/image", "--right-topic", "/nope"])
    assert res.exit_code == 3 and "'/nope' is not an image topic" in res.output and "/cam_b/image" in res.output
    res = CliRunner().invoke(app, [*base, "--left-topic", "/cam_a/image", "--right-topic", "/cam_b/image"])
    assert res.exit_code == 0, res.output


def test_damaged_bag_is_exit_3(setup, tmp_path):
    tmp = setup[0]
    data = (tmp / "rec1.bag").read_bytes()
    bad = tmp_path / "cut.bag"
    bad.write_bytes(data[: len(data) // 3])
    res = CliRunner().invoke(app, ["import", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 3 and "cut.bag" in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1


def test_bag_without_rosbags_exits_2_naming_the_extra(setup, monkeypatch, tmp_path):
    tmp = setup[0]
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # as if not installed
    res = CliRunner().invoke(app, ["import", str(tmp / "rec1.bag"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "throwcli[containers]" in res.output and "rosbags" in res.output
