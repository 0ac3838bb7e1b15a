"""One ``throwcli bench`` run: a :class:`BenchRequest` in, the files and a :class:`BenchOutcome` out.

:func:`run_bench` loads the flights and the database, times every frame
(:mod:`throwcli.bench.harness`), replays the latencies in real time
(:mod:`throwcli.bench.realtime`), runs the requested sweeps (:mod:`throwcli.bench.sweeps`),
the throughput and CLI wall-time measurements (:mod:`throwcli.bench.throughput`) and writes
``timings.csv, summary.csv, ratios.csv, frames.csv, realtime.csv, rates.csv`` (always),
``sweeps.csv, sweep_summary.csv`` (with sweeps), ``throughput.csv``, ``cli.csv`` and
``machine.json``. The files (and the caller's plots, through ``finish``) are written into a
hidden staging folder and moved into the output folder as one set, ``machine.json`` last
(:func:`throwcli.io.atomic.staged_folder`): a bench folder with a ``machine.json`` holds one
complete run, and files of an earlier run that this one does not write are removed. The
printed summary is the caller's.
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ContextManager

import numpy as np
import pandas as pd

from throwcli.backends import resolve_backend
from throwcli.bench import realtime as RT
from throwcli.bench.harness import BenchOptions, BenchResult, FlightFrames, bench_flights, latency_sequences, load_frames, ratios, summarise
from throwcli.bench.machine import machine_info
from throwcli.bench.sweeps import (
    SWEEPS,
    SweepOptions,
    sweep_db_size,
    sweep_knn_large,
    sweep_out_of_range,
    sweep_summary,
    sweep_variants,
    sweep_worst_case,
)
from throwcli.bench.throughput import Throughput, detect_wall, lockstep_throughput, throughput
from throwcli import config
from throwcli.config import DetectParams, PredictParams
from throwcli.detect.flight import resolve_params
from throwcli.errors import InputError, ParameterError
from throwcli.io.atomic import moved_paths, staged_folder, write_csv, write_json
from throwcli.io.database import load_database

#: ``progress(label)`` -> a context manager whose value is a ``callback(done, total)`` or None
ProgressFactory = Callable[[str], ContextManager]

#: The marker of a complete bench folder: written last, after every other file of the run.
MARKER = "machine.json"
#: The names of a bench folder's files (CSVs, marker, plots): the set one run replaces.
BENCH_FILES = ("timings.csv", "summary.csv", "ratios.csv", "frames.csv", "realtime.csv", "rates.csv", "sweeps.csv",
               "sweep_summary.csv", "throughput.csv", "cli.csv", MARKER, "frames_*.png", "stages_by_backend.png",
               "sweep_*.png", "variants_*.png", "worst_case.png")


def is_bench_file(name: str) -> bool:
    """Whether ``name`` is one of the files a bench run writes (:data:`BENCH_FILES`)."""
    return any(fnmatch.fnmatchcase(name, pat) for pat in BENCH_FILES)


#: (attribute, its largest value, the constant's name) of the counts :meth:`BenchRequest.validate` bounds
_LIMITS = (("sweep_repeat", config.BENCH_MAX_SWEEP_REPEAT, "BENCH_MAX_SWEEP_REPEAT"),
           ("knn_large_n", config.BENCH_MAX_KNN_LARGE_N, "BENCH_MAX_KNN_LARGE_N"))


@dataclass
class BenchRequest:
    """Everything one ``throwcli bench`` run measures (defaults: the command's).

    Attributes
    ----------
    flights : list of path-like
        Flight folders.
    out : Path, optional
        Output folder (default ``results/bench/<flight name>/``, or ``.../flights/`` for several).
    timing : BenchOptions
        What the latency harness times (repeats, warm-up, backends, OpenCV, components,
        substeps, detection and prediction parameters): :class:`~throwcli.bench.harness.BenchOptions`.
    db : Path, optional
        Reference database; without it the prediction is not timed.
    fps : tuple of float
        Frame rates the latencies are replayed at.
    deadline_ms : float, optional
        Deadline after a frame's arrival (default: one frame period).
    sweeps : tuple of str
        Names from :data:`throwcli.bench.sweeps.SWEEPS`.
    sweep_repeat, sweep_stride, knn_large_n : int
        See :class:`~throwcli.bench.sweeps.SweepOptions`.
    throughput : bool
        Also measure frames per second over ``workers`` processes (default: all cores) and
        ``replays`` passes (default: 2 per worker).
    cli_wall : int
        Warm runs of ``throwcli detect`` timed on the first flight (0: none).
    """

    flights: list
    out: Path | None = None
    timing: BenchOptions = field(default_factory=BenchOptions)
    db: Path | None = None
    fps: tuple[float, ...] = RT.REPLAY_FPS
    deadline_ms: float | None = None
    sweeps: tuple[str, ...] = ()
    sweep_repeat: int = 5
    sweep_stride: int = 1
    knn_large_n: int = 100_000
    throughput: bool = False
    workers: int | None = None
    replays: int | None = None
    cli_wall: int = 0

    def validate(self) -> "BenchRequest":
        """Raise :class:`~throwcli.errors.ParameterError` naming the first attribute out of range
        (an unavailable backend included), before anything is loaded.

        The counts have documented maxima in :mod:`throwcli.config` (``BENCH_MAX_*``).
        """
        if not self.flights:
            raise ParameterError("flights", "needs at least one flight")
        self.timing.validate()
        for name, top, const in _LIMITS:
            if not 1 <= getattr(self, name) <= top:
                raise ParameterError(name, f"must be between 1 and {top} ({const}); got {getattr(self, name)}")
        if self.sweep_stride < 1:
            raise ParameterError("sweep_stride", f"must be at least 1; got {self.sweep_stride}")
        if not 0 <= self.cli_wall <= config.BENCH_MAX_CLI_WALL:
            raise ParameterError("cli_wall", f"must be between 0 and {config.BENCH_MAX_CLI_WALL} (BENCH_MAX_CLI_WALL); got {self.cli_wall}")
        if not self.fps or not all(np.isfinite(v) and v > 0 for v in self.fps):
            raise ParameterError("fps", f"must be positive frame rates; got {list(self.fps)}")
        if self.deadline_ms is not None and not self.deadline_ms > 0:
            raise ParameterError("deadline_ms", f"must be positive; got {self.deadline_ms}")
        for s in self.sweeps:
            if s not in SWEEPS:
                raise ParameterError("sweep", f"must be one of {', '.join(SWEEPS)}; got '{s}'")
        if self.workers is not None and not 1 <= self.workers <= config.BENCH_MAX_WORKERS:
            raise ParameterError("workers", f"must be between 1 and {config.BENCH_MAX_WORKERS} (BENCH_MAX_WORKERS); got {self.workers}")
        if self.replays is not None and not 1 <= self.replays <= config.BENCH_MAX_REPLAYS:
            raise ParameterError("replays", f"must be between 1 and {config.BENCH_MAX_REPLAYS} (BENCH_MAX_REPLAYS); got {self.replays}")
        if not self.timing.backends:
            raise ParameterError("backend", "needs at least one backend")
        (self.timing.predict or PredictParams()).validate()
        for b in self.timing.backends:
            resolve_backend(b)
        return self

    def out_dir(self) -> Path:
        """The output folder: :attr:`out`, else ``results/bench/<flight name>/`` (``.../flights/`` for several)."""
        if self.out is not None:
            return Path(self.out)
        return Path("results") / "bench" / (Path(self.flights[0]).name if len(self.flights) == 1 else "flights")


@dataclass
class BenchOutcome:
    """What :func:`run_bench` measured and wrote (each table as written to ``out_dir``)."""

    out_dir: Path
    flights: list[FlightFrames]
    result: BenchResult
    summary: pd.DataFrame
    ratios: pd.DataFrame
    realtime: pd.DataFrame
    rates: RT.Rates
    sweeps: pd.DataFrame | None
    throughput: Throughput | None
    cli: pd.DataFrame | None
    meta: dict
    written: list[Path]
    #: throughput.csv's rows (``pool``, ``lockstep``, ``lockstep_decode``), None without --throughput
    throughput_modes: pd.DataFrame | None = None

    @property
    def primary(self) -> str:
        """The backend whose total latencies are replayed (the first one timed)."""
        return self.result.backends[0]


def _no_progress(label: str) -> ContextManager:
    return contextlib.nullcontext(None)


def _run_sweep(name: str, ff: FlightFrames, result: BenchResult, so: SweepOptions, params: DetectParams, db, fps: float, bar):
    if name == "db_size":
        return sweep_db_size(so, fps=fps, progress=bar)
    if name == "out_of_range":
        return sweep_out_of_range(so, db=db, fps=fps, progress=bar)
    if name == "knn_large":
        return sweep_knn_large(so, fps=fps, progress=bar)
    resolved = resolve_params(ff.flight, params)
    info = result.info[ff.flight.name]
    if name == "worst_case":
        return sweep_worst_case(ff, info, so, resolved, progress=bar)
    return sweep_variants(ff, info, so, resolved, db=db, progress=bar)


def run_bench(request: BenchRequest, progress: ProgressFactory | None = None, note: Callable[[str], None] | None = None,
              finish: Callable[[Path, "BenchOutcome"], list[Path]] | None = None) -> BenchOutcome:
    """Run one bench: time, replay, sweep, measure throughput and CLI wall time; write the files.

    Parameters
    ----------
    request : BenchRequest
        Validated here first (:meth:`BenchRequest.validate`).
    progress : callable(label) -> context manager, optional
        Made once per long phase (``bench``, ``sweep <name>``, ``throughput``, ``detect
        wall``); its value is the ``callback(done, total)`` the phase reports to.
    note : callable(str), optional
        Receives one-line warnings (flight warnings, frames not timed, no database).
    finish : callable(folder, outcome) -> list of Path, optional
        Writes more files of the set (the plots) into ``folder`` (the staging folder)
        before the set is moved into place; returns the paths it wrote there.

    Returns
    -------
    BenchOutcome
        ``written`` and ``out_dir`` name the files where they are after the move.
    """
    request.validate()
    progress = progress or _no_progress
    note = note or (lambda message: None)
    ffs = []
    for f in request.flights:
        ff = load_frames(f)
        for w in ff.flight.warnings:
            note(f"warning: {w}")
        for fr, st in sorted(ff.skipped.items()):
            note(f"warning: {ff.flight.path}: frame {fr} not timed ({st})")
        ffs.append(ff)
    flight_fps = sorted({ff.flight.fps for ff in ffs})
    if request.db is not None:
        lo, hi = config.PREDICT_FPS_RANGE
        for ff in ffs:
            # the rate comes from the flight, not an option: out of prediction's range is bad input
            if not lo <= ff.flight.fps <= hi:
                raise InputError(ff.flight.path / "flight.toml", f"fps {ff.flight.fps:g} is outside the {lo:g}-{hi:g} fps that prediction supports (bench --no-predict times detection alone)", "fps")
    dbs = {r: load_database(request.db, fps=r) for r in flight_fps} if request.db is not None else {}
    if len(flight_fps) > 1 and dbs:
        note("warning: flights with different frame rates: the first rate's database is used for all")
    database = dbs.get(flight_fps[0])
    out_dir = request.out_dir()
    with staged_folder(out_dir, MARKER, owned=is_bench_file) as stage:
        outcome = _measure(request, ffs, database, flight_fps, stage, progress)
        if finish is not None:
            outcome.written += finish(stage, outcome)
        outcome.written = moved_paths(outcome.written, stage, out_dir)
        outcome.out_dir = out_dir
    return outcome


def _measure(request: BenchRequest, ffs: list[FlightFrames], database, flight_fps: list[float], out_dir: Path,
             progress: ProgressFactory) -> BenchOutcome:
    """Everything :func:`run_bench` measures, its files written into ``out_dir`` (the staging folder)."""
    with progress("bench") as bar:
        result = bench_flights(ffs, request.timing, db=database, progress=bar)
    timings = result.timings
    summary = summarise(timings)
    ratio = ratios(summary) if "opencv" in result.backends else ratios(summary.iloc[0:0])
    written = [write_csv(timings, out_dir / "timings.csv"), write_csv(summary, out_dir / "summary.csv"),
               write_csv(ratio, out_dir / "ratios.csv"), write_csv(result.statuses, out_dir / "frames.csv")]
    primary = result.backends[0]
    seqs = latency_sequences(timings, primary, "total")
    replays_df = RT.replay_many(seqs, request.fps, request.deadline_ms)
    rates = RT.rates(seqs)
    written += [write_csv(replays_df, out_dir / "realtime.csv"), write_csv(RT.rates_frame(rates), out_dir / "rates.csv")]

    pp = request.timing.params
    pr = request.timing.predict or PredictParams()
    meta = {
        "machine": machine_info(),
        "flights": [str(ff.flight.path) for ff in ffs],
        "frames": {ff.flight.name: len(ff.frames) for ff in ffs},
        "repeat": request.timing.repeat, "warmup": request.timing.warmup, "backends": result.backends, "primary": primary,
        "detector": pp.detector, "trials": pp.trials, "background": pp.background,
        "database": None if database is None else {"path": str(request.db), "trajectories": database.n_trajectories},
        "predict": {"k": pr.k, "mode": pr.mode, "out_of_range_pct": pr.out_of_range_pct, "min_observed": pr.min_observed},
        "fps": list(request.fps), "sweeps": list(request.sweeps), "sweep_repeat": request.sweep_repeat, "sweep_stride": request.sweep_stride,
    }

    sw = None
    if request.sweeps:
        so = SweepOptions(repeat=request.sweep_repeat, stride=request.sweep_stride, min_observed=pr.min_observed, knn_large_n=request.knn_large_n)
        frames = []
        for name in request.sweeps:
            with progress(f"sweep {name}") as bar:
                frames.append(_run_sweep(name, ffs[0], result, so, pp, database, flight_fps[0], bar))
        sw = pd.concat(frames, ignore_index=True)
        written += [write_csv(sw, out_dir / "sweeps.csv"), write_csv(sweep_summary(sw), out_dir / "sweep_summary.csv")]

    tp = tdf = None
    if request.throughput:
        n_workers = int(os.cpu_count() or 1) if request.workers is None else int(request.workers)
        reps = request.replays if request.replays is not None else 2 * n_workers
        with progress("throughput"):
            tp = throughput([ff.flight.path for ff in ffs], pp, request.db, n_workers, reps)
            modes = [("pool", tp)]
            if pp.detector == "ransac":
                # the throughput mode: many passes per kernel call, detection only
                modes += [("lockstep", lockstep_throughput(ffs, pp, reps)),
                          ("lockstep_decode", lockstep_throughput(ffs, pp, reps, decode=True))]
        lat = timings[(timings.backend == primary) & (timings.stage == "total")].ms
        tdf = pd.DataFrame([{
            "mode": mode, "workers": t.workers, "flights": t.flights, "replays": t.replays, "frames": t.frames,
            "wall_s": t.wall_s, "fps": t.fps, "latency_mode_fps": 1000.0 / float(lat.mean()),
            "predict": mode == "pool" and request.db is not None,
        } for mode, t in modes])
        written.append(write_csv(tdf, out_dir / "throughput.csv"))

    cdf = None
    if request.cli_wall > 0:
        with progress("detect wall"):
            cdf = detect_wall(ffs[0].flight.path, request.cli_wall)
        written.append(write_csv(cdf, out_dir / "cli.csv"))

    written.append(write_json(meta, out_dir / "machine.json"))
    return BenchOutcome(out_dir, ffs, result, summary, ratio, replays_df, rates, sw, tp, cdf, meta, written,
                        tdf)
