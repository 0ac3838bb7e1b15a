"""Timing harness of ``throwcli bench`` (thesis chapter 4): per-frame, per-stage latencies,
the OpenCV reference side by side, parameter sweeps and a throughput mode.

Everything here returns plain dataclasses and DataFrames; the command prints and writes them.

Stages (``timings.csv`` column ``stage``; ``ms`` per stereo frame, both images)
----------------------------------------------------------------------------------
Pipeline stages, timed inside :meth:`throwcli.detect.frame.FrameDetector.detect` (the CUDA
backend synchronises before its clocks stop):

``prepare``      copying the subimages and parameters into the per-flight buffers
``edges``        background subtraction + Canny of both images (fused in the CPU kernel; for
                 OpenCV ``cv2.subtract`` + ``cv2.GaussianBlur`` + ``cv2.Canny`` summed)
``circles``      RANSAC or Hough (CPU) / ``cv2.HoughCircles`` (OpenCV) on both images
``triangulate``  triangulation + the world transform (OpenCV: ``cv2.undistortPoints`` +
                 ``cv2.triangulatePoints``)
``detect``       the whole :meth:`detect` call, timed around it (it also covers the
                 tracker's radius window, which the pipeline's own ``total`` leaves out)
``predict``      k-NN match + prediction for the observed track so far
                 (:func:`throwcli.predict.knn_predict`), from the frame where the predict
                 command would first predict
``total``        ``detect`` + ``predict``: the latency of one stereo frame

Component stages, timed around the stage functions on the same frames in the same run
(not part of ``total``): ``background`` (subtraction alone), ``canny`` (Canny alone, on the
background-subtracted images, with the frame's thresholds), ``canny_raw`` (Canny on the raw
images), ``knn`` (the match alone) and, with ``substeps``, ``gaussian``, ``sobel``, ``nms``,
``hysteresis`` (the sub-step functions one after another).

Every repeat processes the whole flight in frame order (the thesis: "processed 1000 times in
a row") with the detector's tracker reset, so repeats do the same work. The backends are
interleaved frame by frame so that they share the machine's load. ``warmup`` unrecorded passes
come first (JIT compilation and caches).
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from throwcli import config
from throwcli.config import DetectParams
from throwcli.errors import InputError, UsageError
from throwcli.io.flight import Flight, load_flight

TIMING_COLUMNS = ["flight", "frame", "repeat", "stage", "backend", "ms"]
PIPELINE_STAGES = ("prepare", "edges", "circles", "triangulate", "detect", "predict", "total")
COMPONENT_STAGES = ("background", "canny", "canny_raw", "knn")
SUBSTEPS = ("gaussian", "sobel", "nms", "hysteresis")
#: Stages OpenCV provides (no k-NN prediction there).
OPENCV_STAGES = ("edges", "circles", "triangulate", "detect", "background", "canny", "canny_raw")
SUMMARY_COLUMNS = ["backend", "stage", "n", "min", "mean", "median", "p99", "max"]
SWEEP_COLUMNS = ["sweep", "group", "variant", "x", "frame", "repeat", "ms"]
SWEEPS = ("db_size", "out_of_range", "worst_case", "variants", "knn_large")


# ------------------------------------------------------------------------------------------
# the machine
# ------------------------------------------------------------------------------------------
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict:
    """CPU model, cores, threads and the versions the numbers depend on."""
    import cv2
    import numba

    info = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "threading_layer": _threading_layer(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "opencv": cv2.__version__,
        "pandas": pd.__version__,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }
    try:
        la = os.getloadavg()
        info["load_average"] = [round(v, 2) for v in la]
    except OSError:
        pass
    from throwcli.backends import cuda_available

    if cuda_available():
        try:
            from numba import cuda

            info["gpu"] = cuda.get_current_device().name.decode() if isinstance(cuda.get_current_device().name, bytes) else str(cuda.get_current_device().name)
        except Exception:  # the name is informative only
            info["gpu"] = "available"
    return info


def _threading_layer() -> str:
    import numba

    try:
        return numba.threading_layer()
    except ValueError:  # no parallel region has run yet
        return str(numba.config.THREADING_LAYER)


# ------------------------------------------------------------------------------------------
# dummy trajectories (thesis 4.1.6: a database of dummy throws of the same length)
# ------------------------------------------------------------------------------------------
def dummy_trajectories(n: int, length: int = 92, fps: float = 110.0, seed: int = 0, lengths=None) -> tuple[np.ndarray, np.ndarray]:
    """``n`` ballistic throws towards the robot, world metres (the thesis's throw: 5.3 m/s at
    42 degrees over about 2.5 m), as a NaN-padded ``(n, L, 3)`` array and their lengths.

    ``lengths`` (array of n ints) gives each its own length; otherwise all have ``length``.
    """
    rng = np.random.default_rng(seed)
    n = int(n)
    L = np.full(n, int(length), np.int64) if lengths is None else np.asarray(lengths, np.int64)
    Lmax = int(L.max())
    p0 = np.column_stack([rng.normal(2.5, 0.08, n), rng.normal(0.0, 0.08, n), rng.normal(1.0, 0.05, n)])
    speed = rng.normal(5.3, 0.25, n)
    elev = np.deg2rad(rng.normal(42.0, 2.5, n))
    azim = np.deg2rad(180.0 + rng.normal(0.0, 2.5, n))
    v0 = speed[:, None] * np.column_stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    t = np.arange(Lmax) / float(fps)
    g = np.array([0.0, 0.0, -config.GRAVITY_M_S2])
    pos = p0[:, None, :] + v0[:, None, :] * t[None, :, None] + 0.5 * g * t[None, :, None] ** 2
    pos[np.arange(Lmax)[None, :] >= L[:, None]] = np.nan
    return pos, L


def dummy_database(n: int, length: int = 92, fps: float = 110.0, seed: int = 0, lengths=None):
    """A :class:`~throwcli.io.database.ReferenceDB` of :func:`dummy_trajectories`."""
    from throwcli.io.database import ReferenceDB

    pos, L = dummy_trajectories(n, length, fps, seed, lengths)
    return ReferenceDB([str(i) for i in range(len(L))], pos, L, float(fps))


# ------------------------------------------------------------------------------------------
# options and results
# ------------------------------------------------------------------------------------------
@dataclass
class BenchOptions:
    """What :func:`bench_flights` times."""

    repeat: int = 100
    warmup: int = 1
    backends: tuple[str, ...] = ("cpu",)
    opencv: bool = True
    components: bool = True
    substeps: bool = False
    params: DetectParams = field(default_factory=lambda: DetectParams(threshold_mode="default", backend="cpu"))
    predict: object | None = None  # PredictParams; None -> defaults
    min_observed: int | None = None  # None -> predict params' min_observed

    def validate(self) -> "BenchOptions":
        if self.repeat < 1:
            raise UsageError(f"--repeat must be at least 1; got {self.repeat}")
        if self.warmup < 0:
            raise UsageError(f"--warmup must be >= 0; got {self.warmup}")
        return self


@dataclass
class FlightFrames:
    """A flight with its loadable frames in memory (I/O is never timed)."""

    flight: Flight
    frames: list[int]
    images: list[tuple[np.ndarray, np.ndarray]]
    skipped: dict[int, str]
    #: grid index of each frame in the observed track (frame - first frame)
    first_frame: int
    n_grid: int


@dataclass
class FrameInfo:
    """What the first (untimed) detection pass found for one frame; sweeps reuse it."""

    frame: int
    status: str
    thresholds: tuple[tuple[float, float], tuple[float, float]]
    windows: tuple[tuple[float, float], tuple[float, float]]
    X_world: np.ndarray | None


@dataclass
class BenchResult:
    timings: pd.DataFrame
    statuses: pd.DataFrame  # flight, frame, backend, status (of the last repeat)
    info: dict[str, list[FrameInfo]]
    backends: list[str]


def load_frames(flight: Flight | str | Path) -> FlightFrames:
    """Load every processable frame of a flight into memory."""
    fl = flight if isinstance(flight, Flight) else load_flight(flight)
    frames, images, skipped = [], [], {}
    for fr in fl.frames:
        e = fl.entries[fr]
        if e.status is not None:
            skipped[fr] = e.status
            continue
        try:
            images.append(fl.load_pair(fr))
        except InputError as exc:
            skipped[fr] = "unreadable" if "outside" not in exc.problem else "outside_background"
            continue
        frames.append(fr)
    if not frames:
        raise InputError(fl.path, "no frame of this flight can be processed (nothing to time)")
    first = fl.frames[0]
    return FlightFrames(fl, frames, images, skipped, first, fl.frames[-1] - first + 1)


def _predict_params(opts: BenchOptions):
    from throwcli.predict.predictor import PredictParams

    p = opts.predict if opts.predict is not None else PredictParams()
    return p


def _reset(det) -> None:
    """Forget the tracker's history so that every repeat does the same work."""
    if hasattr(det, "reset"):
        det.reset()
    else:
        det.history.clear()


