"""``throwcli detect`` end to end on the hand-made tiny flight."""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app
from throwcli import config
from throwcli.config import DetectParams
from throwcli.detect.backend import FRAME_BACKENDS
from throwcli.detect.flight import TRACK_COLUMNS, detect_flight, detection_errors, resolve_params
from throwcli.detect.frame import FrameDetector
from throwcli.errors import ParameterError
from throwcli.io.flight import load_flight
from throwcli.io.images import save_grey_bmp

runner = CliRunner()


def test_detect_tiny_flight_accuracy(tiny_flight):
    res = detect_flight(tiny_flight)
    assert list(res.tracks.columns) == TRACK_COLUMNS
    assert (res.tracks.status == "ok").all()
    err = detection_errors(res.tracks, load_flight(tiny_flight).truth)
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
    err = detection_errors(res.tracks, load_flight(tiny_flight).truth)
    assert np.median(err) < 2e-3


def test_opencv_backend_runs(tiny_flight):
    res = detect_flight(tiny_flight, DetectParams(threshold_mode="default", backend="opencv"))
    assert res.backend == "opencv"
    assert (res.tracks.status == "ok").sum() >= 3
    err = detection_errors(res.tracks, load_flight(tiny_flight).truth)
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


def _frames(fl):
    return [(fr, *fl.load_pair(fr)) for fr in fl.frames]


def test_reset_repeats_the_flight_exactly(tiny_flight):
    """A repeat after reset() starts a fresh track: the same results as a new detector."""
    fl = load_flight(tiny_flight)
    params = resolve_params(fl, DetectParams(threshold_mode="default", backend="cpu"))
    det = FrameDetector(fl, params, "cpu")
    first = [det.detect(fr, left, right) for fr, left, right in _frames(fl)]
    assert len(det.history) == len(first)
    det._off_track = 1  # what a repeat must not inherit
    det.reset()
    assert det.history == [] and det._off_track == 0
    again = [det.detect(fr, left, right) for fr, left, right in _frames(fl)]
    fresh = FrameDetector(fl, params, "cpu")
    new = [fresh.detect(fr, left, right) for fr, left, right in _frames(fl)]
    for a, b, c in zip(first, again, new):
        assert a.status == b.status == c.status == "ok"
        assert np.array_equal(b.X_world, c.X_world) and b.residual == c.residual
        assert np.array_equal(a.X_world, b.X_world)
    el, er = det.last_edges()
    assert el.shape == er.shape == fl.load_pair(fl.frames[-1])[0].shape and el.any() and er.any()


def test_parameter_errors_name_the_parameter(tiny_flight):
    fl = load_flight(tiny_flight)
    cases = [
        (DetectParams(threshold_mode="profile"), "light_profile"),
        (DetectParams(threshold_mode="fixed", low=60.0, high=40.0), "low"),
        (DetectParams(threshold_mode="auto", high=0.0), "high"),
        (DetectParams(threshold_mode="sometimes"), "threshold_mode"),
        (DetectParams(stereo_check="maybe"), "stereo_check"),
        (DetectParams(detector="sift"), "detector"),
    ]
    for params, name in cases:
        with pytest.raises(ParameterError) as err:
            resolve_params(fl, params)
        assert err.value.param == name, (params, err.value)
    # the detector checks what it is given, resolved or not
    for params, name in cases[2:]:
        with pytest.raises(ParameterError) as err:
            FrameDetector(fl, params, "cpu")
        assert err.value.param == name, (params, err.value)
    good = resolve_params(fl, DetectParams(threshold_mode="default"))
    with pytest.raises(ParameterError) as err:
        FrameDetector(fl, good, "auto")  # a detector runs on a resolved backend
    assert err.value.param == "backend" and set(FRAME_BACKENDS) == {"cpu", "opencv", "cuda"}


def test_bad_thresholds_exit_2_naming_the_flag(tiny_flight):
    r = runner.invoke(app, ["detect", str(tiny_flight), "--low", "60", "--high", "20"])
    assert r.exit_code == 2
    assert "--low" in r.stderr and "--thresholds" not in r.stderr


def test_detection_errors_match_a_join_on_frame():
    """Errors of ok frames only, matched by frame number (reference: a pandas inner join)."""
    from throwcli.io.tracks import Truth

    rng = np.random.default_rng(3)
    tracks = pd.DataFrame({
        "frame": [5, 2, 7, 3, 9], "status": ["ok", "ok", "left_no_circle", "ok", "ok"],
        "x": rng.normal(size=5), "y": rng.normal(size=5), "z": rng.normal(size=5),
    })
    tf = np.array([2, 3, 5, 7])  # no truth for frame 9
    pos = rng.normal(size=(4, 3))
    truth = Truth(tf, tf / 100.0, pos)
    ref_t = pd.DataFrame({"frame": tf, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2]})
    m = tracks[tracks.status == "ok"].merge(ref_t, on="frame", suffixes=("", "_t"))
    ref = np.sqrt(((m[["x", "y", "z"]].to_numpy() - m[["x_t", "y_t", "z_t"]].to_numpy()) ** 2).sum(axis=1))
    got = detection_errors(tracks, truth)
    assert got.shape == (3,) and np.allclose(got, ref, rtol=0, atol=1e-15)


