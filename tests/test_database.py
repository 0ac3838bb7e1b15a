"""Reference database loading and validation (exit 3 naming file, trajectory and line)."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app
from throwcli.errors import InputError
from throwcli.io.database import load_database

GOOD = "trajectory,index,x,y,z\n"


def _write(tmp_path, text, name="db.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _db_rows(n_traj=3, length=6, with_t=False, fps=110.0):
    rows = []
    for i in range(n_traj):
        for j in range(length):
            rows.append({"trajectory": f"thr{i}", "index": j, **({"t": j / fps} if with_t else {}), "x": i + 0.1 * j, "y": 0.0, "z": 1.0 - 0.01 * j * j})
    return pd.DataFrame(rows)


def test_loads_any_order_and_string_ids(tmp_path):
    df = _db_rows().sample(frac=1.0, random_state=0)
    db = load_database(_write(tmp_path, df.to_csv(index=False)))
    assert db.ids == ["thr0", "thr1", "thr2"]
    assert db.positions.shape == (3, 6, 3) and list(db.lengths) == [6, 6, 6]
    np.testing.assert_allclose(db.trajectory(1)[:, 0], 1 + 0.1 * np.arange(6))


def test_integer_ids_sort_numerically_and_pad(tmp_path):
    text = GOOD + "10,0,0,0,0\n10,1,1,0,0\n2,0,5,0,0\n2,1,6,0,0\n2,2,7,0,0\n"
    db = load_database(_write(tmp_path, text))
    assert db.ids == ["2", "10"]
    assert list(db.lengths) == [3, 2]
    assert np.isnan(db.positions[1, 2]).all()


def test_resampling_to_flight_rate(tmp_path):
    # 220 Hz samples of a parabola, loaded at 110 fps: every other sample
    df = _db_rows(n_traj=1, length=21, with_t=True, fps=220.0)
    db = load_database(_write(tmp_path, df.to_csv(index=False)), fps=110.0)
    assert db.lengths[0] == 11
    np.testing.assert_allclose(db.trajectory(0), df[["x", "y", "z"]].to_numpy()[::2], atol=1e-12)
    cubic = load_database(_write(tmp_path, df.to_csv(index=False)), fps=110.0, resample="cubic")
    np.testing.assert_allclose(cubic.trajectory(0), df[["x", "y", "z"]].to_numpy()[::2], atol=1e-9)
    same = load_database(_write(tmp_path, _db_rows(with_t=True).to_csv(index=False)), fps=110.0)
    assert list(same.lengths) == [6, 6, 6]


BAD = [
    ("trajectory,index,x,y\n1,0,0,0\n1,1,0,0\n", "missing column(s) z", "line 1"),
    (GOOD + "1,0,0,0,0\n1,1,0,,0\n", "y is empty", "trajectory 1, line 3"),
    (GOOD + "1,0,0,0,0\n1,1,0,abc,0\n", "not a number", "trajectory 1, line 3"),
    (GOOD + "1,0,0,0,0\n1,1,0,nan,0\n", "not finite", "trajectory 1, line 3"),
    (GOOD + "1,0,0,0,0\n1,1,inf,0,0\n", "not finite", "trajectory 1, line 3"),
    (GOOD + "1,0,0,0,0\n1,1,0,0,0\n1,1,0,0,0\n", "duplicate index 1", "trajectory 1, line 4"),
    (GOOD + "a,0,0,0,0\na,1,0,0,0\na,3,0,0,0\n", "gap in index: 3 follows 1", "trajectory a, line 4"),
    (GOOD + "a,0,0,0,0\na,1,0,0,0\nb,0,0,0,0\n", "at least two positions", "trajectory b, line 4"),
    ("trajectory,index,t,x,y,z\na,0,0,0,0,0\na,1,0.01,0,0,0\na,2,0.01,0,0,0\n", "t is not increasing", "trajectory a, line 4"),
    (GOOD + "a,0,0,0,0\na,1.5,0,0,0\n", "index is not an integer", "trajectory a, line 3"),
]


@pytest.mark.parametrize("text,problem,where", BAD)
def test_bad_database(tmp_path, text, problem, where):
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as exc:
        load_database(path)
    msg = str(exc.value)
    assert str(path) in msg and problem in msg and where in msg


@pytest.mark.parametrize("text,problem,where", BAD)
def test_bad_database_exit_3_through_predict(tmp_path, text, problem, where):
    db = _write(tmp_path, text)
    t = np.arange(12) / 110.0
    obs = tmp_path / "obs.csv"
    pd.DataFrame({"t": t, "x": t, "y": 0 * t, "z": 1 - t * t}).to_csv(obs, index=False)
    res = CliRunner().invoke(app, ["predict", str(obs), "--db", str(db), "--out", str(tmp_path / "out")])
    assert res.exit_code == 3, res.output
    err = res.stderr if hasattr(res, "stderr") and res.stderr else res.output
    assert problem in err and where in err and "db.csv" in err


def test_blank_lines_keep_file_line_numbers(tmp_path):
    # the shared strict reader counts the lines pandas skips, so "line N" is the file's line
    path = _write(tmp_path, GOOD + "1,0,0,0,0\n\n1,1,0,abc,0\n")
    with pytest.raises(InputError) as exc:
        load_database(path)
    assert "trajectory 1, line 4" in str(exc.value)


def test_resample_is_a_parameter_error(tmp_path):
    from throwcli.errors import ParameterError

    with pytest.raises(ParameterError) as exc:
        load_database(_write(tmp_path, _db_rows().to_csv(index=False)), resample="spline")
    assert exc.value.param == "resample" and "linear, cubic" in exc.value.problem
