"""Prediction from matches (thesis 2.2.7, 3.9) and the predict command."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app
from throwcli.config import PredictParams
from throwcli.errors import ParameterError
from throwcli.io.database import database_from_arrays
from throwcli.io.tracks import Observation, load_observation
from throwcli.predict.catchzone import catch_zone_entry
from throwcli.predict.kernels import extension
from throwcli.predict.predictor import Predictor, knn_predict
from throwcli.predict.progressive import predict_progressive
from throwcli.predict.weights import weights_for

FPS = 110.0


def _throw(p0, v0, n, kd=0.02, g=9.81, fps=FPS):
    """Semi-implicit small-step integration of a ball with quadratic drag (test-local)."""
    h = 1.0 / fps / 50
    p, v = np.array(p0, float), np.array(v0, float)
    out = []
    for _ in range(n):
        out.append(p.copy())
        for _ in range(50):
            a = -kd * np.linalg.norm(v) * v - np.array([0, 0, g])
            v = v + h * a
            p = p + h * v
    return np.array(out)


@pytest.fixture(scope="module")
def throws():
    rng = np.random.default_rng(0)
    return [_throw(rng.uniform([2.4, -0.05, 0.75], [2.6, 0.05, 0.85]), rng.uniform([-4.1, -0.1, 3.3], [-3.8, 0.1, 3.7]), int(rng.integers(60, 80))) for _ in range(30)]


def test_weights():
    np.testing.assert_allclose(weights_for(np.array([1.0, 2.0, 3.0]), False), [1 / 3] * 3)
    w = weights_for(np.array([0.0, 0.01, 0.02]), True)
    assert w.sum() == pytest.approx(1.0) and np.all((w > 0) & (w <= 1)) and w[0] > w[1] > w[2]


def test_positions_k1_reproduces_reference_and_extends(throws):
    db = database_from_arrays(throws)
    ref = throws[3]
    obs = ref[5:20]
    params = PredictParams(k=1, mode="positions", out_of_range_pct=0.0)
    idx, pos, m, fb = knn_predict(obs, db, FPS, params, end_index=len(ref) - 5 + 10)
    assert not fb and m.traj[0] == 3 and m.shift[0] == 5
    n_in = len(ref) - 20
    np.testing.assert_allclose(pos[:n_in], ref[20:], atol=1e-12)
    # past the reference's end: the drag continuation is smooth (a step like the last ones)
    step = np.linalg.norm(pos[n_in] - pos[n_in - 1])
    assert step == pytest.approx(np.linalg.norm(ref[-1] - ref[-2]), rel=0.05)
    assert idx[0] == 15 and np.all(np.diff(idx) == 1)


def test_deltas_is_launch_independent(throws):
    db = database_from_arrays(throws)
    ref = throws[7]
    offset = np.array([0.3, -0.2, 0.1])
    obs = ref[:20] + offset
    params = PredictParams(k=1, mode="deltas")
    idx, pos, m, _ = knn_predict(obs, db, FPS, params)
    assert m.traj[0] == 7 and m.distance[0] < 1e-12
    np.testing.assert_allclose(pos[: len(ref) - 20], ref[20:] + offset, atol=1e-12)


def test_catch_zone_entry():
    t = np.arange(5.0)
    p = np.array([[-3.0, 0, 0], [-2, 0, 0], [-1, 0, 0], [0, 0, 0], [1, 0, 0]])
    e = catch_zone_entry(t, p, (0, 0, 0), 1.5)
    assert e.t == pytest.approx(1.5) and e.position[0] == pytest.approx(-1.5)
    assert catch_zone_entry(t, p, (0, 5, 0), 1.0) is None
    assert catch_zone_entry(t[2:], p[2:], (0, 0, 0), 1.5) is None  # starts inside


def test_progressive_full_coverage(throws):
    db = database_from_arrays(throws[1:])
    truth = throws[0]
    obs = Observation(np.arange(len(truth)), np.arange(len(truth)) / FPS, truth.copy(), FPS)
    obs.positions[10] = np.nan  # a failed frame keeps its slot
    res = predict_progressive(obs, db, PredictParams(k=3, mode="deltas", min_observed=5, catch_centre=(0.0, 0.0, 0.8), catch_radius=0.35))
    assert [p.observed for p in res.predictions] == list(range(5, len(truth) + 1))
    for p in res.predictions:
        # every later frame of the input is predicted
        assert set(range(p.observed, len(truth))) <= set(p.index.tolist())
        assert np.all(np.isfinite(p.positions))
    assert res.first_catchable is not None


def _write_inputs(tmp_path, throws, truth):
    rows = [(f"r{i}", j, *p) for i, tr in enumerate(throws) for j, p in enumerate(tr)]
    db = tmp_path / "db.csv"
    pd.DataFrame(rows, columns=["trajectory", "index", "x", "y", "z"]).to_csv(db, index=False)
    t = np.arange(len(truth)) / FPS
    inp = tmp_path / "flight.csv"
    pd.DataFrame({"t": t, "x": truth[:, 0], "y": truth[:, 1], "z": truth[:, 2]}).to_csv(inp, index=False)
    tr = tmp_path / "truth.csv"
    pd.DataFrame({"frame": np.arange(len(truth)), "t": t, "x": truth[:, 0], "y": truth[:, 1], "z": truth[:, 2]}).to_csv(tr, index=False)
    return db, inp, tr


def test_predict_cli_writes_contract_files(tmp_path, throws):
    truth = throws[0]
    db, inp, tr = _write_inputs(tmp_path, throws[1:], truth)
    out = tmp_path / "out"
    res = CliRunner().invoke(
        app,
        ["predict", str(inp), "--db", str(db), "--out", str(out), "--k", "3", "--mode", "positions", "--catch-centre", "0,0,0.8", "--catch-radius", "0.35", "--truth", str(tr), "--plots"],
    )
    assert res.exit_code == 0, res.output
    pred = pd.read_csv(out / "predictions.csv")
    match = pd.read_csv(out / "matches.csv")
    icpt = pd.read_csv(out / "intercept.csv")
    # the contract's columns first, then (issues 11, 13) source, radius90 and the catch decision
    assert list(pred.columns) == ["observed", "frame", "t", "x", "y", "z", "source", "radius90"]
    assert list(match.columns) == ["observed", "rank", "trajectory", "shift", "distance"]
    assert list(icpt.columns) == ["observed", "t", "x", "y", "z", "t_estimate", "t_move", "t_flight", "catch_possible", "radius90"]
    assert set(pred["source"]) <= {"knn", "extrapolated", "fallback"}
    assert sorted(pred["observed"].unique()) == list(range(5, len(truth) + 1))
    assert set(match["rank"]) == {1, 2, 3} and match["trajectory"].str.startswith("r").all()
    # the track passes through the zone, so the intercept is found, on the zone's surface
    assert len(icpt) > 0
    d = np.linalg.norm(icpt[["x", "y", "z"]].to_numpy() - [0, 0, 0.8], axis=1)
    np.testing.assert_allclose(d, 0.35, atol=1e-9)
    assert "catch possible from observed frame" in res.output
    assert "error vs truth" in res.output
    assert (out / "prediction.png").stat().st_size > 0 and (out / "prediction_error.png").is_file()


def test_predict_cli_k_too_large_exit_2(tmp_path, throws):
    db, inp, _ = _write_inputs(tmp_path, throws[1:4], throws[0])
    res = CliRunner().invoke(app, ["predict", str(inp), "--db", str(db), "--out", str(tmp_path / "o"), "--k", "4"])
    assert res.exit_code == 2


def test_predict_cli_bad_options_exit_2(tmp_path, throws):
    db, inp, _ = _write_inputs(tmp_path, throws[1:4], throws[0])
    for extra in (["--mode", "nope"], ["--catch-centre", "1,2"], ["--out-of-range", "120"]):
        res = CliRunner().invoke(app, ["predict", str(inp), "--db", str(db), "--out", str(tmp_path / "o"), *extra])
        assert res.exit_code == 2, (extra, res.output)


def test_load_truth_is_strict_and_sorted(tmp_path):
    from throwcli.errors import InputError
    from throwcli.io.tracks import load_truth

    p = tmp_path / "truth.csv"
    p.write_text("frame,t,x,y,z,left_u\n2,0.02,1,2,3,5\n0,0.0,0,0,0,6\n1,0.01,1,1,1,7\n")
    tr = load_truth(p)
    assert tr.frames.tolist() == [0, 1, 2] and tr.positions[2].tolist() == [1.0, 2.0, 3.0]
    assert tr.table["left_u"].tolist() == [6.0, 7.0, 5.0] and tr.t[1] == pytest.approx(0.01)
    for text, problem in (("frame,x,y,z\n0,0,0,0\n0,1,1,1\n", "line 3: duplicate frame 0"),
                          ("frame,x,y,z\n0.5,0,0,0\n", "line 2: '0.5' in column 'frame' is not an integer"),
                          ("frame,x,y,z\n0,0,0,nan\n", "line 2: non-finite value 'nan' in column 'z'")):
        p.write_text(text)
        with pytest.raises(InputError) as exc:
            load_truth(p)
        assert problem in str(exc.value), str(exc.value)


def test_tracks_csv_input(tmp_path):
    t = np.arange(8) / FPS
    df = pd.DataFrame({"frame": np.arange(8), "t": t, "status": ["ok"] * 3 + ["no_left"] + ["ok"] * 4, "x": t, "y": 0 * t, "z": 1 + 0 * t})
    df.loc[3, ["x", "y", "z"]] = np.nan
    p = tmp_path / "tracks.csv"
    df.to_csv(p, index=False)
    obs = load_observation(p)
    assert obs.fps == pytest.approx(FPS)
    assert len(obs) == 8 and np.isnan(obs.positions[3]).all() and obs.valid.sum() == 7


def _rk4_drag_reference(last3, n_ext, fps, g, kd):
    """Plain-numpy continuation past a reference's end (thesis 2.2.3): RK4, two steps per frame."""
    r = np.asarray(last3, float)
    p = r[-1].copy()
    v = (3.0 * r[-1] - 4.0 * r[-2] + r[-3]) * (0.5 * fps)
    acc = lambda v: -kd * np.linalg.norm(v) * v - np.array([0.0, 0.0, g])  # noqa: E731
    h = 0.5 / fps
    out = []
    for _ in range(n_ext):
        for _ in range(2):
            a1 = acc(v)
            a2 = acc(v + 0.5 * h * a1)
            a3 = acc(v + 0.5 * h * a2)
            a4 = acc(v + h * a3)
            p = p + h / 6.0 * (v + 2 * (v + 0.5 * h * a1) + 2 * (v + 0.5 * h * a2) + (v + h * a3))
            v = v + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        out.append(p.copy())
    return np.array(out)


