"""Hardening of the prediction's inputs (issue 14): bounded memory, plausible magnitudes,
finite option values, detect's input problems surfaced by ``predict FLIGHT``, and readers
that answer bad files with exit 3 and one line.

The bad inputs are built in tmp_path from the bundled flight (``flights/sample_plain``:
its truth.csv as a track) and the bundled reference database.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli import config
from throwcli.cli.app import app
from throwcli.config import PredictParams
from throwcli.errors import InputError, ParameterError
from throwcli.io.database import load_database
from throwcli.io.tracks import load_observation, load_truth

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = ROOT / "flights" / "sample_plain"
DB = ROOT / "reference_db" / "reference_db.csv"


def _err(res) -> str:
    """What a CliRunner run printed on stderr (all output where the runner mixes them)."""
    return (getattr(res, "stderr", "") or "") or res.output


def _run(args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _one_error_line(res) -> str:
    """The run's one ``error:`` line (no traceback, no second error line)."""
    err = _err(res)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    return lines[0]


def _truth_df() -> pd.DataFrame:
    return pd.read_csv(FLIGHT / "truth.csv")


def _write_track(tmp_path, columns=("t", "x", "y", "z"), name="track.csv", edit=None) -> Path:
    """The bundled flight's true positions as a track CSV (``edit(df)`` may spoil it)."""
    df = _truth_df()[list(columns)].astype(object)
    if edit is not None:
        edit(df)
    p = tmp_path / name
    df.to_csv(p, index=False)
    return p


def _db_lines() -> list[str]:
    return DB.read_text().splitlines()


