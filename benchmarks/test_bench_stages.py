"""pytest-benchmark timings of the hot stages, with their OpenCV counterparts beside them.

Run on demand (not part of the test suite):

    .venv/bin/pytest benchmarks --benchmark-enable --benchmark-group-by=group

Uses ``flights/sample_plain`` (its busiest frame) and ``reference_db/reference_db.csv`` when
present, else a tiny hand-drawn flight and dummy trajectories. Speed goals are recorded by
``throwcli bench`` / ``throwcli report``, not asserted here.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from throwcli import config

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    from throwcli.bench import harness as B
    from throwcli.config import DetectParams
    from throwcli.detect.flight import resolve_params
    from throwcli.detect.frame import FrameDetector

    path = REPO / "flights" / "sample_plain"
    if not path.is_dir():
        from conftest import write_tiny_flight

        path = write_tiny_flight(tmp_path_factory.mktemp("bench") / "tiny")
    ff = B.load_frames(path)
    params = resolve_params(ff.flight, DetectParams(threshold_mode="default", backend="cpu"))
    det = FrameDetector(ff.flight, params, "cpu")
    results = [det.detect(fr, *ff.images[k]) for k, fr in enumerate(ff.frames)]
    k = int(np.argmax([0 if r.windows is None else r.windows[0][1] for r in results]))
    return ff, k, results[k], params


@pytest.fixture(scope="module")
def db():
    from throwcli.bench.sweeps import dummy_database

    p = REPO / "reference_db" / "reference_db.csv"
    if p.is_file():
        from throwcli.io.database import load_database

        return load_database(p, fps=config.DEFAULT_FPS)
    return dummy_database(188)


def _sub(ff, k):
    from throwcli.stages.background import subtract_background

    fr = ff.frames[k]
    e = ff.flight.entries[fr]
    bgs = ff.flight.backgrounds()
    left, right = ff.images[k]
    if bgs is None:
        return left, right
    return subtract_background(left, bgs[0], *e.left_offset), subtract_background(right, bgs[1], *e.right_offset)


@pytest.mark.benchmark(group="canny per image")
def test_canny_throwcli(benchmark, frame):
    from throwcli.stages.canny import CannyWorkspace, canny

    ff, k, res, _ = frame
    img = _sub(ff, k)[0]
    ws = CannyWorkspace(*img.shape, 1)
    lo, hi = res.thresholds[0]
    benchmark(lambda: canny(img, lo, hi, workspace=ws))


@pytest.mark.benchmark(group="canny per image")
def test_canny_opencv(benchmark, frame):
    from throwcli.stages import opencv_ref

    ff, k, res, _ = frame
    img = _sub(ff, k)[0]
    lo, hi = res.thresholds[0]
    benchmark(lambda: opencv_ref.canny(img, lo, hi))


@pytest.mark.benchmark(group="detect per stereo frame")
@pytest.mark.parametrize("backend", ["cpu", "opencv"])
def test_detect_frame(benchmark, frame, backend):
    from dataclasses import replace

    from throwcli.detect.frame import FrameDetector

    ff, k, _, params = frame
    det = FrameDetector(ff.flight, replace(params, backend=backend), backend)
    fr = ff.frames[k]
    left, right = ff.images[k]
    det.detect(fr, left, right)

    def run():
        det.reset()
        det.detect(fr, left, right)

    benchmark(run)


@pytest.mark.benchmark(group="circles per stereo frame")
def test_ransac_pair(benchmark, frame):
    from throwcli.stages.canny import CannyWorkspace, edges_pair
    from throwcli.stages.ransac import RansacWorkspace, ransac_pair

    ff, k, res, params = frame
    fr = ff.frames[k]
    e = ff.flight.entries[fr]
    stack = np.stack(ff.images[k])
    ws = CannyWorkspace(*stack.shape[1:], 2)
    lows = np.array([res.thresholds[0][0], res.thresholds[1][0]])
    highs = np.array([res.thresholds[0][1], res.thresholds[1][1]])
    edges, points, npts = edges_pair(stack, ff.flight.backgrounds(), np.array([e.left_offset, e.right_offset]), lows, highs, False, ws)
    rws = RansacWorkspace(stack.shape[1:], params.trials, 2)
    rmins = np.array([res.windows[0][0], res.windows[1][0]])
    rmaxs = np.array([res.windows[0][1], res.windows[1][1]])
    benchmark(lambda: ransac_pair(points, npts, edges, rmins, rmaxs, trials=params.trials, workspace=rws))


@pytest.mark.benchmark(group="prediction")
@pytest.mark.parametrize("observed", [20, 50])
def test_predict_reference_db(benchmark, db, observed):
    from throwcli.config import PredictParams
    from throwcli.predict.predictor import Predictor

    obs = db.trajectory(0)[:observed].copy()
    predictor = Predictor(db, config.DEFAULT_FPS, PredictParams(), exclude=[0])
    predictor.query(obs)
    benchmark(lambda: predictor.query(obs))


@pytest.mark.benchmark(group="prediction")
def test_knn_match_reference_db(benchmark, db):
    from throwcli.stages.knn import knn_match

    obs = db.trajectory(0)[:50].copy()
    knn_match(obs, db, exclude=[0])
    benchmark(lambda: knn_match(obs, db, exclude=[0]))