def test_extension_matches_numpy_rk4(throws):
    db = database_from_arrays(throws[:3])
    for t in range(3):
        L = int(db.lengths[t])
        got = extension(db.positions, t, L, 50, FPS, 9.81, 0.02)
        np.testing.assert_allclose(got, _rk4_drag_reference(db.positions[t, L - 3:L], 50, FPS, 9.81, 0.02), rtol=0, atol=1e-12)


def test_extension_bounces_on_a_known_plane(throws):
    """Past a reference's end the continuation must not fly through a known plane (issue 11):
    it bounces at the contact height, as the plain-numpy reference does."""
    from naive_predict import naive_extension

    db = database_from_arrays(throws[:3])
    contact = 0.4
    for t in range(3):
        L = int(db.lengths[t])
        free = extension(db.positions, t, L, 80, FPS, 9.81, 0.02)
        assert free[:, 2].min() < contact  # without the plane it falls through
        got = extension(db.positions, t, L, 80, FPS, 9.81, 0.02, np.array([contact, 0.9, 0.85]))
        assert got[:, 2].min() >= contact - 1e-12
        np.testing.assert_allclose(got, naive_extension(db.positions[t, :L], 80, FPS, 9.81, 0.02, contact, 0.9, 0.85), rtol=0, atol=1e-9)
    # through the Predictor: a database with a table plane keeps every predicted height above it
    db.table_z, db.ball_radius = 0.37, 0.03
    idx, pos, m, fb = knn_predict(throws[3][:25], db, FPS, PredictParams(k=3), end_index=len(throws[3]) + 60)
    assert not fb and pos[:, 2].min() >= 0.4 - 1e-9


