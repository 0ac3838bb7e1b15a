"""The trajectory pass (detect/consistency.py): predictions from the ok neighbours against a
plain-numpy ballistic truth, and its decisions with a stand-in detector."""

import numpy as np

from throwcli import config
from throwcli.detect.consistency import predictions, trajectory_pass
from throwcli.detect.frame import FrameResult

FPS = 100.0


def ballistic(frames):
    t = np.asarray(frames, float) / FPS
    p0, v0, g = np.array([0.1, -0.2, 2.0]), np.array([1.5, 0.8, -4.0]), np.array([0.0, 9.81, 0.0])
    return p0 + v0 * t[:, None] + 0.5 * g * t[:, None] ** 2


def test_two_and_one_sided_predictions_recover_a_quadratic():
    f = np.array([0, 1, 2, 3, 5, 6, 7, 8, 9])
    X = ballistic(f)
    preds = predictions(f, X, 4)
    assert len(preds) == 3  # both sides, before only, after only
    for p in preds:
        assert np.allclose(p, ballistic([4])[0], atol=1e-9)


def test_one_outlier_among_the_neighbours_is_dropped():
    f = np.array([0, 1, 2, 3, 5, 6, 7, 8])
    X = ballistic(f)
    X[5] += [0.03, 0.0, 0.0]  # 30 mm off
    p = predictions(f, X, 4)[0]
    assert np.linalg.norm(p - ballistic([4])[0]) < 1e-6


def test_no_prediction_across_a_gap_or_outside():
    f = np.array([0, 1, 2, 3, 20, 21, 22, 23])
    X = ballistic(f)
    assert predictions(f, X, 11) == []
    assert predictions(f, X, 40) == []
    # extrapolation one frame past an end, from that side's four
    got = predictions(f, X, 24)
    assert len(got) == 1 and np.allclose(got[0], ballistic([24])[0], atol=1e-9)


class StandIn:
    """A detector whose re-detections are scripted: frame -> X_left (or None: fails)."""

    backgrounds = None

    def __init__(self, redo, found=None):
        self.redo = redo  # what fit_at finds
        self.found = found or {}  # what detect_at finds
        self.asked = []
        self.fitted = []

    def reset(self):
        pass

    def _res(self, frame, X, status="ok"):
        r = FrameResult(frame=frame, t=frame / FPS, status=status)
        if X is not None:
            r.X_left = np.asarray(X, float)
            r.X_world = r.X_left.copy()
        return r

    def detect_at(self, frame, left, right, X, background=True):
        self.asked.append(frame)
        if frame in self.found:
            return self._res(frame, self.found[frame])
        return self._res(frame, None, "right_no_edges")

    def fit_at(self, frame, X):
        self.fitted.append(frame)
        got = self.redo.get(frame)
        return None if got is None else self._res(frame, got)


class Flight:
    def load_pair(self, frame):
        return None, None


def flight_results(n=20):
    X = ballistic(range(n))
    return X, [FrameResult(frame=i, t=i / FPS, status="ok", X_left=X[i].copy(), X_world=X[i].copy()) for i in range(n)]


def test_an_ok_frame_off_the_trajectory_is_demoted_when_no_redo_agrees():
    X, res = flight_results()
    res[8].X_left = X[8] + [0.0, 0.0, 0.025]  # 25 mm along the depth: a wrong circle
    res[12].X_left = X[12] + [0.0, 0.003, 0.0]  # 3 mm: noise, stays
    det = StandIn({})
    changed = trajectory_pass(det, res, Flight(), None, set())
    assert changed == 1
    assert res[8].status == "low_confidence" and "off the flight's trajectory" in res[8].message
    assert all(r.ok for i, r in enumerate(res) if i != 8)
    assert det.asked == [8]


def test_a_redo_within_tolerance_replaces_the_frame():
    X, res = flight_results()
    res[5] = FrameResult(frame=5, t=0.05, status="low_confidence", X_left=X[5] + 0.04)
    res[9] = FrameResult(frame=9, t=0.09, status="stereo_mismatch")
    res[14] = FrameResult(frame=14, t=0.14, status="right_no_edges")
    ok_mm = config.TRAJ_ACCEPT_M * 0.5
    det = StandIn({5: X[5] + [ok_mm, 0, 0], 9: X[9] + [0, 0, 3 * config.TRAJ_ACCEPT_M], 14: X[14]})
    trajectory_pass(det, res, Flight(), None, set())
    assert res[5].ok and np.allclose(res[5].X_left, X[5] + [ok_mm, 0, 0])
    assert res[9].status == "stereo_mismatch"  # the redo was too far from the curve
    assert res[14].ok


