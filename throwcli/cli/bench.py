"""``throwcli bench`` (timings, sweeps, real-time replay) and ``throwcli report`` (results page)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from throwcli import config
from throwcli.cli.base import choice, console, err_console, guarded, progress_enabled
from throwcli.errors import UsageError
from throwcli.io.atomic import write_csv

DETECTORS = ("ransac", "hough")
STRATEGIES = ("straightforward", "edge-queue", "inverse")
DRAWS = ("pythagoras", "trig")
DEFAULT_DB = Path("reference_db/reference_db.csv")


def _note(msg: str) -> None:
    err_console.print(msg, soft_wrap=True, markup=False, highlight=False)


class _Bar:
    """A rich progress bar on a terminal, nothing otherwise."""

    def __init__(self, label: str):
        self.label = label
        self.bar = None

    def __enter__(self):
        if progress_enabled():
            self.bar = Progress(TextColumn(self.label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=err_console, transient=True)
            self.bar.__enter__()
            self.task = self.bar.add_task(self.label, total=None)
        return self

    def __call__(self, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=done, total=total)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)


def _parse_sweeps(sweep: list[str] | None, sweeps: str | None) -> list[str]:
    from throwcli.bench.harness import SWEEPS

    names: list[str] = []
    for item in list(sweep or []) + ([sweeps] if sweeps else []):
        for part in item.split(","):
            part = part.strip().lower().replace("-", "_")
            if not part:
                continue
            if part == "all":
                names.extend(SWEEPS)
            elif part in SWEEPS:
                names.append(part)
            else:
                raise UsageError(f"--sweep must be one of {', '.join(SWEEPS)} or all; got '{part}'")
    return list(dict.fromkeys(names))


@guarded
def bench_cmd(
    flights: list[Path] = typer.Argument(..., help="One or more flight folders."),
    out: Path = typer.Option(None, "--out", help="Output folder (default: results/bench/<flight name>/)."),
    repeat: int = typer.Option(100, "--repeat", help="Passes over each flight (the thesis used 1000)."),
    warmup: int = typer.Option(1, "--warmup", help="Unrecorded passes before timing (JIT compilation, caches)."),
    backend: str = typer.Option("cpu", "--backend", help="Backends to time, comma-separated: cpu | cuda | auto."),
    opencv: bool = typer.Option(True, "--opencv/--no-opencv", help="Time the OpenCV reference stages in the same run."),
    substeps: bool = typer.Option(False, "--substeps", help="Also time Canny's gaussian / sobel / nms / hysteresis separately."),
    components: bool = typer.Option(True, "--components/--no-components", help="Time background, Canny and k-NN alone beside the pipeline."),
    db: Path = typer.Option(None, "--db", help=f"Reference database for the prediction stage [default: {DEFAULT_DB} when present]."),
    predict: bool = typer.Option(True, "--predict/--no-predict", help="Time the prediction against the database."),
    min_observed: int = typer.Option(None, "--min-observed", help="First observed count that is predicted (default: the predict command's)."),
    detector: str = typer.Option("ransac", help="Circle detector: ransac | hough."),
    hough_strategy: str = typer.Option(config.HOUGH_STRATEGY, help="Hough voting: straightforward | edge-queue | inverse."),
    circle_draw: str = typer.Option(config.CIRCLE_DRAW, help="Circle drawing: pythagoras | trig."),
    background: bool = typer.Option(True, "--background/--no-background", help="Subtract the background images."),
    trials: int = typer.Option(config.RANSAC_TRIALS, min=1, help="RANSAC trials per image."),
    fps: str = typer.Option("110,130", "--fps", help="Frame rates to replay the latencies at, comma-separated."),
    deadline_ms: float = typer.Option(None, "--deadline-ms", help="Deadline after a frame's arrival (default: one frame period)."),
    throughput: bool = typer.Option(False, "--throughput", help="Also measure frames per second with all cores (one process per core)."),
    workers: int = typer.Option(None, "--workers", help="Throughput worker processes (default: all cores)."),
    replays: int = typer.Option(None, "--replays", help="Throughput passes over the flights (default: 2 per worker)."),
    sweep: list[str] = typer.Option(None, "--sweep", help="Run a sweep: db_size | out_of_range | worst_case | variants | knn_large (repeatable)."),
    sweeps: str = typer.Option(None, "--sweeps", help="'all' or a comma-separated list of sweeps."),
    sweep_repeat: int = typer.Option(5, "--sweep-repeat", help="Repeats per point of a sweep."),
    sweep_stride: int = typer.Option(1, "--sweep-stride", help="Sweeps use every N-th frame / observed count."),
    knn_large_n: int = typer.Option(100_000, "--knn-large-n", help="Trajectories of the large k-NN sweep."),
    cli_wall: int = typer.Option(0, "--cli-wall", help="Also time N runs of `throwcli detect` on the first flight (wall clock, after one more untimed run)."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write PNG plots."),
) -> None:
    """Time every stage of every frame of FLIGHTS (latency mode: one frame at a time), side by
    side with OpenCV; write timings.csv, summary.csv, ratios.csv, realtime.csv, rates.csv, plots."""
    from dataclasses import replace

    import numpy as np

    from throwcli.bench import harness as B
    from throwcli.bench import realtime as RT
    from throwcli.config import DetectParams
    from throwcli.io.database import load_database
    from throwcli.predict.predictor import PredictParams

    if repeat < 1:
        raise UsageError(f"--repeat must be at least 1; got {repeat}")
    if warmup < 0:
        raise UsageError(f"--warmup must be >= 0; got {warmup}")
    if sweep_repeat < 1 or sweep_stride < 1:
        raise UsageError("--sweep-repeat and --sweep-stride must be at least 1")
    if cli_wall < 0:
        raise UsageError(f"--cli-wall must be >= 0; got {cli_wall}")
    if knn_large_n < 1:
        raise UsageError(f"--knn-large-n must be at least 1; got {knn_large_n}")
    try:
        fps_list = RT.parse_fps(fps)
    except ValueError as exc:
        raise UsageError(f"--fps: {exc}") from None
    if deadline_ms is not None and not deadline_ms > 0:
        raise UsageError(f"--deadline-ms must be positive; got {deadline_ms}")
    sweep_names = _parse_sweeps(sweep, sweeps)
    backends = tuple(b.strip() for b in backend.split(",") if b.strip())
    if not backends:
        raise UsageError("--backend needs at least one backend")
    for b in backends:
        choice(b, ("cpu", "cuda", "auto"), "--backend")
    params = DetectParams(
        detector=choice(detector, DETECTORS, "--detector"),
        hough_strategy=choice(hough_strategy, STRATEGIES, "--hough-strategy"),
        circle_draw=choice(circle_draw, DRAWS, "--circle-draw"),
        background=background, threshold_mode="default", trials=trials, backend="cpu",
    )
    pparams = PredictParams()
    if min_observed is not None:
        if min_observed < 2:
            raise UsageError(f"--min-observed must be at least 2; got {min_observed}")
        pparams = replace(pparams, min_observed=min_observed)
    pparams.validate()
    from throwcli.backends import resolve_backend

    for b in backends:
        resolve_backend(b)  # exit 2 now for an unavailable backend, before loading anything

    ffs = []
    for f in flights:
        ff = B.load_frames(f)
        for w in ff.flight.warnings:
            _note(f"warning: {w}")
        for fr, st in sorted(ff.skipped.items()):
            _note(f"warning: {ff.flight.path}: frame {fr} not timed ({st})")
        ffs.append(ff)
    flight_fps = sorted({ff.flight.fps for ff in ffs})
    db_path = db if db is not None else (DEFAULT_DB if DEFAULT_DB.is_file() else None)
    dbs = {}
    if predict and db_path is not None:
        for r in flight_fps:
            dbs[r] = load_database(db_path, fps=r)
    elif predict:
        _note(f"warning: no reference database ({DEFAULT_DB} not found, no --db): the prediction stage is not timed")
    if len(flight_fps) > 1 and dbs:
        _note("warning: flights with different frame rates: the first rate's database is used for all")
    database = dbs.get(flight_fps[0])
    out_dir = out if out is not None else Path("results") / "bench" / (ffs[0].flight.name if len(ffs) == 1 else "flights")

    opts = B.BenchOptions(repeat=repeat, warmup=warmup, backends=backends, opencv=opencv, components=components,
                          substeps=substeps, params=params, predict=pparams)
    with _Bar("bench") as bar:
        result = B.bench_flights(ffs, opts, db=database, progress=bar)
    timings = result.timings
    summary = B.summarise(timings)
    ratio = B.ratios(summary) if "opencv" in result.backends else B.ratios(summary.iloc[0:0])
    written = [write_csv(timings, out_dir / "timings.csv"), write_csv(summary, out_dir / "summary.csv"),
               write_csv(ratio, out_dir / "ratios.csv"), write_csv(result.statuses, out_dir / "frames.csv")]
    primary = result.backends[0]
    seqs = B.latency_sequences(timings, primary, "total")
    replays_df = RT.replay_many(seqs, fps_list, deadline_ms)
    rates = RT.rates(seqs)
    written += [write_csv(replays_df, out_dir / "realtime.csv"), write_csv(RT.rates_frame(rates), out_dir / "rates.csv")]

    meta = {
        "machine": B.machine_info(),
        "flights": [str(ff.flight.path) for ff in ffs],
        "frames": {ff.flight.name: len(ff.frames) for ff in ffs},
        "repeat": repeat, "warmup": warmup, "backends": result.backends, "primary": primary,
        "detector": params.detector, "trials": params.trials, "background": params.background,
        "database": None if database is None else {"path": str(db_path), "trajectories": database.n_trajectories},
        "predict": {"k": pparams.k, "mode": pparams.mode, "out_of_range_pct": pparams.out_of_range_pct, "min_observed": pparams.min_observed},
        "fps": fps_list, "sweeps": sweep_names, "sweep_repeat": sweep_repeat, "sweep_stride": sweep_stride,
    }

    sweep_frames = []
    so = B.SweepOptions(repeat=sweep_repeat, stride=sweep_stride, min_observed=pparams.min_observed, knn_large_n=knn_large_n)
    for name in sweep_names:
        with _Bar(f"sweep {name}") as bar:
            if name == "db_size":
                df = B.sweep_db_size(so, fps=flight_fps[0], progress=bar)
            elif name == "out_of_range":
                df = B.sweep_out_of_range(so, db=database, fps=flight_fps[0], progress=bar)
            elif name == "knn_large":
                df = B.sweep_knn_large(so, fps=flight_fps[0], progress=bar)
            elif name == "worst_case":
                df = B.sweep_worst_case(ffs[0], result.info[ffs[0].flight.name], so, _resolved(ffs[0], params), progress=bar)
            else:
                df = B.sweep_variants(ffs[0], result.info[ffs[0].flight.name], so, _resolved(ffs[0], params), db=database, progress=bar)
        sweep_frames.append(df)
    if sweep_frames:
        import pandas as pd

        sw = pd.concat(sweep_frames, ignore_index=True)
        written += [write_csv(sw, out_dir / "sweeps.csv"), write_csv(B.sweep_summary(sw), out_dir / "sweep_summary.csv")]
    else:
        sw = None

    tp = None
    if throughput:
        w = workers or None
        n_workers = int(w or __import__("os").cpu_count() or 1)
        reps = replays if replays is not None else 2 * n_workers
        if reps < 1:
            raise UsageError(f"--replays must be at least 1; got {reps}")
        with _Bar("throughput"):
            tp = B.throughput([ff.flight.path for ff in ffs], params, db_path if (predict and db_path) else None, n_workers, reps)
        import pandas as pd

        lat = timings[(timings.backend == primary) & (timings.stage == "total")].ms
        tdf = pd.DataFrame([{
            "workers": tp.workers, "flights": tp.flights, "replays": tp.replays, "frames": tp.frames,
            "wall_s": tp.wall_s, "fps": tp.fps, "latency_mode_fps": 1000.0 / float(lat.mean()),
        }])
        written.append(write_csv(tdf, out_dir / "throughput.csv"))

    if cli_wall > 0:
        with _Bar("detect wall"):
            cdf = B.detect_wall(ffs[0].flight.path, cli_wall)
        written.append(write_csv(cdf, out_dir / "cli.csv"))
        console.print(f"throwcli detect: {cdf.wall_s.iloc[1:].median():.2f} s wall (median of {cli_wall} warm runs, first run {cdf.wall_s.iloc[0]:.2f} s)", highlight=False)

    written.append(B.write_json(meta, out_dir / "machine.json"))
    if plots:
        written += _plots(out_dir, timings, summary, sw)
    _print_summary(result, summary, ratio, replays_df, rates, tp, out_dir, meta)


def _resolved(ff, params):
    from throwcli.detect.frame import resolve_params

    return resolve_params(ff.flight, params)


def _plots(out_dir: Path, timings, summary, sw) -> list[Path]:
    from throwcli.plots import bench as P

    made = []
    titles = {
        "total": "figure 75: whole procedure per stereo frame (detection + prediction)",
        "detect": "detection per stereo frame",
        "background": "figure 61: background subtraction (both images)",
        "edges": "background subtraction + Canny (both images)",
        "canny": "figure 62: Canny after background subtraction (both images)",
        "canny_raw": "figure 62: Canny without background subtraction (both images)",
        "circles": "figures 66-68: circle detection (both images)",
        "predict": "k-NN match + prediction per frame",
    }
    for stage, title in titles.items():
        p = P.plot_per_frame(timings, stage, out_dir / f"frames_{stage}.png", title)
        if p:
            made.append(p)
    p = P.plot_stage_bars(summary, out_dir / "stages_by_backend.png")
    if p:
        made.append(p)
    if sw is not None:
        specs = [
            ("db_size", "reference trajectories", "figure 71: prediction time vs database size (P_or = 0)"),
            ("out_of_range", "out-of-range positions allowed (%)", "figure 72: prediction time vs P_or"),
        ]
        for grp, xl, title in specs:
            p = P.plot_sweep(sw[sw.sweep == grp], out_dir / f"sweep_{grp}.png", xl, title)
            if p:
                made.append(p)
        vt = {
            "background": "figure 62: fused background subtraction + Canny, with / without background",
            "hough_draw": "figure 65: Hough, Pythagoras vs trigonometry",
            "ransac_draw": "figure 66: RANSAC, Pythagoras vs trigonometry",
            "hough_strategy": "figure 67: Hough voting strategies",
            "hough_background": "figure 68: Hough after / without background subtraction",
            "ransac_background": "RANSAC after / without background subtraction",
            "detector": "Hough vs RANSAC",
            "predict_mode": "prediction: positions vs deltas",
        }
        for grp, title in vt.items():
            p = P.plot_variants_per_frame(sw, grp, out_dir / f"variants_{grp}.png", title)
            if p:
                made.append(p)
        p = P.plot_ratio_per_frame(sw, "background", "with", "without", out_dir / "variants_background_ratio.png",
                                   "figure 63: (background subtraction + Canny) / Canny without background")
        if p:
            made.append(p)
        p = P.plot_worst_case(sw, out_dir / "worst_case.png")
        if p:
            made.append(p)
    return made


def _print_summary(result, summary, ratio, replays_df, rates, tp, out_dir, meta) -> None:
    t = Table(title=f"throwcli bench: {', '.join(meta['frames'])} ({meta['repeat']} repeats, ms per stereo frame)")
    for c in ("backend", "stage", "min", "mean", "median", "p99", "max"):
        t.add_column(c, justify="left" if c in ("backend", "stage") else "right")
    for _, r in summary.iterrows():
        t.add_row(r.backend, r.stage, *(f"{r[c]:.3f}" for c in ("min", "mean", "median", "p99", "max")))
    console.print(t)
    if len(ratio):
        rt = Table(title="throwcli / OpenCV (same run; < 1 means throwcli is faster)")
        for c in ("stage", "backend", "mean", "median", "p99"):
            rt.add_column(c)
        for _, r in ratio.iterrows():
            rt.add_row(r.stage, r.backend, f"{r.mean_ratio:.2f}", f"{r.median_ratio:.2f}", f"{r.p99_ratio:.2f}")
        console.print(rt)
    rr = Table(title=f"real-time replay of '{meta['primary']}' total latencies")
    for c in ("fps", "period ms", "misses", "max depth", "worst wait ms", "worst response ms"):
        rr.add_column(c, justify="right")
    for _, r in replays_df.iterrows():
        rr.add_row(f"{r.fps:g}", f"{r.period_ms:.2f}", f"{int(r.misses)} / {int(r.frames)}", str(int(r.max_depth)), f"{r.worst_wait_ms:.3f}", f"{r.worst_response_ms:.3f}")
    console.print(rr)
    console.print(
        f"sustained: {rates.fps_no_miss:.0f} fps with no miss (1000 / max), {rates.fps_mean:.0f} fps on average (1000 / mean), "
        + ", ".join(f"{v:.0f} fps with a {b}-frame buffer" for b, v in rates.fps_depth.items()),
        highlight=False,
    )
    if tp is not None:
        console.print(f"throughput: {tp.fps:.0f} frames/s with {tp.workers} worker(s) ({tp.frames} frames in {tp.wall_s:.2f} s)", highlight=False)
    console.print(f"wrote {out_dir}/", highlight=False)