@pytest.mark.parametrize("mode,weighted,subframe", [("deltas", False, True), ("positions", True, True), ("deltas", True, False)])
def test_predictor_equals_reference_path(throws, mode, weighted, subframe):
    """Predictor (workspace, lazy continuation, floor cut while predicting, warm start) against
    the plain-numpy reference written from the equations (tests/naive_knn.py for the matches,
    tests/naive_predict.py for alignment, weights, continuation and sum), then the floor cut."""
    from naive_knn import naive_knn
    from naive_predict import naive_prediction

    trajs = throws[1:]
    db = database_from_arrays(trajs)
    rng = np.random.default_rng(2)
    track = throws[0] + rng.normal(scale=0.002, size=throws[0].shape)
    track[7] = np.nan
    params = PredictParams(k=3, mode=mode, weighted=weighted, subframe=subframe, out_of_range_pct=20.0, z_floor=0.3)
    pr = Predictor(db, FPS, params, max_observed=4)  # buffers grow
    N = len(track)
    for n in range(5, N + 1, 4):
        idx, pos, m, fb = pr.query(track, n, end_index=N - 1)
        assert not fb
        o = track[:n]
        ref = naive_knn(o, trajs, 3, mode, 20.0)
        r_traj = np.array([r[0] for r in ref])
        r_shift = np.array([r[1] for r in ref])
        assert np.array_equal(r_traj, m.traj) and np.array_equal(r_shift, m.shift)
        np.testing.assert_allclose(m.distance, [r[2] for r in ref], rtol=0, atol=1e-12)
        mandatory = max(int(max(len(trajs[t]) - 1 - s for t, s in zip(r_traj, r_shift))), N - 1)
        f_last = max(mandatory, n - 1 + int(np.ceil(params.max_horizon_s * FPS)), n)
        full = naive_prediction(o, trajs, r_traj, r_shift, [r[2] for r in ref], mode == "deltas", weighted, subframe, n, f_last, FPS, 9.81, 0.0204)
        ridx = np.arange(n, f_last + 1)
        below = np.flatnonzero((ridx > mandatory) & (full[:, 2] < params.z_floor))
        keep = max(len(ridx) if len(below) == 0 else int(below[0]), int(np.searchsorted(ridx, mandatory, side="right")))
        assert np.array_equal(idx, ridx[:keep])
        # the golden-section search ends within ~1e-8 frames (about 0.1 um of path)
        np.testing.assert_allclose(pos, full[:keep], rtol=0, atol=1e-7)
        # a one-off prediction (a fresh Predictor, no warm start) agrees exactly
        k_idx, k_pos, _, _ = knn_predict(o, db, FPS, params, end_index=N - 1)
        assert np.array_equal(k_idx, idx) and np.array_equal(k_pos, pos)