class _Components:
    """The stage functions timed beside the pipeline, with their buffers made once."""

    def __init__(self, ff: FlightFrames, with_substeps: bool):
        from throwcli.stages.canny import CannyWorkspace

        h, w = ff.images[0][0].shape
        self.bgs = ff.flight.backgrounds()
        self.sub = (np.empty((h, w), np.uint8), np.empty((h, w), np.uint8))
        self.ws1 = CannyWorkspace(h, w, 1)
        self.substeps = with_substeps
        self.blur = np.empty((h, w), np.uint8)

    def cpu(self, rec, left, right, offs, th):
        from throwcli.stages.background import subtract_background
        from throwcli.stages.canny import canny, gaussian3, hysteresis, nonmax_suppress, sobel

        pc = time.perf_counter_ns
        imgs = (left, right)
        if self.bgs is not None:
            t0 = pc()
            for i in range(2):
                subtract_background(imgs[i], self.bgs[i], offs[i][0], offs[i][1], out=self.sub[i])
            rec("background", (pc() - t0) / 1e6)
            subs = self.sub
        else:
            subs = imgs
        t0 = pc()
        for i in range(2):
            canny(subs[i], th[i][0], th[i][1], workspace=self.ws1)
        rec("canny", (pc() - t0) / 1e6)
        if self.bgs is not None:
            t0 = pc()
            for i in range(2):
                canny(imgs[i], th[i][0], th[i][1], workspace=self.ws1)
            rec("canny_raw", (pc() - t0) / 1e6)
        if self.substeps:
            acc = dict.fromkeys(SUBSTEPS, 0.0)
            for i in range(2):
                t0 = pc()
                gaussian3(subs[i], out=self.blur)
                t1 = pc()
                gx, gy = sobel(self.blur)
                t2 = pc()
                m, _ = nonmax_suppress(gx, gy, th[i][0], th[i][1])
                t3 = pc()
                hysteresis(m)
                t4 = pc()
                acc["gaussian"] += (t1 - t0) / 1e6
                acc["sobel"] += (t2 - t1) / 1e6
                acc["nms"] += (t3 - t2) / 1e6
                acc["hysteresis"] += (t4 - t3) / 1e6
            for k, v in acc.items():
                rec(k, v)

    def opencv(self, rec, left, right, offs, th):
        from throwcli.stages import opencv_ref

        pc = time.perf_counter_ns
        imgs = (left, right)
        subs = imgs
        if self.bgs is not None:
            t0 = pc()
            subs = tuple(opencv_ref.subtract_background(imgs[i], self.bgs[i], offs[i][0], offs[i][1]) for i in range(2))
            rec("background", (pc() - t0) / 1e6)
        t0 = pc()
        for i in range(2):
            opencv_ref.canny(subs[i], th[i][0], th[i][1])
        rec("canny", (pc() - t0) / 1e6)
        if self.bgs is not None:
            t0 = pc()
            for i in range(2):
                opencv_ref.canny(imgs[i], th[i][0], th[i][1])
            rec("canny_raw", (pc() - t0) / 1e6)


