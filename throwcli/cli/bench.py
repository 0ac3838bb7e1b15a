"""``throwcli bench``: timings, sweeps, real-time replay (the run is :func:`throwcli.bench.run.run_bench`)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from throwcli import config
from throwcli.cli import paramfile
from throwcli.cli.base import (choice, choice_option, claim_output, console, guarded, info, note, one_of, output_folder,
                               progress, quiet_option, threads_option, verbose_option)
from throwcli.cli.runinfo import RunInfo
from throwcli.config import DetectParams
from throwcli.errors import UsageError

#: What --backend accepts here (the OpenCV reference has its own switch, --opencv).
BENCH_BACKENDS = tuple(b for b in config.BACKENDS if b != "opencv")
_DEFAULTS = DetectParams()
#: bench's own options a parameter file may set (``[bench]``), with their defaults
OWN_OPTIONS = {"repeat": 100, "warmup": 1, "backend": "cpu", "opencv": True, "substeps": False, "components": True,
               "predict": True, "fps": ",".join(f"{v:g}" for v in config.BENCH_REPLAY_FPS), "deadline_ms": float,
               "throughput": False, "workers": int, "replays": int, "sweep": [], "sweep_repeat": 5, "sweep_stride": 1,
               "knn_large_n": 100_000, "cli_wall": 0, "plots": True}


def _parse_sweeps(sweep: list[str] | None, sweeps: str | None) -> list[str]:
    SWEEPS = config.BENCH_SWEEPS

    if sweeps:
        note("warning: --sweeps is deprecated: use --sweep (it takes the same 'all' or comma-separated list)")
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
    ctx: typer.Context,
    flights: list[Path] = typer.Argument(..., help="One or more flight folders."),
    out: Path = typer.Option(None, "--out", help="Output folder (default: results/bench/<first flight's name>/, relative to the current directory)."),
    repeat: int = typer.Option(100, "--repeat", help="Passes over each flight (the thesis used 1000)."),
    warmup: int = typer.Option(1, "--warmup", help="Unrecorded passes before timing (JIT compilation, caches)."),
    backend: str = typer.Option("cpu", "--backend", metavar="[" + "|".join(BENCH_BACKENDS) + "],...", help="Backends to time, comma-separated."),
    opencv: bool = typer.Option(True, "--opencv/--no-opencv", help="Time the OpenCV reference stages in the same run."),
    substeps: bool = typer.Option(False, "--substeps", help="Also time Canny's gaussian / sobel / nms / hysteresis separately."),
    components: bool = typer.Option(True, "--components/--no-components", help="Time background, Canny and k-NN alone beside the pipeline."),
    db: Path = typer.Option(None, "--db", show_default=False, help=f"Reference database for the prediction stage. Default: the bundled {config.BUNDLED_DB}."),
    predict: bool = typer.Option(True, "--predict/--no-predict", help="Time the prediction against the database."),
    min_observed: int = typer.Option(None, "--min-observed", help="First observed count that is predicted (default: the predict command's)."),
    detector: one_of(config.DETECTORS) = choice_option(_DEFAULTS.detector, config.DETECTORS, help="Circle detector."),
    hough_strategy: one_of(config.HOUGH_STRATEGIES) = choice_option(_DEFAULTS.hough_strategy, config.HOUGH_STRATEGIES, help="Hough voting."),
    circle_draw: one_of(config.CIRCLE_DRAWS) = choice_option(_DEFAULTS.circle_draw, config.CIRCLE_DRAWS, help="Circle drawing."),
    background: bool = typer.Option(True, "--background/--no-background", help="Subtract the background images."),
    trials: int = typer.Option(_DEFAULTS.trials, min=1, help="RANSAC trials per image."),
    fps: str = typer.Option(",".join(f"{v:g}" for v in config.BENCH_REPLAY_FPS), "--fps", help="Frame rates to replay the latencies at, comma-separated."),
    deadline_ms: float = typer.Option(None, "--deadline-ms", help="Deadline after a frame's arrival (default: one frame period)."),
    throughput: bool = typer.Option(False, "--throughput", help="Also measure frames per second with all cores (one process per core)."),
    workers: int = typer.Option(None, "--workers", help="Throughput worker processes (default: all cores)."),
    replays: int = typer.Option(None, "--replays", help="Throughput passes over the flights (default: 2 per worker)."),
    sweep: list[str] = typer.Option(None, "--sweep", metavar="[" + "|".join(config.BENCH_SWEEPS) + "|all],...", help="Sweeps to run: 'all' or a comma-separated list (repeatable)."),
    sweeps: str = typer.Option(None, "--sweeps", hidden=True, help="Deprecated spelling of --sweep."),
    sweep_repeat: int = typer.Option(5, "--sweep-repeat", help="Repeats per point of a sweep."),
    sweep_stride: int = typer.Option(1, "--sweep-stride", help="Sweeps use every N-th frame / observed count."),
    knn_large_n: int = typer.Option(100_000, "--knn-large-n", help="Trajectories of the large k-NN sweep."),
    cli_wall: int = typer.Option(0, "--cli-wall", help="Also time N runs of `throwcli detect` on the first flight (wall clock, after one more untimed run)."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write PNG plots."),
    params_file: Path = paramfile.params_option(),
    dump_params: Path = paramfile.dump_option(),
    quiet: bool = quiet_option(),
    verbose: bool = verbose_option(),
    threads: int = threads_option(),
) -> None:
    """Time every stage of every frame of FLIGHTS (latency mode: one frame at a time), side by
    side with OpenCV; write timings.csv, summary.csv, ratios.csv, realtime.csv, rates.csv, plots, run.json."""
    from dataclasses import replace

    from throwcli.bench.harness import BenchOptions
    from throwcli.bench.realtime import parse_fps
    from throwcli.bench.run import BenchRequest, run_bench
    from throwcli.config import PredictParams
    from throwcli.plots.bench import write_bench_plots

    run = RunInfo("bench", ctx)
    output_folder(out)
    paramfile.check_not_stdout(dump_params)
    pf = paramfile.ParamFile(params_file, "bench", OWN_OPTIONS, detection=True, prediction=True, ctx=ctx)
    repeat, warmup, backend, opencv = pf.option("repeat", repeat), pf.option("warmup", warmup), pf.option("backend", backend), pf.option("opencv", opencv)
    substeps, components, predict = pf.option("substeps", substeps), pf.option("components", components), pf.option("predict", predict)
    fps, deadline_ms, throughput = pf.option("fps", fps), pf.option("deadline_ms", deadline_ms), pf.option("throughput", throughput)
    workers, replays, sweep = pf.option("workers", workers), pf.option("replays", replays), pf.option("sweep", sweep)
    sweep_repeat, sweep_stride, knn_large_n = pf.option("sweep_repeat", sweep_repeat), pf.option("sweep_stride", sweep_stride), pf.option("knn_large_n", knn_large_n)
    cli_wall, plots = pf.option("cli_wall", cli_wall), pf.option("plots", plots)

    backends = tuple(choice(b, BENCH_BACKENDS, "--backend") for b in backend.split(",") if b.strip())
    params = DetectParams(
        detector=choice(detector, config.DETECTORS, "--detector"),
        hough_strategy=choice(hough_strategy, config.HOUGH_STRATEGIES, "--hough-strategy"),
        circle_draw=choice(circle_draw, config.CIRCLE_DRAWS, "--circle-draw"),
        background=background, threshold_mode="default", trials=trials, backend="cpu",
    )
    params = pf.overlay(params, paramfile.DETECTION)
    for field, words in (("detector", config.DETECTORS), ("hough_strategy", config.HOUGH_STRATEGIES), ("circle_draw", config.CIRCLE_DRAWS)):
        setattr(params, field, choice(getattr(params, field), words, f"--{field.replace('_', '-')}"))
    pparams = PredictParams() if min_observed is None else replace(PredictParams(), min_observed=min_observed)
    pparams = pf.overlay(pparams, paramfile.PREDICTION)
    bundled = config.bundled_file(config.BUNDLED_DB)
    db_path = (db if db is not None else bundled) if predict else None
    timing = BenchOptions(repeat=repeat, warmup=warmup, backends=backends, opencv=opencv, components=components,
                          substeps=substeps, params=params, predict=pparams)
    request = BenchRequest(
        flights=list(flights), out=out, timing=timing, db=db_path,
        fps=tuple(parse_fps(fps)), deadline_ms=deadline_ms, sweeps=tuple(_parse_sweeps(sweep, sweeps)),
        sweep_repeat=sweep_repeat, sweep_stride=sweep_stride, knn_large_n=knn_large_n,
        throughput=throughput, workers=workers, replays=replays, cli_wall=cli_wall,
    )
    request.validate()  # exit 2 on a bad value before any warning
    claim_output(request.out_dir())
    if predict and db_path is None:
        note(f"warning: no --db and this installation has no bundled {config.BUNDLED_DB}: the prediction stage is not timed")
    info(f"detection {params}; prediction {pparams}; database {db_path}")

    def _plots(folder: Path, o) -> list[Path]:
        # into the staging folder: the plots belong to the set moved into place together
        return write_bench_plots(folder, o.result.timings, o.summary, o.sweeps) if plots else []

    outcome = run_bench(request, progress=progress, note=note, finish=_plots)
    tables = {paramfile.DETECTION: params, paramfile.PREDICTION: pparams,
              "bench": {"repeat": repeat, "warmup": warmup, "backend": backend, "opencv": opencv, "substeps": substeps,
                        "components": components, "predict": predict, "fps": fps, "deadline_ms": deadline_ms,
                        "throughput": throughput, "workers": workers, "replays": replays, "sweep": list(request.sweeps),
                        "sweep_repeat": sweep_repeat, "sweep_stride": sweep_stride, "knn_large_n": knn_large_n,
                        "cli_wall": cli_wall, "plots": plots}}
    if dump_params is not None:
        paramfile.dump(dump_params, "bench", tables)
    run.write(outcome.out_dir, tables, [*flights, db_path])
    _print_summary(outcome)


def _print_summary(o) -> None:
    meta = o.meta
    t = Table(title=f"throwcli bench: {', '.join(meta['frames'])} ({meta['repeat']} repeats, ms per stereo frame)")
    for c in ("backend", "stage", "min", "mean", "median", "p99", "max"):
        t.add_column(c, justify="left" if c in ("backend", "stage") else "right")
    for _, r in o.summary.iterrows():
        t.add_row(r.backend, r.stage, *(f"{r[c]:.3f}" for c in ("min", "mean", "median", "p99", "max")))
    console.print(t)
    if len(o.ratios):
        rt = Table(title="throwcli / OpenCV (same run; < 1 means throwcli is faster)")
        for c in ("stage", "backend", "mean", "median", "p99"):
            rt.add_column(c)
        for _, r in o.ratios.iterrows():
            rt.add_row(r.stage, r.backend, f"{r.mean_ratio:.2f}", f"{r.median_ratio:.2f}", f"{r.p99_ratio:.2f}")
        console.print(rt)
    rr = Table(title=f"real-time replay of '{o.primary}' total latencies")
    for c in ("fps", "period ms", "misses", "max depth", "worst wait ms", "worst response ms"):
        rr.add_column(c, justify="right")
    for _, r in o.realtime.iterrows():
        rr.add_row(f"{r.fps:g}", f"{r.period_ms:.2f}", f"{int(r.misses)} / {int(r.frames)}", str(int(r.max_depth)), f"{r.worst_wait_ms:.3f}", f"{r.worst_response_ms:.3f}")
    console.print(rr)
    rates = o.rates
    console.print(
        f"sustained: {rates.fps_no_miss:.0f} fps with no miss (1000 / max), {rates.fps_mean:.0f} fps on average (1000 / mean), "
        + ", ".join(f"{v:.0f} fps with a {b}-frame buffer" for b, v in rates.fps_depth.items()),
        highlight=False, soft_wrap=True,
    )
    if o.throughput is not None:
        tp = o.throughput
        console.print(f"throughput: {tp.fps:.0f} frames/s with {tp.workers} worker(s) ({tp.frames} frames in {tp.wall_s:.2f} s)", highlight=False, soft_wrap=True)
    if o.throughput_modes is not None:
        for _, r in o.throughput_modes.iloc[1:].iterrows():
            console.print(f"throughput ({r['mode']}): {r.fps:.0f} frames/s with {int(r.workers)} Numba thread(s), detection only", highlight=False, soft_wrap=True)
    if o.cli is not None:
        cdf = o.cli
        console.print(f"throwcli detect: {cdf.wall_s.iloc[1:].median():.2f} s wall (median of {len(cdf) - 1} warm runs, first run {cdf.wall_s.iloc[0]:.2f} s)", highlight=False, soft_wrap=True)
    console.print(f"wrote {o.out_dir}/", highlight=False, soft_wrap=True)