def _write_db(tmp_path, lines, name="db.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _set_cell(lines, line_no, column, value) -> list[str]:
    """``lines`` with the cell of ``column`` on file line ``line_no`` (header = 1) replaced."""
    out = list(lines)
    header = out[0].split(",")
    cells = out[line_no - 1].split(",")
    cells[header.index(column)] = value
    out[line_no - 1] = ",".join(cells)
    return out


def _last_line_of_trajectory(lines, traj="0") -> int:
    return max(i for i, ln in enumerate(lines, start=1) if i > 1 and ln.split(",")[0] == traj)


# --- 1. bounded memory: one absurd cell must not ask for gigabytes ---------------------------

_CHILD = r"""
import json, resource, sys
# a regression that allocates the grid would die of MemoryError here, not take the machine
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
from typer.testing import CliRunner
from throwcli.cli.app import app
out = []
for args in json.loads(sys.argv[1]):
    res = CliRunner().invoke(app, args)
    err = (getattr(res, "stderr", "") or "") or res.output
    out.append([res.exit_code, err])
print(json.dumps(out))
"""


def test_absurd_cells_are_rejected_before_allocating(tmp_path):
    lines = _db_lines()
    last = _last_line_of_trajectory(lines)
    db_t = _write_db(tmp_path, _set_cell(lines, last, "t", "1e5"), "db_t.csv")  # 46 GiB of resampling
    n = len(_truth_df())

    def at_end(col, value):
        def edit(df):
            df.loc[n - 1, col] = value
        return edit

    tr_frame = _write_track(tmp_path, ("frame", "x", "y", "z"), "frame.csv", at_end("frame", "1000000000"))  # 7.45 GiB grid
    tr_t = _write_track(tmp_path, ("t", "x", "y", "z"), "t.csv", at_end("t", "1e9"))  # 820 GiB grid
    tr_both = _write_track(tmp_path, ("frame", "t", "x", "y", "z"), "both.csv", at_end("frame", "1000000000"))
    tiny = _write_track(tmp_path, ("t", "x", "y", "z"), "tiny.csv", lambda df: df.__setitem__("t", [f"{i}e-300" for i in range(n)]))
    good = _write_track(tmp_path)
    out = tmp_path / "out"
    cases = [
        # issue 11: one absurd trajectory is skipped by default; --strict makes it the error
        ["predict", str(good), "--db", str(db_t), "--out", str(out), "--strict"],
        ["predict", str(tr_frame), "--db", str(DB), "--out", str(out)],
        ["predict", str(tr_t), "--db", str(DB), "--out", str(out)],
        ["predict", str(tr_both), "--db", str(DB), "--out", str(out), "--fps", "110"],
        ["predict", str(tiny), "--db", str(DB), "--out", str(out)],
        ["predict", str(good), "--db", str(DB), "--out", str(out), "--fps", "1e9"],
    ]
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(cases)], capture_output=True, text=True, cwd=ROOT, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (c_db, e_db), (c_fr, e_fr), (c_t, e_t), (c_both, e_both), (c_tiny, e_tiny), (c_fps, e_fps) = json.loads(proc.stdout.splitlines()[-1])
    assert c_db == 3 and f"db_t.csv: trajectory 0, line {last}: t = 1e5" in e_db and "MAX_FLIGHT_S" in e_db, e_db
    assert c_fr == 3 and f"frame.csv: line {n + 1}: frame 1000000000" in e_fr and "MAX_TRACK_FRAMES" in e_fr, e_fr
    assert c_t == 3 and f"t.csv: line {n + 1}: t = 1e9" in e_t and "MAX_FLIGHT_S" in e_t, e_t
    assert c_both == 3 and f"both.csv: line {n + 1}: frame 1000000000" in e_both, e_both
    assert c_tiny == 3 and "tiny.csv" in e_tiny and "PREDICT_FPS_RANGE" in e_tiny, e_tiny
    assert c_fps == 2 and "--fps" in e_fps, e_fps
    for err in (e_db, e_fr, e_t, e_both, e_tiny, e_fps):
        assert "internal error" not in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_database_size_is_judged_before_resampling(tmp_path):
    # 2,000 two-sample trajectories spanning 9 s (48 KB) resampled at 1000 fps would be 18 M
    # positions (430 MB per copy): refused by the plan, before any trajectory is resampled
    rows = ["trajectory,index,t,x,y,z"] + [f"{j},{i},{9.0 * i},0,0,{i}" for j in range(2000) for i in range(2)]
    path = _write_db(tmp_path, rows)
    with pytest.raises(InputError) as exc:
        load_database(path, fps=1000.0)
    msg = str(exc.value)
    assert str(path) in msg and "line 2" in msg and "18002000 positions" in msg and "DB_MAX_POSITIONS" in msg


def test_database_padding_is_bounded(tmp_path, monkeypatch):
    # one long trajectory and many short ones: the padded array is trajectories x longest
    monkeypatch.setattr(config, "DB_MAX_POSITIONS", 1000)
    rows = ["trajectory,index,x,y,z"] + [f"long,{i},0,0,{i * 1e-3}" for i in range(200)] + [f"s{j},{i},0,0,0" for j in range(10) for i in range(2)]
    with pytest.raises(InputError) as exc:
        load_database(_write_db(tmp_path, rows))
    assert "trajectory long, line 2" in str(exc.value) and "2200 positions" in str(exc.value)


def test_database_rate_implied_by_t_is_bounded(tmp_path):
    rows = ["trajectory,index,t,x,y,z"] + [f"{j},{i},{i * 1e-6},0,0,{i}" for j in range(2) for i in range(5)]
    with pytest.raises(InputError) as exc:
        load_database(_write_db(tmp_path, rows))
    assert "1e+06 fps" in str(exc.value) and "PREDICT_FPS_RANGE" in str(exc.value)


# --- 2. implausible magnitudes are errors, not predictions -----------------------------------


def test_track_position_beyond_plausible_is_exit_3(tmp_path):
    track = _write_track(tmp_path, edit=lambda df: df.__setitem__("x", ["1e300"] + list(df["x"][1:])))
    res = _run(["predict", track, "--db", DB, "--out", tmp_path / "out"])
    assert res.exit_code == 3, res.output
    line = _one_error_line(res)
    assert "track.csv: line 2: x = 1e300 is implausible" in line and "MAX_POSITION_M" in line


