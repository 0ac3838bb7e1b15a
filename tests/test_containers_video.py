"""Video readers (throwcli/io/containers/video.py): 16-bit grey FFV1 read without losing bits
(PyAV and OpenCV unconverted), PyAV's real pts times (jittered stamps in MP4's microsecond
time base), Bayer videos demosaiced as the ROS path does, PyAV missing -> exit 2."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app
from throwcli.io.containers.recording import CameraStream

pytest.importorskip("av", reason="the containers extra (av) is not installed")
FPS = 110.0
N = 6


def _stream(seed, wide=True, jitter=True):
    rng = np.random.default_rng(seed)
    s = CameraStream()
    for k in range(N):
        s.images.append(rng.integers(0, 4096, (40, 56)).astype(np.uint16) if wide else rng.integers(0, 256, (40, 56)).astype(np.uint8))
        s.times.append(k / FPS + (rng.uniform(-40e-6, 40e-6) if jitter and k else 0.0))
    return s


@pytest.mark.parametrize("reader", ["pyav", "opencv"])
def test_16_bit_video_keeps_every_bit(tmp_path, reader):
    from throwcli.io.containers.video import read_video, write_video_av

    s = _stream(1)
    write_video_av(tmp_path / "left.mp4", s)
    got = read_video(tmp_path / "left.mp4", reader)
    assert got.bit_depth == 16
    for a, b in zip(got.images, s.images):
        assert a.dtype == np.uint16 and np.array_equal(a, b)


def test_pyav_times_are_the_pts(tmp_path):
    """Jittered stamps (not a constant rate) come back to the microsecond of MP4's time base."""
    from throwcli.io.containers.video import read_video, write_video_av

    s = _stream(2, wide=False)
    write_video_av(tmp_path / "v.mp4", s)
    got = read_video(tmp_path / "v.mp4", "pyav")
    assert got.clock_fps is None  # the stamps are kept, not replaced by a rate
    np.testing.assert_allclose(got.times, s.times, atol=0.6e-6)
    assert max(abs(np.diff(s.times) - 1 / FPS)) > 5e-6  # the jitter the test is about


def test_import_of_two_16_bit_mp4s(tmp_path):
    from throwcli.io.containers.video import write_video_av

    src = tmp_path / "rec"
    src.mkdir()
    ls, rs = _stream(3), _stream(4)
    rs.times = [t + 1e-3 for t in rs.times]  # the right camera 1 ms late
    write_video_av(src / "left.mp4", ls)
    write_video_av(src / "right.mp4", rs)
    calib = tmp_path / "calib.yaml"
    from throwcli.camera import Camera, StereoCalibration
    from throwcli.io.calibration import save_calibration

    K = np.array([[60.0, 0, 28], [0, 60, 20], [0, 0, 1]])
    save_calibration(calib, StereoCalibration((56, 40), Camera(K, np.zeros(5), "plumb_bob"), Camera(K, np.zeros(5), "plumb_bob"),
                                              np.eye(3), np.array([-0.1, 0, 0])))
    res = CliRunner().invoke(app, ["import", str(src), "--out", str(tmp_path / "o"), "--calibration", str(calib)])
    assert res.exit_code == 0, res.output
    got = tmp_path / "o" / "rec"
    assert "bit_depth = 16" in (got / "flight.toml").read_text()
    assert np.array_equal(cv2.imread(str(got / "left" / "000003.png"), cv2.IMREAD_UNCHANGED), ls.images[3])
    ts = pd.read_csv(got / "timestamps.csv")
    np.testing.assert_allclose(ts[ts.camera == "right"].t.to_numpy(), np.array(rs.times) - ls.times[0], atol=1e-6)


@pytest.mark.parametrize("reader", ["pyav", "opencv"])
def test_bayer_video_demosaiced_like_ros(tmp_path, reader):
    from throwcli.io.containers.video import read_video, write_video_av

    s = _stream(5, wide=False, jitter=False)
    write_video_av(tmp_path / "m.mkv", s)  # the raw mosaic stored as grey
    got = read_video(tmp_path / "m.mkv", reader, bayer="bggr")
    for a, b in zip(got.images, s.images):
        assert np.array_equal(a, cv2.cvtColor(b, cv2.COLOR_BayerBG2GRAY))


def test_bad_bayer_and_reader_options_exit_2(tmp_path):
    for extra in (["--bayer", "rgbg"], ["--video-reader", "ffmpeg"]):
        res = CliRunner().invoke(app, ["import", str(tmp_path), "--out", str(tmp_path / "o"), *extra])
        assert res.exit_code == 2, res.output


def test_pyav_reader_without_av_exits_2(tmp_path, monkeypatch):
    from throwcli.io.containers.video import write_video_av

    src = tmp_path / "rec"
    src.mkdir()
    for cam in ("left", "right"):
        write_video_av(src / f"{cam}.mkv", _stream(6, wide=False))
    monkeypatch.setitem(sys.modules, "av", None)
    res = CliRunner().invoke(app, ["import", str(src), "--out", str(tmp_path / "o"), "--video-reader", "pyav"])
    assert res.exit_code == 2 and "throwcli[containers]" in res.output and "'av'" in res.output