def test_physics_check_flags_a_wrong_frame_rate(tmp_path):
    """A flight.toml fps twice the cameras' makes the track fall at 4 g: a warning naming the
    frame rate, and exit 3 under --strict; the true rate passes."""
    import shutil

    src = Path(__file__).resolve().parents[1] / "flights" / "sample_plain"
    fl = tmp_path / "fl"
    shutil.copytree(src, fl)
    runner = CliRunner()
    res = runner.invoke(app, ["detect", str(fl), "--out", str(tmp_path / "a"), "--strict"])
    assert res.exit_code == 0, res.output
    assert "physics check" in res.output and "ok:" in res.output
    toml = (fl / "flight.toml").read_text()
    (fl / "flight.toml").write_text(toml.replace("fps = 110.0", "fps = 220.0"))
    res = runner.invoke(app, ["detect", str(fl), "--out", str(tmp_path / "b")])
    assert res.exit_code == 0
    assert "warning:" in res.stderr and "physics check" in res.stderr and "fps" in res.stderr
    res = runner.invoke(app, ["detect", str(fl), "--out", str(tmp_path / "c"), "--strict"])
    assert res.exit_code == 3 and "error:" in res.stderr and "physics check" in res.stderr


def test_track_runs_backwards_too(tiny_flight):
    """The backward pass's track: positions seeded in descending frame order predict the
    frame before them by the same least-squares line as forwards, with the gap a distance."""
    fl = load_flight(tiny_flight)
    det = FrameDetector(fl, resolve_params(fl, DetectParams(threshold_mode="default", backend="cpu")), "cpu")
    X0, v = np.array([0.1, -0.05, 2.5]), np.array([0.002, 0.03, -0.05])
    for f in (20, 19, 18, 17):
        det.seed_track(f, X0 + v * f)
    assert det.has_track(16) and det.has_track(14) and not det.has_track(12)
    X, gap, used = det._predict_left(15)
    assert np.allclose(X, X0 + v * 15) and gap == 2 and used == 4
    views = det.expected_views(16, ((900, 250), (1000, 260)), (300, 300), with_background=True)
    assert views is not None  # the track, not the crop prior, gives the views
    gate = config.GATE_CENTRE_PX + config.GATE_CENTRE_FRACTION * views[0].r
    assert views[0].uncertainty == pytest.approx(gate)


def test_backward_pass_redetects_failed_frames_from_the_later_track(tiny_flight):
    """A frame that failed forwards is detected again with the track of the frames after it;
    ok frames are left alone."""
    from throwcli.detect.flight import _backward_pass
    from throwcli.detect.frame import FrameResult

    fl = load_flight(tiny_flight)
    res = detect_flight(fl, DetectParams(threshold_mode="default", backend="cpu"))
    assert all(r.ok for r in res.frames)
    frames = list(res.frames)
    kept = frames[1:]
    frames[0] = FrameResult(frame=frames[0].frame, t=frames[0].t, status="left_no_circle")
    det = FrameDetector(fl, res.params, "cpu")
    _backward_pass(det, frames, fl, None)
    assert frames[0].ok and frames[0].windows != (config.RADIUS_INITIAL, config.RADIUS_INITIAL)
    assert np.linalg.norm(frames[0].X_world - res.frames[0].X_world) < 2e-3
    assert all(a is b for a, b in zip(frames[1:], kept))


def test_lockstep_equals_detect_frame_by_frame(tiny_flight):
    """The throughput mode (frame k of several streams per kernel call) gives every stream
    exactly the results of FrameDetector.detect on its frames in order; two flights (with
    and without background) and streams of different lengths side by side."""
    from throwcli.detect.lockstep import Stream, detect_lockstep

    flights = [load_flight(tiny_flight), load_flight(Path(__file__).resolve().parents[1] / "flights" / "sample_plain")]

    def make(fl, background=True):
        p = resolve_params(fl, DetectParams(threshold_mode="default", backend="cpu", background=background))
        return FrameDetector(fl, p, "cpu")

    plan = [(flights[0], True, None), (flights[0], True, 3), (flights[1], True, 24), (flights[1], False, 24),
            (flights[1], True, 24)]
    streams, ref = [], []
    for fl, bg, n in plan:
        frames = fl.frames[:n] if n else fl.frames
        pairs = {f: fl.load_pair(f) for f in frames}
        d = make(fl, bg)
        ref.append([d.detect(f, *pairs[f]) for f in frames])
        streams.append(Stream(make(fl, bg), frames, lambda k, fr=frames, pr=pairs: pr[fr[k]]))
    got: dict[int, list] = {}
    n = detect_lockstep(streams, lambda i, k, r: got.setdefault(i, []).append(r), max_frames=2)
    assert n == sum(len(r) for r in ref)

    def key(r):
        q = r.quality
        return (r.frame, r.status, r.message, r.left, r.right, r.uv_left, r.uv_right,
                None if r.X_world is None else r.X_world.tobytes(), repr(r.residual), r.verdict, r.thresholds,
                r.windows, r.background, None if q is None else repr(q))

    for i, rs in enumerate(ref):
        assert [key(r) for r in got[i]] == [key(r) for r in rs]
    assert sum(r.ok for r in ref[2]) > 10
    with pytest.raises(ParameterError):
        p = resolve_params(flights[0], DetectParams(detector="hough", backend="cpu"))
        detect_lockstep([Stream(FrameDetector(flights[0], p, "cpu"), flights[0].frames, lambda k: None)])