@pytest.mark.parametrize("value", ["1e300", "2000", "-1500.5"])
def test_database_position_beyond_plausible_is_exit_3(tmp_path, value):
    # x = 1e300 used to predict x = 0 silently (exit 0)
    # issue 11: by default that trajectory is skipped and reported; --strict makes it exit 3
    path = _write_db(tmp_path, _set_cell(_db_lines(), 3, "z", value))
    res = _run(["predict", _write_track(tmp_path), "--db", path, "--out", tmp_path / "out", "--strict"])
    assert res.exit_code == 3, res.output
    line = _one_error_line(res)
    assert f"db.csv: trajectory 0, line 3: z = {value} is implausible" in line
    assert not (tmp_path / "out" / "predictions.csv").exists()
    res = _run(["predict", _write_track(tmp_path), "--db", path, "--out", tmp_path / "out2"])
    assert res.exit_code == 0, res.output
    rep = pd.read_csv(tmp_path / "out2" / "database_report.csv", dtype=str)
    assert len(rep) == 1 and rep.loc[0, "trajectory"] == "0" and rep.loc[0, "line"] == "3" and "implausible" in rep.loc[0, "action"]


def test_truth_position_beyond_plausible(tmp_path):
    df = _truth_df()
    df.loc[4, "y"] = 1e300
    p = tmp_path / "truth.csv"
    df.to_csv(p, index=False)
    with pytest.raises(InputError) as exc:
        load_truth(p)
    assert "line 6: y = 1e+300 is implausible" in str(exc.value)


def test_plausible_positions_still_load(tmp_path):
    obs = load_observation(_write_track(tmp_path, edit=lambda df: df.__setitem__("x", ["999.5"] + list(df["x"][1:]))))
    assert obs.positions[0, 0] == 999.5


# --- 3 and 4. every float option finite and in range: exit 2 naming the flag -----------------

PREDICT_BAD = [
    ("--t-move", "nan"), ("--t-move", "inf"), ("--t-move", "-1"), ("--t-move", "1e9"),
    ("--catch-radius", "nan"), ("--catch-radius", "inf"), ("--catch-radius", "0"), ("--catch-radius", "1e9"),
    ("--catch-centre", "1e9,0,0"), ("--catch-centre", "nan,0,0"),
    ("--out-of-range", "nan"), ("--out-of-range", "inf"), ("--out-of-range", "-1"),
    ("--fps", "nan"), ("--fps", "inf"), ("--fps", "0"), ("--fps", "-1"), ("--fps", "1e9"),
    ("--min-observed", "1000000000000"), ("--min-observed", "1"), ("--k", "0"),
]


@pytest.mark.parametrize("flag,value", PREDICT_BAD)
def test_predict_bad_float_option_exit_2(tmp_path, flag, value):
    res = _run(["predict", _write_track(tmp_path), "--db", DB, "--out", tmp_path / "out", flag, value])
    assert res.exit_code == 2, (flag, value, res.output)
    line = _one_error_line(res)
    assert flag in line and "reference_db" not in line, line
    assert not (tmp_path / "out").exists()


EVALUATE_BAD = [("--fps", "-1"), ("--fps", "0"), ("--fps", "nan"), ("--fps", "inf"), ("--fps", "1e6"),
                ("--catch-radius", "inf"), ("--catch-radius", "nan"), ("--catch-radius", "-1"), ("--catch-centre", "0,0,1e9")]


