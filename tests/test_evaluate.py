"""Evaluation (leave-one-out and flights with truth) and the baselines."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app
from throwcli.plots.predict import plot_evaluation
from throwcli.predict.baselines import drag_fit, drag_predict, poly2_predict
from throwcli.predict.evaluate import default_methods, run_evaluation

FPS = 110.0


def _throw(p0, v0, n, kd=0.02, g=9.81):
    h = 1.0 / FPS / 50
    p, v = np.array(p0, float), np.array(v0, float)
    out = []
    for _ in range(n):
        out.append(p.copy())
        for _ in range(50):
            v = v + h * (-kd * np.linalg.norm(v) * v - np.array([0, 0, g]))
            p = p + h * v
    return np.array(out)


@pytest.fixture(scope="module")
def throws():
    rng = np.random.default_rng(2)
    return [_throw(rng.uniform([2.45, -0.02, 0.78], [2.55, 0.02, 0.82]), rng.uniform([-4.0, -0.05, 3.4], [-3.9, 0.05, 3.6]), 70) for _ in range(14)]


def test_poly2_exact_on_parabola():
    t = np.arange(20) / FPS
    p = np.column_stack([1 + t, 2 - t, 3 + t - 4.9 * t**2])
    tf = np.array([0.3, 0.5])
    np.testing.assert_allclose(poly2_predict(t, p, tf), np.column_stack([1 + tf, 2 - tf, 3 + tf - 4.9 * tf**2]), atol=1e-10)


def test_drag_fit_recovers_model(throws):
    tr = throws[0]
    t = np.arange(len(tr)) / FPS
    _, p0, v0, kd = drag_fit(t[:25], tr[:25])
    assert kd == pytest.approx(0.02, abs=2e-3)
    err = np.linalg.norm(drag_predict(t[:25], tr[:25], t[-1:])[0] - tr[-1])
    assert err < 2e-3


def test_run_evaluation(tmp_path, throws):
    rows = [(i, j, j / FPS, *p) for i, tr in enumerate(throws[1:]) for j, p in enumerate(tr)]
    db = tmp_path / "db.csv"
    pd.DataFrame(rows, columns=["trajectory", "index", "t", "x", "y", "z"]).to_csv(db, index=False)
    flight = tmp_path / "f1"
    flight.mkdir()
    (flight / "flight.toml").write_text("fps = 110\n")
    tr = throws[0]
    pd.DataFrame({"frame": np.arange(len(tr)), "t": np.arange(len(tr)) / FPS, "x": tr[:, 0], "y": tr[:, 1], "z": tr[:, 2]}).to_csv(flight / "truth.csv", index=False)
    all_m = default_methods()
    sel = {k: all_m[k] for k in ("knn-deltas-k3-w-or20", "knn-positions-k1-u-or0", "poly2", "kalman", "drag")}
    res = run_evaluation(db, [flight], [10, 20], tmp_path / "ev", max_queries=5, centre=(0.0, 0.0, 0.8), radius=0.35, methods=sel)
    plot_evaluation(res.table, tmp_path / "ev" / "evaluation.png")
    table = pd.read_csv(tmp_path / "ev" / "evaluation.csv")
    assert list(table.columns[:6]) == ["method", "n", "metric", "median", "p95", "coverage"]
    assert set(table["source"]) == {"loo", "truth"} and res.n_loo == 5
    end = table[table["metric"] == "end"]
    assert (end["coverage"] == 1.0).all()
    assert (end["median"] <= end["p95"] + 1e-15).all()
    assert (tmp_path / "ev" / "evaluation.png").is_file()
    assert len(table[(table["metric"] == "intercept") & table["median"].notna()]) > 0


def test_evaluate_cli(tmp_path, throws):
    rows = [(i, j, *p) for i, tr in enumerate(throws) for j, p in enumerate(tr)]
    db = tmp_path / "db.csv"
    pd.DataFrame(rows, columns=["trajectory", "index", "x", "y", "z"]).to_csv(db, index=False)
    res = CliRunner().invoke(app, ["evaluate", "--db", str(db), "--observed", "10,20", "--max-queries", "3", "--out", str(tmp_path / "ev"), "--methods", "knn-deltas-k3-u-or20,poly2"])
    assert res.exit_code == 0, res.output
    assert "median end-point error" in res.output
    bad = CliRunner().invoke(app, ["evaluate", "--db", str(db), "--methods", "nope", "--out", str(tmp_path / "ev2")])
    assert bad.exit_code == 2
