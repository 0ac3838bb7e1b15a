"""Whole-run measurements: frames per second (``throughput.csv``) and the wall time of a fresh
``throwcli detect`` (``cli.csv``).

Latency mode (:mod:`throwcli.bench.harness`) times one frame at a time. Throughput is measured
two ways: ``pool`` spreads the frames of one or many flights over all cores, one worker
process per core, each with one Numba thread, its own flights, detectors and buffers
(:func:`throughput`); ``lockstep`` runs many passes over the flights side by side in one
process, frame ``k`` of every pass in one kernel call per stage over Numba's threads
(:func:`lockstep_throughput`, :mod:`throwcli.detect.lockstep`), with the images in memory
and, as ``lockstep_decode``, read and decoded from disk for every frame.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass

import pandas as pd

from throwcli.bench.harness import Runner, load_frames
from throwcli.config import DetectParams, PredictParams
from throwcli.detect.flight import resolve_params
from throwcli.errors import ParameterError
from throwcli.io.database import load_database


@dataclass
class Throughput:
    """What :func:`throughput` measured: ``frames`` processed in ``wall_s`` seconds."""

    workers: int
    flights: int
    replays: int
    frames: int
    wall_s: float

    @property
    def fps(self) -> float:
        """Frames per second of wall time."""
        return self.frames / self.wall_s if self.wall_s > 0 else float("inf")


#: The worker process's runners (one per flight), made by :func:`_worker_init`.
_W: dict = {}


def _worker_init(paths, params_dict, db_path, barrier):
    """Each worker process: one Numba thread, its own flights, detectors and buffers, warmed."""
    import signal

    import numba

    # Ctrl-C reaches the whole process group: the parent alone reports it and ends the pool
    # (which terminates the workers), so a worker prints no traceback of its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    numba.set_num_threads(1)
    runners = []
    db_cache = {}
    pp = PredictParams()
    for p in paths:
        ff = load_frames(p)
        db = None
        if db_path is not None:
            key = ff.flight.fps
            if key not in db_cache:
                db_cache[key] = load_database(db_path, fps=key)
            db = db_cache[key]
        r = Runner(ff, DetectParams(**params_dict), "cpu", db, pp, pp.min_observed)
        r.reset()
        for k in range(len(ff.frames)):
            r.frame(k, None)
        runners.append(r)
    _W["runners"] = runners
    barrier.wait()


def _worker_task(i: int) -> int:
    """One replay of flight ``i`` in this worker; the number of frames processed."""
    r = _W["runners"][i]
    r.reset()
    for k in range(len(r.ff.frames)):
        r.frame(k, None)
    return len(r.ff.frames)


def throughput(paths, params: DetectParams, db_path=None, workers: int | None = None, replays: int = 4) -> Throughput:
    """Frames per second of wall time with every core busy.

    Processes ``replays`` passes over every flight with ``workers`` processes (one Numba
    thread each, one flight replay per task, each worker with its own buffers), timed once all
    workers are warm. Processes rather than threads because not every kernel releases the GIL,
    and the 'spawn' start method because the OpenMP layer is not fork-safe.

    Parameters
    ----------
    paths : list of path-like
        Flight folders.
    params : DetectParams
        Detection parameters (the CPU backend runs them).
    db_path : path-like, optional
        Reference database; with it every frame is also predicted.
    workers : int, optional
        Worker processes (default: all cores).
    replays : int
        Passes over the flights.

    Returns
    -------
    Throughput
    """
    # None means all cores; 0 is an error, not "all cores"
    workers = int(os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ParameterError("workers", f"must be at least 1; got {workers}")
    if int(replays) < 1:
        raise ParameterError("replays", f"must be at least 1; got {replays}")
    paths = [str(p) for p in paths]
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(workers + 1)
    pd_ = asdict(params)
    pd_["backend"] = "cpu"
    tasks = [i for _ in range(int(replays)) for i in range(len(paths))]
    with ctx.Pool(workers, initializer=_worker_init, initargs=(paths, pd_, None if db_path is None else str(db_path), barrier)) as pool:
        barrier.wait(timeout=600)
        t0 = time.perf_counter()
        frames = sum(pool.map(_worker_task, tasks, chunksize=1))
        wall = time.perf_counter() - t0
    return Throughput(workers, len(paths), int(replays), int(frames), wall)


def lockstep_throughput(flights, params: DetectParams, passes: int, decode: bool = False, warm: bool = True) -> Throughput:
    """Detection frames per second of wall time in the throughput mode (one process).

    ``passes`` streams per flight (each a detector with its own track) are detected side by
    side, frame ``k`` of all streams of a flight per kernel call
    (:func:`throwcli.detect.lockstep.detect_lockstep`), over Numba's threads; no prediction.

    Parameters
    ----------
    flights : list of FlightFrames
        The flights with their frames in memory (:func:`~throwcli.bench.harness.load_frames`).
    params : DetectParams
        Detection parameters (resolved per flight; the cpu backend's RANSAC).
    passes : int
        Streams per flight.
    decode : bool
        Read and decode every frame's images from disk when it is detected (the figure with
        image decoding); else from memory.
    warm : bool
        Run every stream once, untimed, first (JIT compilation, buffers).

    Returns
    -------
    Throughput
        ``workers`` is Numba's thread count, ``replays`` the passes.
    """
    import numba

    from throwcli.detect.frame import FrameDetector
    from throwcli.detect.lockstep import Stream, detect_lockstep

    if int(passes) < 1:
        raise ParameterError("replays", f"must be at least 1; got {passes}")

    def images(ff, k):
        return ff.flight.load_pair(ff.frames[k]) if decode else ff.images[k]

    streams = []
    for ff in flights:
        p = resolve_params(ff.flight, params)
        p.backend = "cpu"
        for _ in range(int(passes)):
            streams.append(Stream(FrameDetector(ff.flight, p, "cpu"), ff.frames, lambda k, ff=ff: images(ff, k)))
    if warm:
        detect_lockstep(streams)
        for st in streams:
            st.detector.reset()
    t0 = time.perf_counter()
    frames = detect_lockstep(streams)
    wall = time.perf_counter() - t0
    return Throughput(numba.get_num_threads(), len(flights), int(passes), int(frames), wall)


def detect_wall(flight_path, runs: int) -> pd.DataFrame:
    """Wall time of ``throwcli detect FLIGHT`` in a fresh interpreter.

    Parameters
    ----------
    flight_path : path-like
    runs : int
        Warm runs timed after run 0 (which may fill the JIT cache).

    Returns
    -------
    DataFrame
        ``run, wall_s, rc``; ``runs + 1`` rows, run 0 first.
    """
    rows = []
    with tempfile.TemporaryDirectory(prefix="throwcli_bench_") as tmp:
        for i in range(int(runs) + 1):
            t0 = time.perf_counter()
            rc = subprocess.run([sys.executable, "-m", "throwcli", "detect", str(flight_path), "--out", tmp],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
            rows.append((i, time.perf_counter() - t0, rc))
    return pd.DataFrame(rows, columns=["run", "wall_s", "rc"])