def test_predictor_threads_deterministic(throws):
    import numba

    db = database_from_arrays(throws[1:])
    before = numba.get_num_threads()
    outs = []
    try:
        for nt in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(nt)
            pr = Predictor(db, FPS, PredictParams(k=3, mode="deltas"))
            pr.matcher.parallel = True
            outs.append(pr.query(throws[0][:30], end_index=60))
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(outs[0][1], outs[1][1]) and np.array_equal(outs[0][2].traj, outs[1][2].traj)


def test_predictor_prepare_then_query_is_a_fresh_start(throws):
    """prepare() warms up and forgets; queries after it equal those of a fresh, unprepared
    Predictor, and a Predictor keeps answering for a second flight after reset()."""
    db = database_from_arrays(throws[2:])
    params = PredictParams(k=3, mode="deltas")
    warm = Predictor(db, FPS, params).prepare()
    cold = Predictor(db, FPS, params)
    for track in (throws[0], throws[1]):
        for n in (6, 12, 25):
            a, b = warm.query(track, n, end_index=len(track) - 1), cold.query(track, n, end_index=len(track) - 1)
            assert np.array_equal(a.index, b.index) and np.array_equal(a.positions, b.positions)
            assert np.array_equal(a.matches.traj, b.matches.traj) and a.fallback == b.fallback is False
        warm.reset()