@pytest.mark.parametrize("flag,value", EVALUATE_BAD)
def test_evaluate_bad_float_option_exit_2(tmp_path, flag, value):
    # `evaluate --fps -1` used to be exit 3 blaming the database
    res = _run(["evaluate", "--db", DB, "--out", tmp_path / "ev", "--max-queries", "1", "--methods", "poly2", flag, value])
    assert res.exit_code == 2, (flag, value, res.output)
    line = _one_error_line(res)
    assert flag in line and "reference_db" not in line, line


@pytest.mark.parametrize("field,value", [("t_move", float("nan")), ("t_move", float("inf")), ("catch_radius", float("inf")),
                                         ("catch_centre", (0.0, float("nan"), 1.0)), ("out_of_range_pct", float("nan")),
                                         ("k", True), ("k", 2.5), ("min_observed", 10**9), ("z_floor", float("nan")),
                                         ("max_horizon_s", float("inf")), ("max_horizon_s", 0.0), ("t_move", None)])
def test_predict_params_reject_non_finite(field, value):
    with pytest.raises(ParameterError) as exc:
        PredictParams(**{field: value}).validate()
    assert exc.value.param == field


def test_run_evaluation_rejects_bad_fps(tmp_path):
    from throwcli.predict.evaluate import run_evaluation

    for fps in (-1.0, 0.0, float("nan")):
        with pytest.raises(ParameterError) as exc:
            run_evaluation(DB, [], [10], tmp_path / "ev", fps=fps)
        assert exc.value.param == "fps"


def test_flight_rate_outside_prediction_range_blames_the_flight(tmp_path):
    folder = tmp_path / "fl"
    shutil.copytree(FLIGHT, folder)
    toml = folder / "flight.toml"
    toml.write_text("\n".join("fps = 5000" if ln.startswith("fps") else ln for ln in toml.read_text().splitlines()) + "\n")
    res = _run(["predict", folder, "--db", DB, "--out", tmp_path / "out"])
    assert res.exit_code == 3, res.output
    assert "flight.toml: key fps: fps = 5000" in _one_error_line(res)


# --- 5. predict FLIGHT reports detect's input problems and exits 3 after writing --------------


def test_predict_flight_surfaces_detect_input_problems(tmp_path):
    folder = tmp_path / "fl"
    shutil.copytree(FLIGHT, folder)
    (folder / "left" / "000005.bmp").write_bytes(b"")  # detect reports it; predict used to be silent
    out = tmp_path / "out"
    res = _run(["predict", folder, "--db", DB, "--out", out])
    assert res.exit_code == 3, res.output
    err = _err(res)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert lines and all("000005.bmp" in ln for ln in lines), err
    # as detect: every output is written before the exit
    for name in ("predictions.csv", "matches.csv", "intercept.csv"):
        assert (out / name).stat().st_size > 0


# --- 6. readers: bad files are exit 3 and one line, never exit 1 ------------------------------

TRACK_BAD = [
    ("empty", b"", "empty file"),
    ("header only", b"t,x,y,z\n", "no data rows"),
    ("duplicate column", b"t,x,y,z,x\n0,1,1,1,2\n0.01,1,1,1,2\n", "line 1: duplicate column 'x'"),
    ("duplicate column by case", b"t,x,y,z,X\n0,1,1,1,2\n0.01,1,1,1,2\n", "line 1: duplicate column 'X'"),
    ("not UTF-8", b"t,x,y,z\n0,1,1,1\n0.01,\xff\xfe,1,1\n", "not a readable CSV"),
    ("frame beyond int64", b"frame,x,y,z\n0,1,1,1\n99999999999999999999999,1,1,1\n", "line 3: frame is out of range"),
    ("frame int64 max", b"frame,x,y,z\n0,1,1,1\n9223372036854775807,1,1,1\n", "line 3: frame is out of range"),
    ("frame int64 min", b"frame,x,y,z\n-9223372036854775808,1,1,1\n0,1,1,1\n", "line 2: frame is out of range"),
    ("t beyond the grid", b"t,x,y,z\n0,1,1,1\n0.01,1,1,1\n0.02,1,1,1\n1e300,,,\n", "line 5: t is out of range"),
    ("boolean", b"t,x,y,z\n0,1,1,1\n0.01,true,1,1\n", "line 3: x is not a finite number: 'true'"),
    ("all-NaN rows", b"frame,x,y,z\n0,,,\n1,,,\n", "no row with a position"),
    ("NaN text", b"t,x,y,z\n0,nan,nan,nan\n", "line 2: x is not a finite number: 'nan'"),
    ("truncated last row", b"t,x,y,z\n0,1,1,1\n0.01,1,1,1\n0.02,1", "line 4: 2 cells; the header has 4"),
    ("extra cell", b"t,x,y,z\n0,1,1,1,7\n0.01,1,1,1\n", "line 2: 5 cells; the header has 4"),
    ("status empty", b"frame,status,x,y,z\n0,ok,1,1,1\n1,,1,1,1\n", "line 3: status is empty"),
    ("status not a word", b"frame,status,x,y,z\n0,ok,1,1,1\n1,1e9,1,1,1\n", "line 3: status is not a status word: '1e9'"),
]