class _Runner:
    """One backend's detector (and predictor) for one flight."""

    def __init__(self, ff: FlightFrames, params: DetectParams, backend: str, db, pparams, min_observed: int):
        from throwcli.detect.frame import FrameDetector, resolve_params

        p = resolve_params(ff.flight, params)
        p.backend = backend
        self.ff = ff
        self.backend = backend
        self.det = FrameDetector(ff.flight, p, backend)
        self.db = db if backend != "opencv" else None
        self.pparams = pparams
        self.min_observed = int(min_observed)
        self.track = np.full((ff.n_grid, 3), np.nan)
        # what a real-time caller keeps for a flight: the predictor with its buffers
        self.predictor = self.matcher = None
        if self.db is not None:
            from throwcli.predict.predictor import Predictor
            from throwcli.stages.knn import KnnMatcher

            self.predictor = Predictor(self.db, ff.flight.fps, pparams, max_observed=max(ff.n_grid, 2))
            self.matcher = KnnMatcher(self.db, pparams.k, pparams.mode, pparams.out_of_range_pct, max_observed=max(ff.n_grid, 2))

    def reset(self) -> None:
        _reset(self.det)
        self.track[:] = np.nan
        if self.predictor is not None:
            self.predictor.reset()

    def frame(self, k: int, rec: Callable[[str, float], None] | None, with_knn: bool = False):
        """Detect (and predict) frame number ``ff.frames[k]``; ``rec(stage, ms)`` records."""
        fr = self.ff.frames[k]
        left, right = self.ff.images[k]
        tm: dict[str, float] = {}
        t0 = time.perf_counter_ns()
        res = self.det.detect(fr, left, right, timings=tm)
        t1 = time.perf_counter_ns()
        g = fr - self.ff.first_frame
        if res.ok:
            self.track[g] = res.X_world
        predicted = False
        t2 = t3 = t1
        if self.db is not None and g + 1 >= self.min_observed and np.count_nonzero(np.all(np.isfinite(self.track[: g + 1]), axis=1)) >= 2:
            t2 = time.perf_counter_ns()
            self.predictor.predict(self.track, g + 1, copy=False)
            t3 = time.perf_counter_ns()
            predicted = True
        if rec is not None:
            if "background" in tm:  # a backend that times the subtraction apart from Canny
                tm["edges"] = tm.get("edges", 0.0) + tm.pop("background")
            ref = self.backend == "opencv"  # no buffers to prepare, no prediction: no prepare/total
            for key in ("edges", "circles", "triangulate") if ref else ("prepare", "edges", "circles", "triangulate"):
                if key in tm:
                    rec(key, tm[key])
            # the whole call, timed outside: it includes the tracker's radius window
            # and the result object, which the pipeline's own "total" leaves out
            rec("detect", (t1 - t0) / 1e6)
            if predicted:
                rec("predict", (t3 - t2) / 1e6)
            if not ref:
                rec("total", (t1 - t0) / 1e6 + (t3 - t2) / 1e6)
            if with_knn and predicted:
                t3 = time.perf_counter_ns()
                try:
                    self.matcher.match(self.track, g + 1)
                    rec("knn", (time.perf_counter_ns() - t3) / 1e6)
                except ValueError:
                    pass
        return res


