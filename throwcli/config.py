"""Every tunable and every shared fact of throwcli, in one place, grouped by section.

Sections: Numba and CUDA; the world (ball, air, gravity, frame rate, catch zone);
vocabularies; detection (background, Canny, radius window, track gate, stereo check,
Hough, RANSAC, circle refinement) with :class:`DetectParams`; prediction, smoothing and
evaluation with :class:`PredictParams`. The two params dataclasses stand side by side at the
end of their sections.

Values can be overridden by environment variables named ``THROWCLI_<NAME>`` where noted, so
that a benchmark or CI run can change them without editing code. Per-flight detection
parameters (thresholds, light and radius profiles, catch zone) may also come from a flight's
``flight.toml``; command-line options override both.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field


from throwcli.errors import ParameterError


def _env_bool(name: str, default: bool) -> bool:
    raw = os.environ.get(name)
    if raw is None:
        return default
    return raw.strip().lower() in {"1", "true", "yes", "on"}


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    return default if raw is None or raw.strip() == "" else int(raw)


# --- Numba -----------------------------------------------------------------------------
#: fastmath lets LLVM reorder float sums; kept off by default so that results are bitwise
#: reproducible across machines and thread counts (THROWCLI_FASTMATH=1 to enable).
FASTMATH: bool = _env_bool("THROWCLI_FASTMATH", False)
#: CUDA threads per block for 2-D image kernels (a square tile of this many threads).
CUDA_TILE: int = _env_int("THROWCLI_CUDA_TILE", 16)
#: CUDA threads per block for 1-D kernels (queues, RANSAC trials, k-NN shifts).
CUDA_THREADS_PER_BLOCK: int = _env_int("THROWCLI_CUDA_THREADS_PER_BLOCK", 256)
#: Default backend for `--backend auto` resolution override (auto|cpu|cuda|opencv).
DEFAULT_BACKEND: str = os.environ.get("THROWCLI_BACKEND", "auto")

# --- cuda (stages/*_cuda.py, detect/cuda.py) ----------------------------------------------
#: Hough maximum search on the GPU (thesis 3.6.4): "global" (atomic max) or "shared" (reduction).
CUDA_HOUGH_MAX_SEARCH: str = os.environ.get("THROWCLI_CUDA_HOUGH_MAX_SEARCH", "shared")
#: RANSAC generator on the GPU: "counter" (the CPU's, exactly equal) or "xoroshiro".
CUDA_RANSAC_RNG: str = os.environ.get("THROWCLI_CUDA_RANSAC_RNG", "counter")


# --- The world: ball, air, gravity, frame rate, catch zone ------------------------------------
#: These facts are shared by detection (ball radius), prediction (the ballistic extension of a
#: reference, the catch zone) and the simulator (which throws the same ball through the same air).
BALL_RADIUS_M: float = 0.0335  # a tennis ball
BALL_MASS_KG: float = 0.057
BALL_DRAG_COEFFICIENT: float = 0.55
AIR_DENSITY_KG_M3: float = 1.2  # room temperature at sea level
GRAVITY_M_S2: float = 9.81
#: kd = rho Cd A / (2 m) for the ball above (1.2 * 0.55 * pi 0.0335^2 / 0.114 = 0.02041), 1/m,
#: rounded as the prediction's ballistic extension a = g - kd |v| v has always used it
DRAG_KD_PER_M: float = 0.0204
#: The thesis's cameras (and the simulated rig) record 110 frames per second; the frame rate
#: assumed for an input that does not say (a CSV without t, a flight.toml without fps).
DEFAULT_FPS: float = 110.0
#: Default catch zone: a sphere in front of the robot base, world metres (where the thesis's
#: throwing device's balls arrive, 0.25 m in front of the base at shoulder height).
CATCH_ZONE_CENTRE: tuple[float, float, float] = (0.25, 0.0, 1.2)
CATCH_ZONE_RADIUS: float = 0.3


# --- Vocabularies: the words every option, parameter and file accepts ------------------------
#: Kept here, not in the stage modules, so that the CLI can offer them without importing Numba;
#: each stage validates against the same tuple.
BACKENDS: tuple[str, ...] = ("auto", "cpu", "cuda", "opencv")
DETECTORS: tuple[str, ...] = ("ransac", "hough")
HOUGH_STRATEGIES: tuple[str, ...] = ("straightforward", "edge-queue", "inverse")
CIRCLE_DRAWS: tuple[str, ...] = ("pythagoras", "trig")
#: ``default``: fixed thresholds or a light profile from flight.toml when it has them, else auto
THRESHOLD_MODES: tuple[str, ...] = ("default", "auto", "fixed", "profile")
BACKGROUND_MODES: tuple[str, ...] = ("gate", "subtract", "subtract-gate")
#: reject unconfirmed pairs, prefer confirmed candidates but report the rest, or off;
#: auto = prefer with the background images, reject without
STEREO_CHECKS: tuple[str, ...] = ("auto", "reject", "prefer", "off")
TRIANGULATION_METHODS: tuple[str, ...] = ("dlt", "midpoint")
KNN_MODES: tuple[str, ...] = ("positions", "deltas")
DB_RESAMPLES: tuple[str, ...] = ("linear", "cubic")
#: Predictors (``predict --method``): the physics-and-k-NN blend (default), physics alone, the k-NN alone.
PREDICT_METHODS: tuple[str, ...] = ("hybrid", "physics", "knn")
#: bench --sweep (bench.sweeps runs them)
BENCH_SWEEPS: tuple[str, ...] = ("db_size", "out_of_range", "worst_case", "variants", "knn_large")

# --- Bundled data: files that ship with throwcli ----------------------------------------------
#: The reference database that ships with throwcli (``predict``, ``evaluate``, ``bench`` and
#: ``batch`` use it when no ``--db`` is given), relative to the folder that holds the package
#: (the checkout, or ``<prefix>/share/throwcli`` of an installation that ships it there).
BUNDLED_DB: str = "reference_db/reference_db.csv"


def bundled_file(relative: str = BUNDLED_DB):
    """The absolute path of a file that ships with throwcli, or None when this installation lacks it.

    Looked up beside the ``throwcli`` package (a checkout or an editable install), then under
    ``<sys.prefix>/share/throwcli/``; never relative to the current directory.

    Parameters
    ----------
    relative : str
        E.g. :data:`BUNDLED_DB`.

    Returns
    -------
    pathlib.Path or None
    """
    import sys
    from pathlib import Path

    for root in (Path(__file__).resolve().parents[1], Path(sys.prefix) / "share" / "throwcli"):
        candidate = root / relative
        if candidate.is_file():
            return candidate
    return None


# --- Command limits: the largest counts bench and simulate accept (exit 2 beyond) ----------
#: bench --fps: the rates the measured latencies are replayed at, the cameras' and the 130 FPS
#: the thesis's 7.69 ms average enables (4.3)
BENCH_REPLAY_FPS: tuple[float, ...] = (DEFAULT_FPS, 130.0)
#: bench --repeat (the thesis used 1000) and --warmup
BENCH_MAX_REPEAT: int = 100_000
BENCH_MAX_WARMUP: int = 1000
#: bench --workers (each worker process holds all flights in memory) and --replays
BENCH_MAX_WORKERS: int = 256
BENCH_MAX_REPLAYS: int = 10_000
#: bench --sweep-repeat (repeats per point of a sweep)
BENCH_MAX_SWEEP_REPEAT: int = 1000
#: bench --knn-large-n (trajectories held in memory by the large k-NN sweep, ~2 KB each)
BENCH_MAX_KNN_LARGE_N: int = 500_000
#: bench --cli-wall (fresh `throwcli detect` processes timed)
BENCH_MAX_CLI_WALL: int = 1000
#: simulate --flights, --db-size (a database the loader accepts) and --max-frames
SIMULATE_MAX_FLIGHTS: int = 1000
SIMULATE_MAX_DB_SIZE: int = 20_000
SIMULATE_MAX_FRAMES: int = 1000
#: simulate --preset: "lab" (the fixed lab scene of the bundled flights) or "random" (a scene
#: distribution per flight and seed, docs/simulator.md)
SIMULATE_PRESETS = ("lab", "random")
#: simulate --background-images (random preset): drawn per flight (auto, 70 % with), all, none
SIMULATE_BACKGROUND_IMAGES = ("auto", "yes", "no")


# ============================== detection ==============================

# --- Scene -----------------------------------------------------------------------------
DEFAULT_CALIBRATION_NAME: str = "calibration.yaml"
SUBIMAGE_SIZE: int = 300
#: largest width or height (px) a calibration's image size or an image file may declare:
#: checked before anything is allocated, so a few bytes cannot ask for gigabytes
MAX_IMAGE_SIDE_PX: int = 16384
#: largest pixel count an image file may declare (64 Mpx: 256 MB decoded as 32-bit colour);
#: OpenCV's own OPENCV_IO_MAX_IMAGE_WIDTH/HEIGHT/PIXELS are set to these bounds
MAX_IMAGE_PIXELS: int = 1 << 26
#: smallest subimage width and height (px) detection works on (Canny's 3x3 stencils)
MIN_SUBIMAGE_PX: int = 3
#: frame numbers (file stems, offsets.csv) run from 0 to this
MAX_FRAME_NUMBER: int = 999_999_999
#: flight.toml ``frames`` may add at most this many frames that have neither an image nor an
#: offsets row (each gets a status row and an error; a typo must not ask for millions)
MAX_MISSING_FRAMES: int = 1000
#: frame rates (fps) flight.toml may declare (detection; prediction works within PREDICT_FPS_RANGE)
FPS_RANGE: tuple[float, float] = (1.0, 1.0e6)

# --- Background (thesis 3.4 and beyond) -----------------------------------------------------
#: ``subtract``: thesis eq. 3.4.1, Canny on max(0, frame - background);
#: ``gate``: Canny on the frame, keeping edges on the boundary of the changed region.
BACKGROUND_MODE: str = os.environ.get("THROWCLI_BACKGROUND_MODE", "gate")
#: grey-level change of the 3x3 mean that counts as foreground (sensor noise is ~2-3)
GATE_TAU: float = 12.0
#: an edge must have changed and unchanged pixels within this many px
GATE_BAND_PX: int = 2
#: AUTO_HIGH_FACTOR used on gated frames (clutter edges are removed afterwards anyway)
GATE_AUTO_FACTOR: float = float(os.environ.get("THROWCLI_GATE_AUTO_FACTOR", 0.2))


#: background estimated from the recording (stages/bgmodel.py) when a flight has no images:
#: a full-frame pixel is estimated from at least this many crops where the ball was not ...
BG_ESTIMATE_MIN_SAMPLES: int = 5
#: ... the ball's disk left out of each crop is its detected radius times this, plus px ...
BG_ESTIMATE_EXCLUDE_FACTOR: float = 1.3
BG_ESTIMATE_EXCLUDE_PAD_PX: float = 4.0
#: ... and a frame uses the estimate when this fraction of both crops is estimated
BG_ESTIMATE_MIN_COVER: float = 0.9


def gate_auto_params() -> tuple[float, float, float, float, float]:
    """Automatic-threshold parameters for gated frames (percentile, factor, ratio, floor, noise)."""
    return (AUTO_PERCENTILE, GATE_AUTO_FACTOR, AUTO_LOW_RATIO, AUTO_HIGH_FLOOR, AUTO_NOISE_FACTOR)


# --- Canny (thesis 3.5) ------------------------------------------------------------------
CANNY_LOW: float = 20.0
CANNY_HIGH: float = 50.0
#: Automatic thresholds: high = max(floor, AUTO_HIGH_FACTOR * percentile of the magnitude).
AUTO_PERCENTILE: float = 98.5
AUTO_HIGH_FACTOR: float = 0.6
AUTO_LOW_RATIO: float = 0.4
AUTO_HIGH_FLOOR: float = 12.0

# --- canny (stages/canny.py) --------------------------------------------------------------
#: Automatic thresholds also keep high above AUTO_NOISE_FACTOR * median(|G|) over all pixels,
#: a noise estimate (median |G| is the noise level while edges cover under half the frame).
AUTO_NOISE_FACTOR: float = 6.0
#: Most row bands one image is split into for the parallel passes (results do not depend on it).
CANNY_MAX_BANDS: int = _env_int("THROWCLI_CANNY_MAX_BANDS", 16)

# --- Radius window (thesis 3.6) ----------------------------------------------------------
#: Half-width of the automatic radius window, as a fraction of the predicted radius, plus px.
RADIUS_WINDOW_FRACTION: float = 0.18
RADIUS_WINDOW_PAD_PX: float = 3.0
#: The window used before any 3D position is known (first frames of a flight).
RADIUS_INITIAL: tuple[float, float] = (8.0, 75.0)

# --- Track gate (beyond the thesis) ------------------------------------------------------
#: predicted-centre uncertainty: px + fraction of the radius + px per missed frame
GATE_CENTRE_PX: float = 4.0
GATE_CENTRE_FRACTION: float = 0.15
GATE_GAP_PX: float = 4.0
#: the gate and the automatic radius window need a good frame at most this many frames back
GATE_MAX_GAP: int = 4
#: recent good positions the track prediction is fitted to
PREDICT_POINTS: int = 6

#: the cropping unit centres each subimage roughly on the ball (thesis 3.1): without a track,
#: the ball's centre is taken to lie within this many px of the subimage centre (0: no prior)
CROP_PRIOR_PX: float = float(os.environ.get("THROWCLI_CROP_PRIOR_PX", 45.0))
#: radius window half-width (fraction of the radius) when it comes from the crop prior
CROP_RADIUS_FRACTION: float = 0.3

# --- Stereo consistency (beyond the thesis) ------------------------------------------------
#: a detection pair is trusted when its triangulation residual is at most this (px) ...
STEREO_MAX_RESIDUAL_PX: float = 1.0
#: ... and both radii are within this fraction (+ pad px) of f R / Z at the triangulated depth
STEREO_RADIUS_TOL: float = 0.15
STEREO_RADIUS_PAD_PX: float = 1.0
#: ... and it lies within this distance (m per frame since the last good one) of the track's
#: prediction (the ball moves ~5 cm per frame; a good prediction misses by millimetres)
TRACK_MAX_JUMP_M: float = 0.015
#: the jump test needs a track fitted to at least this many good frames
TRACK_MIN_POINTS: int = 4
#: consecutive consistent-but-off-track frames after which the track is started again
TRACK_RESET_FRAMES: int = 2
#: distinct candidate circles per image searched when the first pair is not consistent
ACQUIRE_CANDIDATES: int = 6

# --- Camera sync (detect/sync.py, flight.toml sync = "estimate"; beyond the thesis) --------
#: the clock offset is searched within this many frame periods either side of the stamps
SYNC_SEARCH_PERIODS: float = 1.0
#: grid points each side of zero (coarse) and per coarse step (fine, about the coarse best)
SYNC_COARSE_STEPS: int = 50
SYNC_FINE_STEPS: int = 20
#: Huber scale of the per-frame residual: this many robust spreads, at least SYNC_HUBER_MIN_PX
SYNC_HUBER_K: float = 3.0
SYNC_HUBER_MIN_PX: float = 0.2
#: frames needed (with neighbours on both sides in the right camera) to estimate an offset
SYNC_MIN_FRAMES: int = 8
#: bootstrap resamples of the frames for the offset's uncertainty
SYNC_BOOTSTRAP: int = 100
#: a 2D centre is off its camera's track when it misses the cubic through its neighbours
#: (leave one out, in time) by more than SYNC_OUTLIER_MADS times the centres' robust noise
#: times the prediction's noise gain, and by at least SYNC_OUTLIER_PX: a wrong circle would
#: bend the interpolated track that the other camera's frames are triangulated with
SYNC_OUTLIER_MADS: float = 6.0
SYNC_OUTLIER_PX: float = 1.0
#: the second detection pass (cameras compared at aligned times) takes each frame's right
#: motion from a quadratic through the first pass's right centres within this many frames
SYNC_SHIFT_FRAMES: int = 4
#: the joint fit (detect/sync_fit.py): one cubic B-spline 3D path with a knot interval per
#: this many frames (at least one interval), fitted to both cameras' centres with the offset
SYNC_FIT_KNOT_FRAMES: int = 8
#: the joint fit is not used when its offset moves further than this many of the
#: interpolation estimate's sigmas from it (a sign that the path model does not hold)
SYNC_FIT_MAX_SHIFT_SIGMAS: float = 6.0

# --- Sessions cut into throws (detect/session.py; beyond the thesis) ---------------------
#: frames are reduced this many times (area mean) for the activity test
SESSION_SCALE: int = 4
#: frames the per-pixel median background is taken over (spread over the session)
SESSION_BG_SAMPLES: int = 25
#: grey-level difference from the background that counts as foreground (a reduced pixel)
SESSION_FG_TAU: float = 12.0
#: a frame is active when both cameras have at least this many foreground reduced pixels ...
SESSION_MIN_ACTIVE_PX: int = 4
#: ... and more than the quiet level (the median of the quietest SESSION_QUIET_SHARE of the
#: frames) plus this many robust spreads of those frames
SESSION_ACTIVE_MADS: float = 6.0
SESSION_QUIET_SHARE: float = 0.3
#: quiet frames a run of active frames may span, the shortest run, the frames added each side
SESSION_MAX_GAP: int = 2
SESSION_MIN_FRAMES: int = 8
SESSION_PAD: int = 2
#: ok frames a candidate needs (and gravity from the physics check) to be a throw
SESSION_MIN_OK: int = 8

# --- Quality per frame (detect/quality.py; beyond the thesis) -------------------------------
#: a position is ``ok`` only when both circles' edge support (fraction of the circumference
#: confirmed by edge pixels) reaches this; else ``low_confidence`` (see docs/formats.md)
QUALITY_MIN_SUPPORT: float = float(os.environ.get("THROWCLI_QUALITY_MIN_SUPPORT", 0.3))
#: radial tolerance (px) of the edge-support test
QUALITY_SUPPORT_TOL_PX: float = 1.0
#: ... and when both radii lie within this fraction (+ px) of f R / Z at the triangulated
#: depth (measured: docs/circles.md "Quality per frame")
QUALITY_RADIUS_TOL: float = float(os.environ.get("THROWCLI_QUALITY_RADIUS_TOL", 0.08))
QUALITY_RADIUS_PAD_PX: float = 0.75
#: the stereo refit of a weak circle at the radius the depth says (detect/frame.py,
#: stages/arcfit.py): on, and which circles are weak (support below, or radius further off)
ARC_REFIT: bool = os.environ.get("THROWCLI_ARC_REFIT", "1") != "0"
ARC_REFIT_SUPPORT: float = float(os.environ.get("THROWCLI_ARC_REFIT_SUPPORT", 0.9))
ARC_REFIT_RADIUS_TOL: float = float(os.environ.get("THROWCLI_ARC_REFIT_RADIUS_TOL", 0.0))
ARC_REFIT_RADIUS_PX: float = float(os.environ.get("THROWCLI_ARC_REFIT_RADIUS_PX", 1.0))
ARC_REFIT_MAX_RADIUS_PX: float = float(os.environ.get("THROWCLI_ARC_REFIT_MAX_RADIUS_PX", 40.0))
#: the refit's initial band beyond the free fit's radius error, final band, iterations (px)
ARC_BAND_PX: float = 3.0
ARC_MIN_BAND_PX: float = 1.5
ARC_ITERS: int = 12
#: the trajectory pass (detect/consistency.py): fewest ok frames, largest gap between
#: neighbours (frames), an ok frame further than DEMOTE from its neighbours' curve is
#: suspect, a redone frame is ok within ACCEPT of it; a fit point further than ROBUST is dropped
TRAJ_MIN_OK: int = 6
TRAJ_MAX_GAP: int = 4
TRAJ_DEMOTE_M: float = float(os.environ.get("THROWCLI_TRAJ_DEMOTE_MM", 8.0)) / 1000
TRAJ_ACCEPT_M: float = float(os.environ.get("THROWCLI_TRAJ_ACCEPT_MM", 5.0)) / 1000
#: ... and within this of a curve from one side only (an extrapolation)
TRAJ_ACCEPT_ONE_SIDED_M: float = float(os.environ.get("THROWCLI_TRAJ_ACCEPT_ONE_SIDED_MM", 2.5)) / 1000
TRAJ_ROBUST_M: float = 0.003
#: the trajectory redoes a frame only where its ok neighbours lie this close (median) to
#: their own leave-one-out curve
TRAJ_MAX_SCALE_M: float = float(os.environ.get("THROWCLI_TRAJ_MAX_SCALE_MM", 2.0)) / 1000
#: a frame too few neighbours predict is judged by the line through its two nearest ok
#: frames within this many frames, and suspect when further from it than PAIR (m)
TRAJ_PAIR_REACH: int = 2
TRAJ_DEMOTE_PAIR_M: float = float(os.environ.get("THROWCLI_TRAJ_DEMOTE_PAIR_MM", 20.0)) / 1000
#: Canny thresholds of a detection without background around where the trajectory puts the
#: ball (detect_at): the automatic ones follow the crop's strongest edges, which a bright
#: object elsewhere in the crop raises above a faint rim; the narrow gate keeps the rest out
_g = os.environ.get("THROWCLI_GUIDED_CANNY", "8,16")
GUIDED_CANNY: tuple[float, float] | None = tuple(float(v) for v in _g.split(",")) if _g else None
#: initial band (px) of a fit around where the flight's trajectory puts the ball
ARC_GUIDED_BAND_PX: float = 3.0
#: least conditioning of a refitted arc (0.5: whole circle; 0.18: a quarter; 0.09: a sixth)
ARC_MIN_CONDITIONING: float = float(os.environ.get("THROWCLI_ARC_MIN_CONDITIONING", 0.1))
#: how much larger (px) the refitted pair's stereo residual may be than a consistent free pair's
ARC_RESIDUAL_SLACK_PX: float = float(os.environ.get("THROWCLI_ARC_RESIDUAL_SLACK_PX", 0.3))

# --- Hough (thesis 3.6) ------------------------------------------------------------------
HOUGH_STRATEGY: str = "edge-queue"
CIRCLE_DRAW: str = "pythagoras"

# --- RANSAC (thesis 3.7) -----------------------------------------------------------------
RANSAC_TRIALS: int = 1024
#: trials (images x trials per image) from which RANSAC runs in a parallel region: a stereo
#: pair's 2 x 1,024 runs serially (measured on 2 cores: the parallel region's start and its
#: stalls under load cost more than the trials; see docs/results.md)
RANSAC_PARALLEL_MIN_TRIALS: int = 8192
#: most RANSAC trials per image (the workspace holds a few numbers per trial)
RANSAC_MAX_TRIALS: int = 65536
RANSAC_INLIER_TOL_PX: float = 1.0
RANSAC_SEED: int = 0
RANSAC_REFINE_ITERS: int = 8

# --- circles (Hough 3.6 / RANSAC 3.7 / least-squares refinement) ---------------------------
#: Edge points within this distance (px) of a detected circle feed the least-squares refinement.
CIRCLE_REFINE_BAND_PX: float = 1.5
#: Select-and-fit passes of the refinement (the band follows the refined circle).
CIRCLE_REFINE_PASSES: int = 2
#: A refinement that moves centre or radius further than this (px) is rejected.
CIRCLE_REFINE_MAX_SHIFT_PX: float = 3.0
#: Fewest inliers (RANSAC) or votes (Hough) a circle needs; fewer -> status no_circle.
CIRCLE_MIN_SUPPORT: int = 3

@dataclass(frozen=True)
class Thresholds:
    """Canny hysteresis thresholds for one frame; ``auto`` means derive them per image."""

    low: float = CANNY_LOW
    high: float = CANNY_HIGH
    auto: bool = False


@dataclass
class DetectParams:
    """Detection parameters resolved from defaults, flight.toml and options."""

    detector: str = "ransac"
    hough_strategy: str = HOUGH_STRATEGY
    circle_draw: str = CIRCLE_DRAW
    background: bool = True
    #: without background images, estimate the background from the flight's own frames
    estimate_background: bool = True
    background_mode: str = BACKGROUND_MODE
    threshold_mode: str = "auto"  # one of THRESHOLD_MODES
    low: float = CANNY_LOW
    high: float = CANNY_HIGH
    #: light profile: list of (first_frame, last_frame, low, high)
    light_profile: list[tuple[int, int, float, float]] = field(default_factory=list)
    #: radius window: None -> automatic; else (rmin, rmax) fixed
    radius_range: tuple[float, float] | None = None
    #: radius profile: list of (first_frame, last_frame, rmin, rmax)
    radius_profile: list[tuple[int, int, float, float]] = field(default_factory=list)
    trials: int = RANSAC_TRIALS
    inlier_tol: float = RANSAC_INLIER_TOL_PX
    seed: int = RANSAC_SEED
    refine: bool = True
    sphere_bias: bool = True
    track_gate: bool = True
    #: judge and redo frames against the flight's own trajectory (detect/consistency.py)
    trajectory_check: bool = os.environ.get("THROWCLI_TRAJECTORY_CHECK", "1") != "0"
    stereo_check: str = "auto"  # one of STEREO_CHECKS
    backend: str = DEFAULT_BACKEND


# ============================== prediction ==============================

# --- Prediction (thesis 3.9, 2.2) --------------------------------------------------------
KNN_K: int = 3
KNN_MODE: str = "deltas"
KNN_OUT_OF_RANGE_PCT: float = 20.0
#: The default predictor (beyond the thesis): measured best on real recordings (docs/prediction.md).
PREDICT_METHOD: str = "hybrid"
#: the time a prediction is budgeted to take when t_estimate does not use the measured one
#: (PredictParams.include_compute_time): several times what `throwcli bench` measures per
#: prediction at the bundled database's size, so catch_possible is not optimistic
PREDICT_LATENCY_BUDGET_S: float = 0.002
MIN_OBSERVED: int = 5
T_MOVE_S: float = 0.0335  # KUKA LBR 4+ (thesis 2.2.1)


# --- Prediction defaults beyond the thesis (throwcli.predict, stages.knn, stages.smoothing) ---
#: Resampling of database trajectories whose t is not on the flight's frame grid: linear | cubic.
DB_RESAMPLE: str = "linear"
#: Recorded time bases (io.timebase): a step longer than GAP_FACTOR median steps is a dropout
#: (bridged along the flight when resampling a reference, left empty in an observation) ...
GAP_FACTOR: float = 2.5
#: ... host stamps scattering about the fitted clock by more than this fraction of a period are
#: replaced by the clock model; a dropout in the clock model is a step longer than the index
#: step by more than CLOCK_GAP_PERIODS periods and CLOCK_GAP_JITTERS robust jitter deviations.
CLOCK_JITTER_FRACTION: float = 0.2
CLOCK_GAP_PERIODS: float = 0.5
CLOCK_GAP_JITTERS: float = 3.0
CLOCK_GAP_WINDOW: int = 5
CLOCK_ANTICORRELATION: float = -0.25
#: A reference trajectory needs at least this many samples (after merging repeats) to be kept.
DB_MIN_SAMPLES: int = 2
#: An observed track given by t alone whose samples lie further than this (frames) from the
#: fps grid is interpolated onto it rather than rounded (io.tracks).
OBS_GRID_TOL_FRAMES: float = 0.25
#: The physical flight model (predict.physics): RK4 step (s), Levenberg-Marquardt iterations,
#: position noise (m) and the Magnus vector's prior scale (1/s) that weigh its ridge term.
PHYSICS_STEP_S: float = 0.008
PHYSICS_ITERS: int = 12
#: ... and from the previous frame's fit when the observation extends it.
PHYSICS_WARM_ITERS: int = 1
PHYSICS_SIGMA_M: float = 0.003
PHYSICS_PRIOR_W: float = 3.0
#: Residual weight exp(-age / PHYSICS_FORGET_S) of an observed sample (inf: all equal).
PHYSICS_FORGET_S: float = float("inf")
#: Bounce without a fitted map: coefficients of restitution (vertical e_n, tangential e_t);
#: a reference's lowest point within BOUNCE_DETECT_M of the contact height is a bounce.
BOUNCE_RESTITUTION: tuple[float, float] = (0.9, 0.85)
BOUNCE_DETECT_M: float = 0.03
#: An observed bounce: the vertical velocity jumps by more than this (m/s) from one sample to
#: the next; the physics fit then uses the samples after it when at least PHYSICS_MIN_SAMPLES.
BOUNCE_DVZ_M_S: float = 1.5
PHYSICS_MIN_SAMPLES: int = 6
#: The UKF baseline's process noise: white acceleration (m/s^2) and the Magnus vector's random walk.
UKF_ACCEL_STD: float = 2.0
UKF_SPIN_STD: float = 2.0
#: The hybrid predictor's k-NN searches serially up to this many references.
HYBRID_SERIAL_MAX_REFS: int = 2000
#: Weighted k-NN: w_i proportional to 1 / (d_i + KNN_WEIGHT_EPS_M), normalised to sum 1.
KNN_WEIGHT_EPS_M: float = 1e-4
#: The prediction horizon stops once the predicted ball is below this height (world z, m) ...
PREDICT_Z_FLOOR_M: float = 0.0
#: ... or this long after the last observation, whichever comes first (but it always reaches
#: the end of the matched references and the end of the input).
PREDICT_MAX_HORIZON_S: float = 2.0
#: RTS smoother (constant acceleration per axis): white-noise jerk spectral density
#: q in m^2/s^5 and measurement noise standard deviation r in m.
RTS_Q: float = 10.0
RTS_R_M: float = 0.003
#: Prior standard deviations of (position m, velocity m/s, acceleration m/s^2) at the first frame.
RTS_PRIOR_STD: tuple[float, float, float] = (1.0, 10.0, 30.0)
#: Evaluation defaults.
EVAL_OBSERVED: tuple[int, ...] = (10, 15, 20, 30)
EVAL_MAX_QUERIES: int = 30

# --- Plausibility bounds of the prediction's inputs (io.tracks, io.database, PredictParams) ---
#: Checked before anything is allocated, so that one absurd cell cannot ask for gigabytes and
#: a unit error is reported rather than predicted from.
#: Frame rates (fps) prediction works at (``--fps``, a track's or a database's own rate, a
#: flight's): the horizon and the resampled database grow with the rate.
PREDICT_FPS_RANGE: tuple[float, float] = (1.0, 1000.0)
#: The longest flight (s): a track's span from its first to its last position, and a reference
#: trajectory's ``t`` span (a thrown ball is in the air for about a second).
MAX_FLIGHT_S: float = 10.0
#: Most frames of a track's grid (first to last frame with a position, 9 s at 110 fps): the
#: progressive prediction's output grows with the square of it.
MAX_TRACK_FRAMES: int = 1000
#: Largest plausible |x|, |y|, |z| (world metres) of a track, a truth, a database position or
#: the catch-zone centre; beyond it the file has the wrong units or is corrupt.
MAX_POSITION_M: float = 1000.0
#: Most positions of a loaded database after resampling and padding to the longest trajectory
#: (trajectories x longest; 24 bytes each, held about three times: 360 MB).
DB_MAX_POSITIONS: int = 5_000_000


@dataclass
class PredictParams:
    """Options of the prediction (thesis 2.2.7, 3.9; defaults from the constants above)."""

    k: int = KNN_K
    mode: str = KNN_MODE
    out_of_range_pct: float = KNN_OUT_OF_RANGE_PCT
    weighted: bool = False
    min_observed: int = MIN_OBSERVED
    t_move: float = T_MOVE_S
    catch_centre: tuple[float, float, float] = CATCH_ZONE_CENTRE
    catch_radius: float = CATCH_ZONE_RADIUS
    z_floor: float = PREDICT_Z_FLOOR_M
    max_horizon_s: float = PREDICT_MAX_HORIZON_S
    #: t_estimate (eq. 2.2.1) = the last observed time + the prediction's measured compute
    #: time (True), or + PREDICT_LATENCY_BUDGET_S (False, the default: outputs stay the same
    #: bytes from run to run; the benchmarked cost per prediction is well below the budget)
    include_compute_time: bool = False
    #: refine each match's alignment to a fraction of a frame before predicting
    subframe: bool = True
    #: weights fitted to the observed window (convex combination), instead of 1/k or 1/(d+eps)
    fit_weights: bool = False
    #: the predictor (PREDICT_METHODS): "knn" is the k-NN with the options above alone
    method: str = PREDICT_METHOD

    def validate(self) -> "PredictParams":
        """Check the options; returns self.

        Every number must be finite and in range: ``k >= 1``; ``0 <= out_of_range_pct <= 100``;
        ``2 <= min_observed <=`` :data:`MAX_TRACK_FRAMES`; ``0 <= t_move <=``
        :data:`MAX_FLIGHT_S`; ``0 < catch_radius`` and every coordinate of ``catch_centre`` and
        ``z_floor`` within :data:`MAX_POSITION_M`; ``0 < max_horizon_s <=`` :data:`MAX_FLIGHT_S`.

        Raises
        ------
        ParameterError
            Naming the first bad option (``mode``, ``k``, ``out_of_range_pct``,
            ``min_observed``, ``t_move``, ``catch_radius``, ``catch_centre``, ``z_floor`` or
            ``max_horizon_s``).
        """
        if self.mode not in KNN_MODES:
            raise ParameterError("mode", f"must be one of {', '.join(KNN_MODES)}; got '{self.mode}'")
        if self.method not in PREDICT_METHODS:
            raise ParameterError("method", f"must be one of {', '.join(PREDICT_METHODS)}; got '{self.method}'")
        k = self._integer("k", self.k)
        if k < 1:
            raise ParameterError("k", f"must be at least 1; got {k}")
        pct = self._number("out_of_range_pct", self.out_of_range_pct)
        if not 0.0 <= pct <= 100.0:
            raise ParameterError("out_of_range_pct", f"must be between 0 and 100; got {pct:g}")
        n = self._integer("min_observed", self.min_observed)
        if not 2 <= n <= MAX_TRACK_FRAMES:
            raise ParameterError("min_observed", f"must be between 2 and {MAX_TRACK_FRAMES} (MAX_TRACK_FRAMES); got {n}")
        t_move = self._number("t_move", self.t_move)
        if not 0.0 <= t_move <= MAX_FLIGHT_S:
            raise ParameterError("t_move", f"must be between 0 and {MAX_FLIGHT_S:g} s (MAX_FLIGHT_S); got {t_move:g}")
        radius = self._number("catch_radius", self.catch_radius)
        if not 0.0 < radius <= MAX_POSITION_M:
            raise ParameterError("catch_radius", f"must be positive and at most {MAX_POSITION_M:g} m (MAX_POSITION_M); got {radius:g}")
        try:
            centre = [float(v) for v in self.catch_centre]
        except (TypeError, ValueError):
            raise ParameterError("catch_centre", f"needs three finite numbers X,Y,Z; got {self.catch_centre!r}") from None
        if len(centre) != 3 or not all(math.isfinite(v) for v in centre) or any(isinstance(v, bool) for v in self.catch_centre):
            raise ParameterError("catch_centre", f"needs three finite numbers X,Y,Z; got {self.catch_centre!r}")
        if max(abs(v) for v in centre) > MAX_POSITION_M:
            raise ParameterError("catch_centre", f"must lie within {MAX_POSITION_M:g} m of the origin on every axis (MAX_POSITION_M); got {tuple(centre)}")
        z_floor = self._number("z_floor", self.z_floor)
        if abs(z_floor) > MAX_POSITION_M:
            raise ParameterError("z_floor", f"must be within {MAX_POSITION_M:g} m (MAX_POSITION_M); got {z_floor:g}")
        horizon = self._number("max_horizon_s", self.max_horizon_s)
        if not 0.0 < horizon <= MAX_FLIGHT_S:
            raise ParameterError("max_horizon_s", f"must be positive and at most {MAX_FLIGHT_S:g} s (MAX_FLIGHT_S); got {horizon:g}")
        return self

    @staticmethod
    def _number(name: str, value) -> float:
        """``value`` as a finite float (a bool is not a number), else a ParameterError."""
        import numpy as np  # here, not at the top: ``throwcli --version`` must not load numpy

        if isinstance(value, (bool, np.bool_)):
            raise ParameterError(name, f"must be a number; got {value!r}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParameterError(name, f"must be a number; got {value!r}") from None
        if not math.isfinite(v):
            raise ParameterError(name, f"must be a finite number; got {v:g}")
        return v

    @staticmethod
    def _integer(name: str, value) -> int:
        """``value`` as an int (a bool or a float is not), else a ParameterError."""
        import numpy as np

        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise ParameterError(name, f"must be an integer; got {value!r}")
        return int(value)