@pytest.mark.parametrize("case,data,problem", TRACK_BAD, ids=[c[0] for c in TRACK_BAD])
def test_bad_track_file_exit_3(tmp_path, case, data, problem):
    p = tmp_path / "track.csv"
    p.write_bytes(data)
    res = _run(["predict", p, "--db", DB, "--out", tmp_path / "out"])
    assert res.exit_code == 3, (case, res.output)
    line = _one_error_line(res)
    assert str(p) in line and problem in line, line


def test_track_with_one_sample_exit_3(tmp_path):
    p = tmp_path / "track.csv"
    p.write_text("t,x,y,z\n0,1,1,1\n")
    res = _run(["predict", p, "--db", DB, "--out", tmp_path / "out", "--min-observed", "2"])
    assert res.exit_code == 3 and "only 1 frames" in _one_error_line(res)


def test_track_bom_and_quoted_cells_read_as_plain(tmp_path):
    plain = _write_track(tmp_path, name="plain.csv")
    text = plain.read_text()
    bom = tmp_path / "bom.csv"
    bom.write_text(text, encoding="utf-8-sig")
    quoted = tmp_path / "quoted.csv"
    quoted.write_text("\n".join(",".join(f'"{c}"' for c in ln.split(",")) for ln in text.splitlines()) + "\n")
    ref = load_observation(plain)
    for p in (bom, quoted):
        o = load_observation(p)
        assert np.array_equal(o.positions, ref.positions) and np.array_equal(o.t, ref.t)


DB_HEADER = b"trajectory,index,x,y,z\n"
DB_BAD = [
    ("empty", b"", "empty file"),
    ("header only", DB_HEADER, "no data rows"),
    ("duplicate column", b"trajectory,index,x,y,z,x\n1,0,0,0,0,1\n1,1,0,0,0,1\n", "line 1: duplicate column 'x'"),
    ("duplicate t", b"trajectory,index,t,x,y,z,T\n1,0,0,0,0,0,0\n1,1,0.01,0,0,0,0\n", "line 1: duplicate column 'T'"),
    ("not UTF-8", DB_HEADER + b"1,0,0,0,0\n1,1,\xff,0,0\n", "not a readable CSV"),
    ("index beyond int64", DB_HEADER + b"1,0,0,0,0\n1,99999999999999999999999,0,0,0\n", "trajectory 1, line 3: index is out of range"),
    ("index int64 max", DB_HEADER + b"1,0,0,0,0\n1,9223372036854775807,0,0,0\n", "trajectory 1, line 3: index is out of range"),
    ("boolean", DB_HEADER + b"1,0,0,0,0\n1,1,true,0,0\n", "trajectory 1, line 3: x is not a number: 'true'"),
    ("one sample", DB_HEADER + b"1,0,0,0,0\n", "at least two positions"),
    ("all-NaN row", DB_HEADER + b"1,0,0,0,0\n1,1,nan,nan,nan\n", "trajectory 1, line 3: x is not finite"),
    ("truncated last row", DB_HEADER + b"1,0,0,0,0\n1,1,0,0,0\n1,2,0.5", "line 4: 3 cells; the header has 5"),
]


