"""``throwcli detect`` end to end on the hand-made tiny flight."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app
from throwcli.config import DetectParams
from throwcli.io.flight import load_flight
from throwcli.io.images import save_grey_bmp
from throwcli.detect.frame import TRACK_COLUMNS, detect_flight, truth_errors

runner = CliRunner()


def test_detect_tiny_flight_accuracy(tiny_flight):
    res = detect_flight(tiny_flight)
    assert list(res.tracks.columns) == TRACK_COLUMNS
    assert (res.tracks.status == "ok").all()
    err = truth_errors(res.tracks, load_flight(tiny_flight).truth)
    assert err.size == 4 and np.median(err) < 1e-3  # metres
    assert res.summary.median_residual_px < 0.2


@pytest.mark.parametrize(
    "opts",
    [
        dict(detector="hough", hough_strategy="edge-queue"),
        dict(detector="hough", hough_strategy="straightforward", circle_draw="trig"),
        dict(detector="hough", hough_strategy="inverse", radius_range=(28.0, 36.0)),
        dict(detector="ransac", circle_draw="trig", threshold_mode="fixed", low=20.0, high=50.0),
        dict(detector="ransac", background=False),
    ],
)
def test_detect_variants_agree(tiny_flight, opts):
    res = detect_flight(tiny_flight, DetectParams(threshold_mode=opts.pop("threshold_mode", "default"), **opts))
    assert (res.tracks.status == "ok").all(), res.tracks
    err = truth_errors(res.tracks, load_flight(tiny_flight).truth)
    assert np.median(err) < 2e-3


def test_opencv_backend_runs(tiny_flight):
    res = detect_flight(tiny_flight, DetectParams(threshold_mode="default", backend="opencv"))
    assert res.backend == "opencv"
    assert (res.tracks.status == "ok").sum() >= 3
    err = truth_errors(res.tracks, load_flight(tiny_flight).truth)
    assert np.median(err) < 0.02  # integer-ish HoughCircles centres: centimetre class


def test_empty_frame_is_a_status_not_an_error(tiny_flight, tmp_path):
    # frame 1's left image replaced by its own background: nothing to find
    fl = load_flight(tiny_flight)
    x0, y0 = fl.entries[1].left_offset
    save_grey_bmp(tiny_flight / "left" / "000001.bmp", fl.background_left[y0 : y0 + 300, x0 : x0 + 300])
    r = runner.invoke(app, ["detect", str(tiny_flight), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    tr = pd.read_csv(tmp_path / "o" / "tracks.csv")
    st = tr.set_index("frame").status
    assert st[1].startswith("left_") and st[1] != "ok"
    assert (st.drop(1) == "ok").all()


def test_detect_cli_summary_and_plots(tiny_flight, tmp_path):
    out = tmp_path / "o"
    r = runner.invoke(app, ["detect", str(tiny_flight), "--out", str(out), "--plots"])
    assert r.exit_code == 0, r.output
    for word in ("frames ok", "4 / 4", "median reprojection residual", "3D error vs truth"):
        assert word in r.stdout
    assert (out / "track_3d.png").stat().st_size > 1000
    assert len(list(out.glob("frame_*.png"))) >= 2


def test_same_bytes_at_any_thread_count(tiny_flight, tmp_path):
    outs = []
    for n in (1, 2):
        out = tmp_path / f"t{n}"
        env = dict(os.environ, NUMBA_NUM_THREADS=str(n))
        p = subprocess.run([sys.executable, "-m", "throwcli", "detect", str(tiny_flight), "--out", str(out)],
                           env=env, capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        outs.append((out / "tracks.csv").read_bytes())
    assert outs[0] == outs[1]
