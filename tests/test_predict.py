"""Prediction from matches (thesis 2.2.7, 3.9) and the predict command."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli import app
from throwcli.io.database import database_from_arrays
from throwcli.io.tracks import Observation, load_observation
from throwcli.predict import PredictParams, catch_zone_entry, knn_predict, predict_progressive, weights_for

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
    assert list(pred.columns) == ["observed", "frame", "t", "x", "y", "z"]
    assert list(match.columns) == ["observed", "rank", "trajectory", "shift", "distance"]
    assert list(icpt.columns) == ["observed", "t", "x", "y", "z"]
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


def test_tracks_csv_input(tmp_path):
    t = np.arange(8) / FPS
    df = pd.DataFrame({"frame": np.arange(8), "t": t, "status": ["ok"] * 3 + ["no_left"] + ["ok"] * 4, "x": t, "y": 0 * t, "z": 1 + 0 * t})
    df.loc[3, ["x", "y", "z"]] = np.nan
    p = tmp_path / "tracks.csv"
    df.to_csv(p, index=False)
    obs = load_observation(p)
    assert obs.fps == pytest.approx(FPS)
    assert len(obs) == 8 and np.isnan(obs.positions[3]).all() and obs.valid.sum() == 7
