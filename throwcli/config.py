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

import os
from dataclasses import dataclass, field

import numpy as np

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


# ============================== detection ==============================

# --- Scene -----------------------------------------------------------------------------
DEFAULT_CALIBRATION_NAME: str = "calibration.yaml"
SUBIMAGE_SIZE: int = 300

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

# --- Hough (thesis 3.6) ------------------------------------------------------------------
HOUGH_STRATEGY: str = "edge-queue"
CIRCLE_DRAW: str = "pythagoras"

# --- RANSAC (thesis 3.7) -----------------------------------------------------------------
RANSAC_TRIALS: int = 1024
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
    stereo_check: str = "auto"  # one of STEREO_CHECKS
    backend: str = DEFAULT_BACKEND


# ============================== prediction ==============================

# --- Prediction (thesis 3.9, 2.2) --------------------------------------------------------
KNN_K: int = 3
KNN_MODE: str = "deltas"
KNN_OUT_OF_RANGE_PCT: float = 20.0
MIN_OBSERVED: int = 5
T_MOVE_S: float = 0.0335  # KUKA LBR 4+ (thesis 2.2.1)


# --- Prediction defaults beyond the thesis (throwcli.predict, stages.knn, stages.smoothing) ---
#: Resampling of database trajectories whose t is not on the flight's frame grid: linear | cubic.
DB_RESAMPLE: str = "linear"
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
    include_compute_time: bool = True
    #: refine each match's alignment to a fraction of a frame before predicting
    subframe: bool = True
    #: weights fitted to the observed window (convex combination), instead of 1/k or 1/(d+eps)
    fit_weights: bool = False

    def validate(self) -> "PredictParams":
        """Check the options; returns self.

        Raises
        ------
        ParameterError
            Naming the first bad option (``mode``, ``k``, ``out_of_range_pct``,
            ``min_observed``, ``t_move``, ``catch_radius`` or ``catch_centre``).
        """
        if self.mode not in KNN_MODES:
            raise ParameterError("mode", f"must be one of {', '.join(KNN_MODES)}; got '{self.mode}'")
        if self.k < 1:
            raise ParameterError("k", f"must be at least 1; got {self.k}")
        if not 0.0 <= self.out_of_range_pct <= 100.0:
            raise ParameterError("out_of_range_pct", f"must be between 0 and 100; got {self.out_of_range_pct}")
        if self.min_observed < 2:
            raise ParameterError("min_observed", f"must be at least 2; got {self.min_observed}")
        if self.t_move < 0:
            raise ParameterError("t_move", f"must be >= 0; got {self.t_move}")
        if not self.catch_radius > 0:
            raise ParameterError("catch_radius", f"must be positive; got {self.catch_radius}")
        if len(self.catch_centre) != 3 or not np.all(np.isfinite(self.catch_centre)):
            raise ParameterError("catch_centre", "needs three finite numbers X,Y,Z")
        return self