def test_input_problems_and_the_ends_beyond_the_reach_stay():
    X, res = flight_results(30)
    res[3] = FrameResult(frame=3, t=0.03, status="missing_image")
    for i in range(20, 30):
        res[i] = FrameResult(frame=i, t=i / FPS, status="right_no_edges")
    det = StandIn({i: X[i] for i in range(30)}, found={i: X[i] for i in range(30)})
    trajectory_pass(det, res, Flight(), None, {"missing_image"})
    assert res[3].status == "missing_image"
    # past the end only as far as the trusted frames' curve reaches; redone frames never
    # extend it
    reach = config.TRAJ_MAX_GAP
    assert all(r.ok for r in res[20:20 + reach])
    assert not any(r.ok for r in res[20 + reach:30])


def test_an_extrapolation_never_fixes_the_radii():
    # past the end the curve is one-sided: only a free detection may agree with it
    X, res = flight_results(24)
    for i in range(20, 24):
        res[i] = FrameResult(frame=i, t=i / FPS, status="right_no_edges")
    det = StandIn({i: X[i] for i in range(24)})
    trajectory_pass(det, res, Flight(), None, set())
    assert det.fitted == [] and not any(r.ok for r in res[20:])
    assert det.asked == [20, 21, 22, 23]


def test_too_few_ok_frames_changes_nothing():
    X, res = flight_results(config.TRAJ_MIN_OK - 1)
    res[2].X_left = X[2] + 0.05
    assert trajectory_pass(StandIn({}), res, Flight(), None, set()) == 0
    assert all(r.ok for r in res)


def test_a_short_run_that_jumps_is_judged_by_its_neighbours_line():
    # frames 0-2 on a distractor (positions 0.3 m apart), a gap, then the ball's flight
    X, res = flight_results(20)
    for i in range(3, 10):
        res[i] = FrameResult(frame=i, t=i / FPS, status="right_no_edges")
    for i, dx in zip(range(3), (0.0, 0.3, -0.2)):
        res[i].X_left = X[i] + [0.5 + dx, 0.0, 0.0]
    trajectory_pass(StandIn({}), res, Flight(), None, set())
    assert [r.status for r in res[:3]] == ["low_confidence"] * 3
    assert all(r.ok for r in res[10:])


def test_pair_prediction_is_the_line_through_the_two_nearest():
    from throwcli.detect.consistency import pair_prediction

    f = np.array([3, 4, 9])
    X = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [5.0, 5.0, 5.0]])
    assert np.allclose(pair_prediction(f, X, 5), [0.2, 0.0, 1.0])
    assert pair_prediction(f, X, 7) is None  # one neighbour within reach


def test_the_cli_switch_reaches_the_pass(tmp_path):
    # `throwcli detect --no-trajectory-check` is the detection without the last pass
    from pathlib import Path

    import pandas as pd
    from typer.testing import CliRunner

    from throwcli.cli.app import app
    from throwcli.config import DetectParams
    from throwcli.detect.flight import detect_flight

    flight = Path(__file__).resolve().parents[1] / "flights" / "sample_clutter"
    got = {}
    for flag in ("--trajectory-check", "--no-trajectory-check"):
        res = CliRunner().invoke(app, ["detect", str(flight), flag, "--out", str(tmp_path / flag)])
        assert res.exit_code == 0, res.output
        got[flag] = pd.read_csv(tmp_path / flag / "tracks.csv").status.tolist()
    off = detect_flight(flight, DetectParams(threshold_mode="default", trajectory_check=False)).tracks.status.tolist()
    on = detect_flight(flight, DetectParams(threshold_mode="default")).tracks.status.tolist()
    assert on != off  # the pass changes this flight (it demotes frames off the curve)
    assert got["--no-trajectory-check"] == off and got["--trajectory-check"] == on