def bench_flights(flights, opts: BenchOptions, db=None, progress: Callable[[int, int], None] | None = None) -> BenchResult:
    """Time every stage of every frame of each flight ``opts.repeat`` times (latency mode).

    Parameters
    ----------
    flights : list of FlightFrames or paths
    opts : BenchOptions
    db : ReferenceDB, optional
        Reference database at the flights' frame rate; without it ``predict`` is not timed.
    progress : callable(done, total), optional
        Called after each repeat of each flight.

    Returns
    -------
    BenchResult
        ``timings`` in the contract's columns ``flight,frame,repeat,stage,backend,ms``.
    """
    from throwcli.backends import resolve_backend

    opts.validate()
    ffs = [f if isinstance(f, FlightFrames) else load_frames(f) for f in flights]
    backends = []
    for b in opts.backends:
        rb = resolve_backend(b)
        if rb not in backends:
            backends.append(rb)
    if opts.opencv and "opencv" not in backends:
        backends.append("opencv")
    pparams = _predict_params(opts)
    min_obs = opts.min_observed if opts.min_observed is not None else pparams.min_observed
    cols = {c: [] for c in TIMING_COLUMNS}
    statuses = []
    info: dict[str, list[FrameInfo]] = {}
    total_steps = len(ffs) * opts.repeat
    done = 0
    for ff in ffs:
        name = ff.flight.name
        runners = [_Runner(ff, opts.params, b, db, pparams, min_obs) for b in backends]
        comps = _Components(ff, opts.substeps) if opts.components else None
        cpu_like = runners[0]
        # first pass: the frame info (thresholds and windows the sweeps reuse) + warm-up
        first_info = []
        for r in runners:
            r.reset()
        for k in range(len(ff.frames)):
            for r in runners:
                res = r.frame(k, None)
                if r is cpu_like:
                    th = res.thresholds or ((config.CANNY_LOW, config.CANNY_HIGH),) * 2
                    first_info.append(FrameInfo(ff.frames[k], res.status, th, res.windows, None if res.X_world is None else res.X_world.copy()))
        info[name] = first_info
        for w in range(opts.warmup + 1):
            recording = w == opts.warmup
            reps = range(opts.repeat) if recording else range(1)
            for rep in reps:
                for r in runners:
                    r.reset()
                for k in range(len(ff.frames)):
                    fr = ff.frames[k]
                    th = first_info[k].thresholds
                    e = ff.flight.entries[fr]
                    offs = (e.left_offset, e.right_offset)
                    for r in runners:
                        if recording:
                            def rec(stage, ms, _b=r.backend, _fr=fr, _rep=rep):
                                cols["flight"].append(name)
                                cols["frame"].append(_fr)
                                cols["repeat"].append(_rep)
                                cols["stage"].append(stage)
                                cols["backend"].append(_b)
                                cols["ms"].append(ms)
                        else:
                            def rec(stage, ms):
                                pass
                        res = r.frame(k, rec, with_knn=opts.components)
                        if recording and rep == opts.repeat - 1:
                            statuses.append((name, fr, r.backend, res.status))
                        if comps is not None and r.backend == "cpu":
                            comps.cpu(rec, *ff.images[k], offs, th)
                        elif comps is not None and r.backend == "opencv":
                            comps.opencv(rec, *ff.images[k], offs, th)
                if recording:
                    done += 1
                    if progress is not None:
                        progress(done, total_steps)
    timings = pd.DataFrame(cols, columns=TIMING_COLUMNS)
    timings["frame"] = timings["frame"].astype(np.int64)
    timings["repeat"] = timings["repeat"].astype(np.int64)
    timings["ms"] = timings["ms"].astype(np.float64)
    st = pd.DataFrame(statuses, columns=["flight", "frame", "backend", "status"])
    return BenchResult(timings, st, info, backends)


# ------------------------------------------------------------------------------------------
# summaries
# ------------------------------------------------------------------------------------------
def _stage_order(stages) -> list[str]:
    order = list(PIPELINE_STAGES) + list(COMPONENT_STAGES) + list(SUBSTEPS)
    known = [s for s in order if s in set(stages)]
    return known + sorted(set(stages) - set(order))


def summarise(timings: pd.DataFrame) -> pd.DataFrame:
    """min, mean, median, p99 and max (ms) per backend and stage over all frames and repeats."""
    rows = []
    for (b, s), g in timings.groupby(["backend", "stage"], sort=False):
        v = g.ms.to_numpy()
        rows.append((b, s, v.size, v.min(), v.mean(), np.median(v), np.percentile(v, 99), v.max()))
    df = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    order = {s: i for i, s in enumerate(_stage_order(df.stage.unique()))}
    df["_o"] = df.stage.map(order)
    return df.sort_values(["backend", "_o"]).drop(columns="_o").reset_index(drop=True)


def ratios(summary: pd.DataFrame, reference: str = "opencv") -> pd.DataFrame:
    """throwcli / reference per stage and statistic, from one run (< 1: throwcli is faster)."""
    ref = summary[summary.backend == reference].set_index("stage")
    rows = []
    for _, r in summary[summary.backend != reference].iterrows():
        if r.stage not in ref.index:
            continue
        q = ref.loc[r.stage]
        rows.append({
            "stage": r.stage, "backend": r.backend, "reference": reference,
            **{f"{k}_ratio": (r[k] / q[k]) if q[k] > 0 else np.nan for k in ("min", "mean", "median", "p99", "max")},
        })
    return pd.DataFrame(rows, columns=["stage", "backend", "reference", "min_ratio", "mean_ratio", "median_ratio", "p99_ratio", "max_ratio"])