@pytest.mark.parametrize("case,data,problem", DB_BAD, ids=[c[0] for c in DB_BAD])
def test_bad_database_file_exit_3(tmp_path, case, data, problem):
    p = tmp_path / "db.csv"
    p.write_bytes(data)
    res = _run(["predict", _write_track(tmp_path), "--db", p, "--out", tmp_path / "out"])
    assert res.exit_code == 3, (case, res.output)
    line = _one_error_line(res)
    assert str(p) in line and problem in line, line


def test_database_bom_and_quoted_cells_read_as_plain(tmp_path):
    text = DB.read_text()
    bom = tmp_path / "bom.csv"
    bom.write_text(text, encoding="utf-8-sig")
    quoted = tmp_path / "quoted.csv"
    quoted.write_text("\n".join(",".join(f'"{c}"' for c in ln.split(",")) for ln in text.splitlines()[:400]) + "\n")
    ref = load_database(DB, fps=110.0)
    assert np.array_equal(load_database(bom, fps=110.0).positions, ref.positions, equal_nan=True)
    q = load_database(quoted, fps=110.0)
    assert q.ids == ref.ids[: len(q.ids)] and np.array_equal(q.trajectory(0), ref.trajectory(0))


@pytest.mark.parametrize("data,problem", [
    (b"frame,x,y,z\n0,1,1,1\n1e30,1,1,1\n", "line 3: '1e30' in column 'frame' is too large an integer"),
    (b"frame,x,y,z\n0,1,1,1\n1e9,1,1,1\n", "line 3: frame is not a frame number"),
    (b"frame,x,y,z\n-1,1,1,1\n0,1,1,1\n", "line 2: frame is not a frame number"),
    (b"frame,x,y,z,x\n0,1,1,1,1\n", "line 1: duplicate column 'x'"),
    (b"frame,x,y,z\n", "no data rows"),
    (b"frame,x,y,z\n0,1,1,1\n1,1", "line 3: empty cell in column 'y'"),  # truncated
])
def test_bad_truth_file(tmp_path, data, problem):
    p = tmp_path / "truth.csv"
    p.write_bytes(data)
    with pytest.raises(InputError) as exc:
        load_truth(p)
    assert problem in str(exc.value)


def test_predict_truth_with_header_only_exit_3(tmp_path):
    # was exit 1 (IndexError) after the predictions had been written
    p = tmp_path / "truth.csv"
    p.write_text("frame,x,y,z\n")
    res = _run(["predict", _write_track(tmp_path), "--db", DB, "--out", tmp_path / "out", "--truth", p])
    assert res.exit_code == 3, res.output
    assert f"{p}: no data rows" in _one_error_line(res)
    assert not (tmp_path / "out" / "predictions.csv").exists()  # judged before the work


def test_inferred_rate_is_the_same_with_or_without_frame(tmp_path):
    # t written to ten digits reads back as 110.00000000x fps; frame,t and t alone must agree
    # (dropping the frame column of a valid track is no damage)
    both = load_observation(_write_track(tmp_path, ("frame", "t", "x", "y", "z"), "both.csv"))
    t_only = load_observation(_write_track(tmp_path, ("t", "x", "y", "z"), "t.csv"))
    assert both.fps == t_only.fps == 110.0
    assert np.array_equal(both.t, t_only.t) and np.array_equal(both.positions, t_only.positions)


