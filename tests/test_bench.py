"""throwcli bench: well-formed CSVs and plots on a tiny flight, the summaries, the sweeps' inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.bench import harness as B
from throwcli.bench import sweeps as S
from throwcli.cli.app import app

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def write_dummy_db(path: Path, n: int = 12, fps: float = 110.0) -> Path:
    pos, L = S.dummy_trajectories(n, 92, fps, seed=3)
    rows = [(i, j, *pos[i, j], j / fps) for i in range(n) for j in range(L[i])]
    pd.DataFrame(rows, columns=["trajectory", "index", "x", "y", "z", "t"]).to_csv(path, index=False)
    return path


def run_bench(flight: Path, out: Path, *extra: str):
    out.parent.mkdir(parents=True, exist_ok=True)
    db = write_dummy_db(out.parent / "db.csv")
    args = ["bench", str(flight), "--repeat", "2", "--db", str(db), "--min-observed", "2", "--out", str(out), *extra]
    return CliRunner().invoke(app, args, catch_exceptions=False)


def assert_valid_png(p: Path):
    import matplotlib.image as mpimg

    assert p.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(p)
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50


@pytest.fixture(scope="module")
def bench_out(tmp_path_factory):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import write_tiny_flight

    root = tmp_path_factory.mktemp("bench")
    flight = write_tiny_flight(root / "tiny")
    out = root / "out"
    res = run_bench(flight, out, "--substeps")
    assert res.exit_code == 0, res.output
    return out, res.output


def test_timings_csv_well_formed(bench_out):
    out, _ = bench_out
    t = pd.read_csv(out / "timings.csv")
    assert list(t.columns) == ["flight", "frame", "repeat", "stage", "backend", "ms"]
    assert np.all(np.isfinite(t.ms)) and (t.ms >= 0).all()
    # the minimal reference (the ratios' divisor), the blob one (the tiny flight has backgrounds)
    # and the --backend opencv detector as a labelled variant
    assert set(t.backend) == {"cpu", "opencv", "opencv-blob", "opencv-full"}
    assert set(t.repeat) == {0, 1}
    cpu = t[t.backend == "cpu"]
    want = set(B.PIPELINE_STAGES) | set(B.COMPONENT_STAGES) | set(B.SUBSTEPS)
    assert set(cpu.stage) == want
    assert set(t[t.backend == "opencv"].stage) == set(B.OPENCV_STAGES)
    # no edge map in the minimal references: nothing computed that is not used
    assert set(t[t.backend == "opencv-blob"].stage) == {"circles", "triangulate", "detect"}
    assert set(t[t.backend == "opencv-full"].stage) == set(B.OPENCV_FULL_STAGES)
    # one value per frame and repeat for each per-frame stage (the tiny flight detects every frame)
    for stage in ("prepare", "edges", "circles", "triangulate", "detect", "total", "background", "canny", "gaussian", "hysteresis"):
        g = cpu[cpu.stage == stage]
        assert len(g) == 4 * 2 and not g.duplicated(["frame", "repeat"]).any(), stage
    # prediction from the second observed frame on
    assert sorted(cpu[cpu.stage == "predict"].frame.unique()) == [1, 2, 3]
    # total = detect + predict, frame by frame
    piv = cpu.pivot_table(index=["frame", "repeat"], columns="stage", values="ms")
    np.testing.assert_allclose(piv["total"], piv["detect"] + piv["predict"].fillna(0.0), rtol=1e-6)
    # the pipeline's stages fit inside the detect call
    inner = piv[["prepare", "edges", "circles", "triangulate"]].sum(axis=1)
    assert (inner <= piv["detect"] * 1.0001).all()


def test_summary_ratios_realtime_files(bench_out):
    out, output = bench_out
    s = pd.read_csv(out / "summary.csv")
    assert list(s.columns) == B.SUMMARY_COLUMNS
    assert ((s["min"] <= s["median"]) & (s["median"] <= s["max"]) & (s["min"] <= s["mean"]) & (s["mean"] <= s["max"])).all()
    r = pd.read_csv(out / "ratios.csv")
    # the minimal reference has no edges stage (HoughCircles runs its own Canny)
    assert {"circles", "triangulate", "detect", "canny"} <= set(r.stage) and "edges" not in set(r.stage)
    assert (r.median_ratio > 0).all()
    rt = pd.read_csv(out / "realtime.csv")
    assert list(rt.fps) == [110.0, 130.0] and (rt.frames == 8).all()
    rates = pd.read_csv(out / "rates.csv")
    assert {"fps_mean", "fps_no_miss"} <= set(rates.metric)
    f = pd.read_csv(out / "frames.csv")
    assert (f.status == "ok").all()
    assert "throwcli / OpenCV" in output and "real-time replay" in output
    import json

    meta = json.loads((out / "machine.json").read_text())
    for k in ("cpu", "cores", "python", "numpy", "numba", "opencv", "opencv_threads"):
        assert k in meta["machine"]


def test_plots_are_valid_pngs(bench_out):
    out, _ = bench_out
    for name in ("frames_total.png", "frames_background.png", "frames_canny.png", "frames_circles.png", "stages_by_backend.png"):
        assert_valid_png(out / name)


def test_summarise_and_ratios_known_numbers():
    rows = []
    for rep in range(2):
        for fr, v in enumerate([1.0, 2.0, 3.0, 4.0]):
            rows.append(("f", fr, rep, "edges", "cpu", v))
            rows.append(("f", fr, rep, "edges", "opencv", 2 * v))
    t = pd.DataFrame(rows, columns=B.TIMING_COLUMNS)
    s = B.summarise(t)
    c = s[s.backend == "cpu"].iloc[0]
    assert (c["n"], c["min"], c["mean"], c["median"], c["max"]) == (8, 1.0, 2.5, 2.5, 4.0)
    assert c["p99"] == pytest.approx(np.percentile([1, 2, 3, 4] * 2, 99))
    r = B.ratios(s)
    assert r.iloc[0].median_ratio == pytest.approx(0.5) and r.iloc[0].max_ratio == pytest.approx(0.5)
    pf = B.per_frame(t, "edges")
    assert len(pf) == 8 and (pf["min"] == pf["max"]).all()
    seqs = B.latency_sequences(t, "cpu", "edges")
    assert len(seqs) == 2 and list(seqs[0]) == [1.0, 2.0, 3.0, 4.0]


def test_dummy_trajectories_are_the_projects_throws():
    from throwcli import config
    from throwcli.simulate.physics import sample_launch, simulate_trajectory

    pos, L = S.dummy_trajectories(5, 92, 110.0, seed=1)
    assert pos.shape == (5, 92, 3) and (L == 92).all() and np.isfinite(pos).all()
    # throw i is the simulator's throw model: launch i of the seed's generator, integrated
    rng = np.random.default_rng(1)
    for i in range(5):
        launch = sample_launch(rng)
        np.testing.assert_array_equal(pos[i], simulate_trajectory(launch.p0, launch.v0, launch.spin, 110.0, 92))
    # ballistic with drag: gravity dominates, the flight towards the robot (-x) slows down
    acc = np.diff(pos, 2, axis=1) * 110.0**2
    assert (np.abs(acc[..., 2] + config.GRAVITY_M_S2) < 1.5).all()
    assert (acc[..., 0] > 0).all()
    assert (pos[:, -1, 0] < pos[:, 0, 0]).all()
    # deterministic per seed, a larger n extends a smaller one, other seeds differ
    np.testing.assert_array_equal(S.dummy_trajectories(3, 92, 110.0, seed=1)[0], pos[:3])
    assert not np.array_equal(S.dummy_trajectories(5, 92, 110.0, seed=2)[0], pos)
    pos2, L2 = S.dummy_trajectories(3, 92, 110.0, seed=1, lengths=[55, 70, 95])
    assert pos2.shape == (3, 95, 3) and list(L2) == [55, 70, 95]
    assert np.isnan(pos2[0, 55:]).all() and np.isfinite(pos2[0, :55]).all()
    np.testing.assert_array_equal(pos2[0, :55], pos[0, :55])


def test_hysteresis_worst_case_map_fills_the_image():
    from throwcli.stages.canny import hysteresis

    m = S.hysteresis_worst_map(40, 30)
    assert m[0, 0] == 2 and (m.ravel()[1:] == 1).all()
    assert (hysteresis(m) == 255).all()


def test_sweep_db_size_small():
    so = S.SweepOptions(repeat=1, stride=40, db_sizes=(1, 5))
    df = S.sweep_db_size(so)
    assert list(df.columns) == S.SWEEP_COLUMNS
    assert set(df.x) == {1.0, 5.0} and set(df.variant) == {"positions", "deltas"}
    assert sorted(df.frame.unique()) == [5, 45, 85]
    assert np.isfinite(df.ms).all() and (df.ms >= 0).all()
    s = S.sweep_summary(df)
    assert len(s) == 4 and (s["n"] == 3).all()


def test_usage_errors_exit_2(tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import write_tiny_flight

    from throwcli.backends import cuda_available

    flight = write_tiny_flight(tmp_path / "tiny", n_frames=2)
    r = CliRunner()
    for args in (["--repeat", "0"], ["--sweep", "bogus"], ["--fps", "-3"], ["--fps", "abc"], ["--backend", "tpu"], ["--backend", "opencv"],
                 ["--min-observed", "1"], ["--sweep-stride", "0"], ["--deadline-ms", "0"], ["--replays", "0"]):
        res = r.invoke(app, ["bench", str(flight), "--out", str(tmp_path / "o"), *args])
        assert res.exit_code == 2, (args, res.output)
    if not cuda_available():
        res = r.invoke(app, ["bench", str(flight), "--backend", "cuda", "--out", str(tmp_path / "o")])
        assert res.exit_code == 2 and "cuda" in res.output.lower()
    res = r.invoke(app, ["bench", str(tmp_path / "missing")])
    assert res.exit_code == 3


def test_bench_request_errors_name_the_parameter():
    from throwcli.bench.run import BenchRequest
    from throwcli.errors import ParameterError

    from throwcli.bench.harness import BenchOptions

    cases = ((dict(timing=BenchOptions(repeat=0)), "repeat"), (dict(timing=BenchOptions(warmup=-1)), "warmup"), (dict(sweep_repeat=0), "sweep_repeat"),
             (dict(knn_large_n=0), "knn_large_n"), (dict(cli_wall=-1), "cli_wall"), (dict(fps=(110.0, -1.0)), "fps"),
             (dict(deadline_ms=0.0), "deadline_ms"), (dict(sweeps=("bogus",)), "sweep"), (dict(workers=0), "workers"),
             (dict(timing=BenchOptions(backends=())), "backend"), (dict(timing=BenchOptions(backends=("tpu",))), "backend"))
    for kw, param in cases:
        with pytest.raises(ParameterError) as e:
            BenchRequest(flights=["unused"], **kw).validate()
        assert e.value.param == param, kw


def _dlt_world(calib, uvl, uvr):
    """Reference: undistort with OpenCV, then the linear DLT from the equations in numpy."""
    import cv2

    rows = []
    for cam, P, uv in ((calib.left, calib.P_left, uvl), (calib.right, calib.P_right, uvr)):
        x, y = cv2.undistortPoints(np.array([[uv]], np.float64), cam.K, cam.D).reshape(2)
        rows += [x * P[2] - P[0], y * P[2] - P[1]]
    X = np.linalg.svd(np.array(rows))[2][-1]
    X = X[:3] / X[3]
    return (calib.T_world_left @ np.append(X, 1.0))[:3] if calib.T_world_left is not None else X


@pytest.mark.parametrize("ref", ["opencv", "opencv-blob"])
def test_minimal_references_locate_the_ball(ref):
    """The minimal references find the bundled plain flight's ball within a few mm of the truth
    and triangulate their own pixels as the DLT of the undistorted pair does."""
    from throwcli.bench.reference import MinimalReference

    flight = Path(__file__).resolve().parents[1] / "flights" / "sample_plain"
    ff = B.load_frames(flight)
    truth = pd.read_csv(flight / "truth.csv").set_index("frame")
    r = MinimalReference(ff.flight, ff.images, ff.frames, ref)
    errs, stages = [], set()
    for k in range(0, len(ff.frames), 5):
        res = r.frame(k, lambda st, ms: stages.add(st))
        assert res.ok, (ref, ff.frames[k], res.status)
        t = truth.loc[ff.frames[k]]
        errs.append(np.linalg.norm(res.X_world - t[["x", "y", "z"]].to_numpy(float)))
        np.testing.assert_allclose(res.X_world, _dlt_world(ff.flight.calibration, *res.uv), atol=1e-6)
        # the centre is the drawn ball's, within its pixel
        assert abs(res.uv[0][0] - t.left_u) < 2.0 and abs(res.uv[0][1] - t.left_v) < 2.0
    assert np.median(errs) < 0.01
    assert stages == {"circles", "triangulate", "detect"}


def test_reference_radius_window_is_throwclis():
    from throwcli import config
    from throwcli.bench.reference import radius_window

    lo, hi = config.RADIUS_INITIAL
    assert radius_window(None) == (int(np.floor(lo)), int(np.ceil(hi)))
    assert radius_window((10.2, 69.5)) == (10, 70)


def test_bench_load_script(tmp_path):
    """scripts/bench_load.py: one row per (stage, threads, busy), ratios to its own idle row,
    and no busy process left behind."""
    import importlib.util
    import os
    import sys

    import numba

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import write_tiny_flight

    spec = importlib.util.spec_from_file_location("bench_load", Path(__file__).resolve().parents[1] / "scripts" / "bench_load.py")
    bl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bl)
    procs = bl.start_busy(1)
    assert all(p.poll() is None for p in procs)
    bl.stop_busy(procs)
    assert all(p.poll() is not None for p in procs)
    flight = write_tiny_flight(tmp_path / "tiny")
    db = write_dummy_db(tmp_path / "db.csv")
    saved_env = {k: os.environ.get(k) for k in ("THROWCLI_THREADS", "NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")}
    saved = numba.get_num_threads()
    try:
        assert bl.main([str(flight), "--busy", "0", "1", "--threads", "1", "--repeat", "1", "--rounds", "1", "--db", str(db),
                        "--out", str(tmp_path / "load.csv")]) == 0
    finally:
        numba.set_num_threads(saved)
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    t = pd.read_csv(tmp_path / "load.csv")
    assert set(t.what) == {"cpu total", "cpu detect", "opencv detect"} and set(t.busy) == {0, 1}
    assert (t[t.busy == 0].ratio_to_idle == 1.0).all() and np.isfinite(t.ratio_to_idle).all()


def test_unknown_reference_is_a_parameter_error():
    from throwcli.errors import ParameterError

    with pytest.raises(ParameterError) as e:
        B.BenchOptions(references=("opencv", "halcon")).validate()
    assert e.value.param == "references"


@pytest.mark.parametrize("decode", [False, True])
def test_lockstep_throughput_counts_every_pass(tmp_path, decode):
    """The throughput mode's figure: passes x frames detected, from memory or from disk."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import write_tiny_flight

    from throwcli.bench.throughput import lockstep_throughput
    from throwcli.config import DetectParams
    from throwcli.errors import ParameterError

    ff = B.load_frames(write_tiny_flight(tmp_path / "tiny"))
    tp = lockstep_throughput([ff, ff], DetectParams(threshold_mode="default", backend="cpu"), 3, decode=decode)
    assert (tp.flights, tp.replays, tp.frames) == (2, 3, 2 * 3 * len(ff.frames))
    assert tp.wall_s > 0 and tp.fps > 0
    with pytest.raises(ParameterError):
        lockstep_throughput([ff], DetectParams(), 0)