def per_frame(timings: pd.DataFrame, stage: str) -> pd.DataFrame:
    """min / mean / max over repeats per flight, backend and frame of one stage (thesis fig. 61)."""
    g = timings[timings.stage == stage].groupby(["flight", "backend", "frame"]).ms
    return g.agg(["min", "mean", "max"]).reset_index()


def latency_sequences(timings: pd.DataFrame, backend: str, stage: str = "total") -> list[np.ndarray]:
    """One per-frame latency sequence (frame order) per flight and repeat, for the replay."""
    t = timings[(timings.stage == stage) & (timings.backend == backend)]
    return [g.sort_values("frame").ms.to_numpy() for _, g in t.groupby(["flight", "repeat"])]


# ------------------------------------------------------------------------------------------
# sweeps
# ------------------------------------------------------------------------------------------
@dataclass
class SweepOptions:
    repeat: int = 5
    stride: int = 1  # every stride-th frame / observed count
    min_observed: int = config.MIN_OBSERVED
    db_sizes: tuple[int, ...] = (1,) + tuple(range(10, 201, 10))
    oor_pcts: tuple[float, ...] = tuple(float(v) for v in range(0, 51, 5))
    knn_large_n: int = 100_000
    knn_large_observed: tuple[int, ...] = (10, 30, 60)
    seed: int = 0


class _Rows:
    def __init__(self):
        self.rows = []

    def add(self, sweep, group, variant, x, frame, repeat, ms):
        self.rows.append((sweep, group, variant, float(x), int(frame), int(repeat), float(ms)))

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame(self.rows, columns=SWEEP_COLUMNS)


def _time(fn) -> float:
    t0 = time.perf_counter_ns()
    fn()
    return (time.perf_counter_ns() - t0) / 1e6


def _predict_series(rows: _Rows, sweep, group, variant, x, obs, db, fps, pparams, counts, repeat, exclude=None):
    """Time knn_predict on the first ``n`` observed positions for each n in counts."""
    from throwcli.predict.predictor import knn_predict

    for n in counts:
        o = obs[:n]
        knn_predict(o, db, fps, pparams)  # warm (compilation, the db's prefix sums)
        for rep in range(repeat):
            if exclude is None:
                ms = _time(lambda: knn_predict(o, db, fps, pparams))
            else:
                ms = _time(lambda: knn_predict(o, db, fps, pparams, exclude=exclude))
            rows.add(sweep, group, variant, x, n, rep, ms)


def sweep_db_size(so: SweepOptions, fps: float = 110.0, progress=None) -> pd.DataFrame:
    """Figure 71: prediction time vs the number of dummy reference trajectories (length 92,
    P_or = 0), positions and deltas; one prediction per observed frame count of a dummy throw."""
    from dataclasses import replace

    from throwcli.io.database import ReferenceDB
    from throwcli.predict.predictor import PredictParams

    nmax = max(so.db_sizes)
    pos, L = dummy_trajectories(nmax + 1, 92, fps, so.seed)
    rng = np.random.default_rng(so.seed + 1)
    obs = pos[nmax] + rng.normal(0, 0.002, pos[nmax].shape)
    counts = list(range(max(2, so.min_observed), 93, max(1, so.stride)))
    rows = _Rows()
    for i, n in enumerate(so.db_sizes):
        db = ReferenceDB([str(j) for j in range(n)], pos[:n].copy(), L[:n].copy(), fps)
        for mode in ("positions", "deltas"):
            pp = replace(PredictParams(), mode=mode, out_of_range_pct=0.0, k=min(config.KNN_K, n))
            _predict_series(rows, "db_size", "db_size", mode, n, obs, db, fps, pp, counts, so.repeat)
        if progress:
            progress(i + 1, len(so.db_sizes))
    return rows.frame()


def sweep_out_of_range(so: SweepOptions, db=None, fps: float = 110.0, progress=None) -> pd.DataFrame:
    """Figure 72: prediction time vs the out-of-range percentage P_or against the real database
    (188 throws in the thesis; the bundled one when given, else 188 dummies of 55..95 samples).
    The observation is the database's first trajectory, left out of the search."""
    from dataclasses import replace

    from throwcli.predict.predictor import PredictParams

    if db is None:
        rng = np.random.default_rng(so.seed)
        db = dummy_database(188, fps=fps, seed=so.seed, lengths=rng.integers(55, 96, 188))
    fps = float(db.fps or fps)
    obs = db.trajectory(0).copy()
    counts = list(range(max(2, so.min_observed), obs.shape[0] + 1, max(1, so.stride)))
    rows = _Rows()
    for i, pct in enumerate(so.oor_pcts):
        for mode in ("positions", "deltas"):
            pp = replace(PredictParams(), mode=mode, out_of_range_pct=float(pct))
            _predict_series(rows, "out_of_range", "out_of_range", mode, pct, obs, db, fps, pp, counts, so.repeat, exclude=[0])
        if progress:
            progress(i + 1, len(so.oor_pcts))
    return rows.frame()