def test_detection_table_rows_are_named_by_frame(tmp_path):
    # predict FLIGHT has no tracks.csv to point at: a bad row is named by its frame
    from throwcli.io.tracks import observation_from_frame

    df = pd.DataFrame({"frame": [10, 11, 12], "t": [0.0, 0.01, 0.02], "status": ["ok"] * 3,
                       "x": [1.0, 1e300, 1.0], "y": [0.0] * 3, "z": [1.0] * 3})
    with pytest.raises(InputError) as exc:
        observation_from_frame(df, tmp_path, 100.0, by_frame=True)
    assert str(exc.value).startswith(f"{tmp_path}: frame 11: x = 1e+300 is implausible")
    with pytest.raises(InputError) as exc:
        observation_from_frame(df, "t.csv", 100.0)
    assert str(exc.value).startswith("t.csv: line 3: x = 1e+300")


def test_position_dropped_for_its_status_is_a_warning(tmp_path):
    # rows with status ok and a position are used (the contract); a damaged status word
    # ('nan') on a row with a position must not drop it unnoticed
    text = "frame,status,x,y,z\n" + "".join(f"{i},{'nan' if i == 3 else 'ok'},{2.5 - 0.04 * i},0,{1 + 0.03 * i}\n" for i in range(12))
    p = tmp_path / "track.csv"
    p.write_text(text)
    obs = load_observation(p)
    assert np.isnan(obs.positions[3]).all()
    assert obs.warnings == [f"{p}: 1 row(s) with a position ignored for a status other than ok (first: line 5, status 'nan')"]
    res = _run(["predict", p, "--db", DB, "--out", tmp_path / "out"])
    assert res.exit_code == 0, res.output
    assert f"warning: {p}: 1 row(s) with a position ignored" in _err(res)


def test_catch_zone_choice_options_then_flight_then_default(tmp_path):
    """One rule for predict and batch (predict/inputs.py): an option wins, else the flight's
    catch zone, else the default; a bad zone the flight gave is the flight.toml's exit 3
    naming the key; a bad option stays a ParameterError (the CLI's exit 2)."""
    from types import SimpleNamespace

    from throwcli.predict.inputs import predict_params

    toml = tmp_path / "flight.toml"
    flight = SimpleNamespace(catch_centre=(1.0, 2.0, 0.5), catch_radius=0.3)
    none = SimpleNamespace(catch_centre=None, catch_radius=None)
    p = predict_params({"k": 4}, flight, toml)
    assert (p.k, p.catch_centre, p.catch_radius) == (4, (1.0, 2.0, 0.5), 0.3)
    p = predict_params({"catch_centre": (0.0, 0.0, 1.0), "catch_radius": None}, flight, toml)
    assert (p.catch_centre, p.catch_radius) == ((0.0, 0.0, 1.0), 0.3)
    p = predict_params({"catch_radius": 0.1}, none, toml)
    assert (tuple(p.catch_centre), p.catch_radius) == (tuple(config.CATCH_ZONE_CENTRE), 0.1)
    p = predict_params({}, None, None)
    assert (tuple(p.catch_centre), p.catch_radius) == (tuple(config.CATCH_ZONE_CENTRE), config.CATCH_ZONE_RADIUS)
    with pytest.raises(InputError) as e:
        predict_params({}, SimpleNamespace(catch_centre=None, catch_radius=-1.0), toml)
    assert e.value.path == toml and "catch_zone.radius" in str(e.value)
    with pytest.raises(InputError) as e:
        predict_params({"catch_radius": 0.2}, SimpleNamespace(catch_centre=(1e9, 0.0, 0.0), catch_radius=None), toml)
    assert "catch_zone.centre" in str(e.value)
    # the option's own bad value is the option's
    with pytest.raises(ParameterError) as e:
        predict_params({"catch_radius": -1.0}, flight, toml)
    assert e.value.param == "catch_radius"
    with pytest.raises(ParameterError) as e:
        predict_params({"k": 0}, flight, toml)
    assert e.value.param == "k"