def test_params_errors_name_the_parameter(throws):
    db = database_from_arrays(throws[:3])
    cases = [({"k": 0}, "k"), ({"mode": "nope"}, "mode"), ({"out_of_range_pct": 120.0}, "out_of_range_pct"),
             ({"min_observed": 1}, "min_observed"), ({"t_move": -1.0}, "t_move"), ({"catch_radius": 0.0}, "catch_radius"),
             ({"catch_centre": (1.0, 2.0)}, "catch_centre"), ({"k": 4}, "k")]
    for kw, param in cases:
        with pytest.raises(ParameterError) as exc:
            Predictor(db, FPS, PredictParams(**kw))
        assert exc.value.param == param and "--" not in str(exc.value)
    with pytest.raises(ParameterError) as exc:
        Predictor(db, FPS, PredictParams(k=1), exclude=[7])
    assert exc.value.param == "exclude"


def test_kept_continuations_follow_their_reference(throws):
    """The Predictor keeps each reference's continuation between queries (a few slots, the least
    recently used one taken for a new reference; all dropped when the buffer grows): queried on
    many flights, with more distinct neighbours than slots and a horizon that grows, every
    prediction equals the plain-numpy reference (tests/naive_predict.py) and a fresh
    Predictor's, exactly."""
    from naive_knn import naive_knn
    from naive_predict import naive_prediction

    trajs = throws[8:]
    db = database_from_arrays(trajs)
    params = PredictParams(k=3, mode="deltas", out_of_range_pct=20.0, z_floor=0.3)
    pr = Predictor(db, FPS, params, max_observed=4)
    rng = np.random.default_rng(5)
    seen = set()
    for j, base in enumerate(throws[:8]):
        track = base + rng.normal(scale=0.003, size=base.shape)
        N = len(track)
        pr.reset()
        for n in (6, 9, 17, 30):
            end = N - 1 + 40 * j  # the horizon, and with it the continuation buffer, grows
            idx, pos, m, fb = pr.query(track, n, end_index=end)
            seen.update(m.traj.tolist())
            ref = naive_knn(track[:n], trajs, 3, "deltas", 20.0)
            r_traj, r_shift = np.array([r[0] for r in ref]), np.array([r[1] for r in ref])
            assert np.array_equal(r_traj, m.traj) and np.array_equal(r_shift, m.shift)
            mandatory = max(int(max(len(trajs[t]) - 1 - s for t, s in zip(r_traj, r_shift))), end)
            f_last = max(mandatory, n - 1 + int(np.ceil(params.max_horizon_s * FPS)), n)
            full = naive_prediction(track[:n], trajs, r_traj, r_shift, [r[2] for r in ref], True, False, True, n, f_last, FPS, 9.81, 0.0204)
            ridx = np.arange(n, f_last + 1)
            below = np.flatnonzero((ridx > mandatory) & (full[:, 2] < params.z_floor))
            keep = max(len(ridx) if len(below) == 0 else int(below[0]), int(np.searchsorted(ridx, mandatory, side="right")))
            assert np.array_equal(idx, ridx[:keep])
            np.testing.assert_allclose(pos, full[:keep], rtol=0, atol=1e-7)
            f_idx, f_pos, _, _ = Predictor(db, FPS, params, warm_start=False).query(track, n, end_index=end)
            assert np.array_equal(f_idx, idx) and np.array_equal(f_pos, pos)
    assert len(seen) > 3 * 4  # more neighbours than slots: some were taken over


def test_finite_rows_match_numpy():
    """The hybrid's observed rows: those with three finite coordinates among the first n, at
    times index / fps."""
    from throwcli.predict.kernels import finite_rows

    rng = np.random.default_rng(3)
    obs = rng.normal(size=(40, 3))
    obs[[2, 9, 10, 33], [0, 2, 1, 0]] = [np.nan, np.inf, np.nan, -np.inf]
    for n in (0, 1, 10, 35, 40):
        t, p = np.empty(40), np.empty((40, 3))
        k = finite_rows(obs, n, 110.0, t, p)
        ok = np.flatnonzero(np.isfinite(obs[:n]).all(axis=1))
        assert k == len(ok)
        assert np.array_equal(t[:k], ok / 110.0) and np.array_equal(p[:k], obs[ok])