def sweep_knn_large(so: SweepOptions, fps: float = 110.0, progress=None) -> pd.DataFrame:
    """k-NN match and prediction against ``knn_large_n`` dummy trajectories of length 92."""
    from dataclasses import replace

    from throwcli.io.database import ReferenceDB
    from throwcli.predict.predictor import PredictParams, knn_predict
    from throwcli.stages.knn import knn_match

    n = int(so.knn_large_n)
    pos, L = dummy_trajectories(n + 1, 92, fps, so.seed)
    rng = np.random.default_rng(so.seed + 2)
    obs = pos[n] + rng.normal(0, 0.002, pos[n].shape)
    db = ReferenceDB([str(j) for j in range(n)], pos[:n], L[:n], fps)
    del pos
    rows = _Rows()
    steps = len(so.knn_large_observed) * 2
    i = 0
    for m in so.knn_large_observed:
        o = obs[:m]
        for mode in ("positions", "deltas"):
            pp = replace(PredictParams(), mode=mode)
            knn_predict(o, db, fps, pp)
            for rep in range(so.repeat):
                rows.add("knn_large", "predict", mode, n, m, rep, _time(lambda: knn_predict(o, db, fps, pp)))
                rows.add("knn_large", "knn_match", mode, n, m, rep, _time(lambda: knn_match(o, db, pp.k, mode, pp.out_of_range_pct)))
            i += 1
            if progress:
                progress(i, steps)
    return rows.frame()


@dataclass
class _Prepared:
    frame: int
    subs: tuple[np.ndarray, np.ndarray]
    raw: tuple[np.ndarray, np.ndarray]
    stack: np.ndarray
    offsets: np.ndarray
    th: tuple[tuple[float, float], tuple[float, float]]
    windows: tuple[tuple[float, float], tuple[float, float]]
    edges_sub: tuple[np.ndarray, np.ndarray]
    points_sub: tuple[np.ndarray, np.ndarray]
    edges_raw: tuple[np.ndarray, np.ndarray]
    points_raw: tuple[np.ndarray, np.ndarray]


def _prepare_frames(ff: FlightFrames, info: list[FrameInfo], stride: int) -> list[_Prepared]:
    from throwcli.stages.background import subtract_background
    from throwcli.stages.canny import canny

    bgs = ff.flight.backgrounds()
    out = []
    for k in range(0, len(ff.frames), max(1, stride)):
        fr = ff.frames[k]
        left, right = ff.images[k]
        e = ff.flight.entries[fr]
        offs = (e.left_offset, e.right_offset)
        raw = (left, right)
        subs = tuple(subtract_background(raw[i], bgs[i], *offs[i]) for i in range(2)) if bgs is not None else raw
        fi = info[k]
        cs = [canny(subs[i], *fi.thresholds[i]) for i in range(2)]
        cr = [canny(raw[i], *fi.thresholds[i]) for i in range(2)]
        win = fi.windows if fi.windows is not None else (config.RADIUS_INITIAL, config.RADIUS_INITIAL)
        out.append(_Prepared(
            fr, subs, raw, np.ascontiguousarray(np.stack(raw)), np.array(offs, np.int64), fi.thresholds, win,
            tuple(c.edges.copy() for c in cs), tuple(c.points.copy() for c in cs),
            tuple(c.edges.copy() for c in cr), tuple(c.points.copy() for c in cr),
        ))
    return out


def sweep_variants(ff: FlightFrames, info: list[FrameInfo], so: SweepOptions, params: DetectParams, db=None, progress=None) -> pd.DataFrame:
    """Per-frame times of the thesis's alternatives over a flight (both images per frame):

    ``background`` with / without (fused subtraction + Canny, figures 62-63);
    ``hough_draw`` / ``ransac_draw`` pythagoras / trig (figures 65, 66);
    ``hough_strategy`` straightforward / edge-queue / inverse (figure 67);
    ``hough_background`` / ``ransac_background`` with / without (figure 68);
    ``detector`` hough / ransac; ``predict_mode`` positions / deltas (with a database).
    Radius windows and thresholds are those of the timed pipeline's frames.
    """
    from dataclasses import replace

    from throwcli.predict.predictor import PredictParams, knn_predict
    from throwcli.stages.canny import CannyWorkspace, edges_pair
    from throwcli.stages.hough import HoughWorkspace, hough_circle
    from throwcli.stages.ransac import RansacWorkspace, ransac_circle

    prep = _prepare_frames(ff, info, so.stride)
    h, w = prep[0].raw[0].shape
    cws = CannyWorkspace(h, w, 2)
    hws = HoughWorkspace((h, w))
    rws = RansacWorkspace((h, w), params.trials, 1)
    bgs = ff.flight.backgrounds()

    def hough(p, edges, points, strategy, draw):
        for i in range(2):
            hough_circle(edges[i], p.windows[i][0], p.windows[i][1], strategy=strategy, draw=draw, points=points[i], refine=params.refine, workspace=hws)

    def ransac(p, edges, points, draw):
        for i in range(2):
            ransac_circle(points[i], edges[i], p.windows[i][0], p.windows[i][1], trials=params.trials, seed=params.seed,
                          inlier_tol=params.inlier_tol, draw=draw, refine=params.refine, image_index=i, workspace=rws)

    def lows_highs(p):
        return np.array([p.th[0][0], p.th[1][0]]), np.array([p.th[0][1], p.th[1][1]])

    cases: list[tuple[str, str, Callable]] = []
    if bgs is not None:
        cases.append(("background", "with", lambda p: edges_pair(p.stack, bgs, p.offsets, *lows_highs(p), False, cws)))
    cases.append(("background", "without", lambda p: edges_pair(p.stack, None, p.offsets, *lows_highs(p), False, cws)))
    for draw in ("pythagoras", "trig"):
        cases.append(("hough_draw", draw, lambda p, d=draw: hough(p, p.edges_sub, p.points_sub, "straightforward", d)))
        cases.append(("ransac_draw", draw, lambda p, d=draw: ransac(p, p.edges_sub, p.points_sub, d)))
    for strat in ("straightforward", "edge-queue", "inverse"):
        cases.append(("hough_strategy", strat, lambda p, s=strat: hough(p, p.edges_sub, p.points_sub, s, "pythagoras")))
    if bgs is not None:
        cases.append(("hough_background", "with", lambda p: hough(p, p.edges_sub, p.points_sub, params.hough_strategy, params.circle_draw)))
        cases.append(("hough_background", "without", lambda p: hough(p, p.edges_raw, p.points_raw, params.hough_strategy, params.circle_draw)))
        cases.append(("ransac_background", "with", lambda p: ransac(p, p.edges_sub, p.points_sub, params.circle_draw)))
        cases.append(("ransac_background", "without", lambda p: ransac(p, p.edges_raw, p.points_raw, params.circle_draw)))
    cases.append(("detector", "hough", lambda p: hough(p, p.edges_sub, p.points_sub, params.hough_strategy, params.circle_draw)))
    cases.append(("detector", "ransac", lambda p: ransac(p, p.edges_sub, p.points_sub, params.circle_draw)))
    if db is not None:
        track = np.full((ff.n_grid, 3), np.nan)
        for fi in info:
            if fi.X_world is not None:
                track[fi.frame - ff.first_frame] = fi.X_world
        for mode in ("positions", "deltas"):
            pp = replace(PredictParams(), mode=mode)

            def pred(p, pp=pp):
                g = p.frame - ff.first_frame
                o = track[: g + 1]
                if g + 1 >= so.min_observed and np.count_nonzero(np.all(np.isfinite(o), axis=1)) >= 2:
                    knn_predict(o, db, ff.flight.fps, pp)
                    return True
                return False

            cases.append(("predict_mode", mode, pred))
    rows = _Rows()
    for ci, (group, variant, fn) in enumerate(cases):
        for p in prep:
            if fn(p) is False:  # warm-up; a case may not apply to this frame
                continue
            for rep in range(so.repeat):
                rows.add("variants", group, variant, p.frame, p.frame, rep, _time(lambda: fn(p)))
        if progress:
            progress(ci + 1, len(cases))
    return rows.frame()


def hysteresis_worst_map(h: int = 300, w: int = 300) -> np.ndarray:
    """Figure 73: one strong corner pixel, every other pixel between the thresholds (weak)."""
    m = np.ones((h, w), np.uint8)
    m[0, 0] = 2
    return m


def sweep_worst_case(ff: FlightFrames | None, info: list[FrameInfo] | None, so: SweepOptions, params: DetectParams, progress=None) -> pd.DataFrame:
    """Figure 74: worst cases for both images of a 300x300 stereo frame.

    ``hysteresis``: the figure 73 map (worst) against the NMS map of the flight's frame with
    the most edge points (typical); ``hough_full_edges``: an edge map that is all edges, radius
    50..60, each voting strategy, against the same on that typical frame (``hough_typical``);
    ``ransac_full_edges`` for comparison.
    """
    from throwcli.stages.canny import gaussian3, hysteresis, nonmax_suppress, sobel
    from throwcli.stages.hough import HoughWorkspace, hough_circle
    from throwcli.stages.ransac import RansacWorkspace, ransac_circle

    h = w = config.SUBIMAGE_SIZE
    typical = None
    if ff is not None and info is not None:
        prep = _prepare_frames(ff, info, 1)
        typical = max(prep, key=lambda p: len(p.points_sub[0]) + len(p.points_sub[1]))
        h, w = typical.raw[0].shape
    worst = hysteresis_worst_map(h, w)
    full = np.full((h, w), 255, np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    full_pts = np.ascontiguousarray(np.column_stack([xx.ravel(), yy.ravel()]).astype(np.int32))
    rows = _Rows()
    cases: list[tuple[str, str, Callable]] = [("hysteresis", "worst", lambda: (hysteresis(worst), hysteresis(worst)))]
    if typical is not None:
        maps = []
        for i in range(2):
            gx, gy = sobel(gaussian3(typical.subs[i]))
            maps.append(nonmax_suppress(gx, gy, *typical.th[i])[0])
        cases.append(("hysteresis", "typical", lambda: (hysteresis(maps[0]), hysteresis(maps[1]))))
    hws = HoughWorkspace((h, w), 11, 60)
    rws = RansacWorkspace((h, w), params.trials, 1)
    for strat in ("straightforward", "edge-queue", "inverse"):
        cases.append(("hough_full_edges", strat, lambda s=strat: [hough_circle(full, 50, 60, strategy=s, draw="pythagoras", points=full_pts, refine=False, workspace=hws) for _ in range(2)]))
        if typical is not None:
            cases.append(("hough_typical", strat, lambda s=strat: [hough_circle(typical.edges_sub[i], 50, 60, strategy=s, draw="pythagoras", points=typical.points_sub[i], refine=False, workspace=hws) for i in range(2)]))
    cases.append(("ransac_full_edges", "ransac", lambda: [ransac_circle(full_pts, full, 50, 60, trials=params.trials, seed=params.seed, inlier_tol=params.inlier_tol, refine=False, image_index=i, workspace=rws) for i in range(2)]))
    for ci, (group, variant, fn) in enumerate(cases):
        fn()
        for rep in range(so.repeat):
            rows.add("worst_case", group, variant, 0, -1, rep, _time(fn))
        if progress:
            progress(ci + 1, len(cases))
    return rows.frame()


def sweep_summary(df: pd.DataFrame) -> pd.DataFrame:
    """min / mean / median / max (ms) per sweep, group, variant and x."""
    g = df.groupby(["sweep", "group", "variant", "x"], sort=False).ms
    out = g.agg(n="size", min="min", mean="mean", median="median", max="max").reset_index()
    return out


# ------------------------------------------------------------------------------------------
# throughput: frames of one or many flights spread over all cores
# ------------------------------------------------------------------------------------------
@dataclass
class Throughput:
    workers: int
    flights: int
    replays: int
    frames: int
    wall_s: float

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("inf")


_W: dict = {}


def _worker_init(paths, params_dict, db_path, fps_db, barrier):
    """Each worker process: one Numba thread, its own flights, detectors and buffers, warmed."""
    import numba

    numba.set_num_threads(1)
    from throwcli.io.database import load_database

    runners = []
    db_cache = {}
    for p in paths:
        ff = load_frames(p)
        db = None
        if db_path is not None:
            key = ff.flight.fps
            if key not in db_cache:
                db_cache[key] = load_database(db_path, fps=key)
            db = db_cache[key]
        from throwcli.predict.predictor import PredictParams

        pp = PredictParams()
        r = _Runner(ff, DetectParams(**params_dict), "cpu", db, pp, pp.min_observed)
        r.reset()
        for k in range(len(ff.frames)):
            r.frame(k, None)
        runners.append(r)
    _W["runners"] = runners
    barrier.wait()


def _worker_task(i: int) -> int:
    r = _W["runners"][i]
    r.reset()
    for k in range(len(r.ff.frames)):
        r.frame(k, None)
    return len(r.ff.frames)


def throughput(paths, params: DetectParams, db_path=None, workers: int | None = None, replays: int = 4) -> Throughput:
    """Process ``replays`` passes over every flight with ``workers`` processes (one Numba thread
    each, one flight replay per task, each worker with its own buffers); frames per second of wall
    time once all workers are warm. Processes rather than threads because not every kernel
    releases the GIL, and the 'spawn' start method because the OpenMP layer is not fork-safe."""
    import multiprocessing as mp
    from dataclasses import asdict

    workers = int(workers or os.cpu_count() or 1)
    if workers < 1:
        raise UsageError(f"--workers must be at least 1; got {workers}")
    paths = [str(p) for p in paths]
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(workers + 1)
    pd_ = asdict(params)
    pd_["backend"] = "cpu"
    tasks = [i for _ in range(int(replays)) for i in range(len(paths))]
    with ctx.Pool(workers, initializer=_worker_init, initargs=(paths, pd_, None if db_path is None else str(db_path), None, barrier)) as pool:
        barrier.wait(timeout=600)
        t0 = time.perf_counter()
        frames = sum(pool.map(_worker_task, tasks, chunksize=1))
        wall = time.perf_counter() - t0
    return Throughput(workers, len(paths), int(replays), int(frames), wall)


def detect_wall(flight_path, runs: int) -> pd.DataFrame:
    """Wall time of ``throwcli detect FLIGHT`` in a fresh interpreter: run 0 first (it may fill
    the JIT cache), then ``runs`` more with a warm cache. Columns ``run, wall_s, rc``."""
    import subprocess
    import sys
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory(prefix="throwcli_bench_") as tmp:
        for i in range(int(runs) + 1):
            t0 = time.perf_counter()
            rc = subprocess.run([sys.executable, "-m", "throwcli", "detect", str(flight_path), "--out", tmp],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
            rows.append((i, time.perf_counter() - t0, rc))
    return pd.DataFrame(rows, columns=["run", "wall_s", "rc"])


# ------------------------------------------------------------------------------------------
# files
# ------------------------------------------------------------------------------------------
def write_json(obj: dict, path: Path) -> Path:
    from throwcli.io.atomic import write_text

    return write_text(json.dumps(obj, indent=2, default=str) + "\n", path)
